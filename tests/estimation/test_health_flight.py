"""The estimator that knows when it is wrong, in flight: the campaign's eight (sitl_eight, 20 s
at 1 m) flown in process on the EKF (``experiments.core_loop.fly_core``) with a mocap four
times noisier in position (2 mm) and 2.5 times in attitude (5 mrad) than the estimator's
configured belief (0.5 mm, 2 mrad), no retuning by hand:

* adaptation on (the shipped setting): every scheme flies the eight within 2.5 cm EE RMSE;
* adaptation off, the noise from the trajectory's start: the health warns, holds and lands
  before the estimate is 10 cm off (and with the counts in the events);
* adaptation off, the noise from the start: the vehicle never becomes ready to arm.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning
from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import load_sitl
from dsam_companion.runtime.build import build_core
from dsam_companion.runtime.statemachine import FLYING, Command, Severity, State
from experiments.core_loop import fly_core
from sitl.plant import Plant

NOISY = {"position_noise_std_m": 0.002, "attitude_noise_std_rad": 0.005}


def _flight(tmp_path, scheme: str, adapt: bool, noise_from_trajectory: bool, duration_s: float):
    camp = load_campaign("sitl_eight")
    est = "default"
    if not adapt:
        est = tmp_path / "est_off.toml"
        est.write_text(f'extends = "{params_dir() / "estimation" / "default.toml"}"\n[adaptation]\nenabled = false\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        core = build_core(dataclasses.replace(camp, scheme=scheme, estimation=str(est)), {"deadline_s": math.inf})
    s = load_sitl("ground")
    noisy = dataclasses.replace(s.mocap, **NOISY)
    plant = Plant(core.vehicle, dataclasses.replace(s, mocap=noisy), seed=1)
    x0 = core.mission.ground_state()
    plant.reset(np.r_[x0[0:3], x0[6:10], x0[13:15]], np.zeros(8), np.zeros(4))
    if noise_from_trajectory:  # (after the reset: it makes the sensor models anew)
        plant.mocap.params = s.mocap
    est_err = []  # (t, |estimated - true base position|) in flight
    hover = {"since": None, "flown": False}

    def pilot(t, out):
        if noise_from_trajectory and out.state is State.TRAJECTORY:
            plant.mocap.params = noisy  # the marker set degrades as the eight starts
        if out.state in FLYING:
            est_err.append((t, float(np.linalg.norm(out.q_est[0:3] - plant.state.q[0:3]))))
        if out.state is State.READY:
            return [(t, Command.ARM)]
        if out.state is State.ARMED:
            return [(t, Command.TAKEOFF)]
        if out.state is State.TRAJECTORY:
            hover["flown"] = True
        if out.state is State.HOVER and not hover["flown"]:
            hover["since"] = t if hover["since"] is None else hover["since"]
            if t - hover["since"] >= 0.5:
                return [(t, Command.START)]
        return None

    flight = fly_core(core, plant, duration_s, on_tick=pilot)
    return core, flight, np.array(est_err).reshape(-1, 2)


@pytest.mark.parametrize("scheme", ["nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi"])
def test_adapted_estimator_flies_the_eight_within_2_5_cm_on_a_noisy_mocap(tmp_path, scheme):
    core, flight, est_err = _flight(tmp_path, scheme, adapt=True, noise_from_trajectory=False, duration_s=30.0)
    t_traj = next(t for t, s in flight.states if s is State.TRAJECTORY)
    assert [s for _, s in flight.states][-2:] == [State.TRAJECTORY, State.HOVER]  # the whole eight
    rec = flight.record.arrays()
    t = rec["t_s"]
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)[(t > t_traj) & (t < t_traj + 21.0)]
    rmse = float(np.sqrt(np.mean(e**2)))
    print(f"{scheme}: EE RMSE {100 * rmse:.2f} cm, max {100 * e.max():.2f} cm, estimate off by <= {100 * est_err[:, 1].max():.2f} cm")
    assert rmse <= 0.025
    # the noise learnt (the configured floor is 0.5 mm / 2 mrad) and the filter consistent
    p_std, att_std = core.ekf.monitor.noise_std
    assert 0.0015 < p_std < 0.003 and 0.004 < att_std < 0.0065
    assert core.ekf.monitor.nis_mean < core.ekf.monitor.nis_upper
    assert est_err[:, 1].max() < 0.02
    assert not any(s in (State.HOLD, State.LAND) for _, s in flight.states)


def test_without_adaptation_the_health_lands_before_the_estimate_is_10_cm_off(tmp_path):
    core, flight, est_err = _flight(tmp_path, "nmpc-ff-cindi", adapt=False, noise_from_trajectory=True, duration_s=16.0)
    seq = [s for _, s in flight.states]
    assert seq[-5:] == [State.TRAJECTORY, State.HOLD, State.LAND, State.TOUCHDOWN, State.DISARMED], seq
    t_traj = next(t for t, s in flight.states if s is State.TRAJECTORY)
    t_hold = next(t for t, s in flight.states if s is State.HOLD)
    t_land = next(t for t, s in flight.states if s is State.LAND)
    h = core.estimation.health
    assert t_hold - t_traj < 1.5
    assert t_land - t_hold == pytest.approx(h.hold_to_land_s, abs=0.05)
    before = est_err[est_err[:, 0] <= t_land, 1]
    print(f"estimate off by <= {100 * before.max():.2f} cm until the landing, {100 * est_err[:, 1].max():.2f} cm in the whole flight")
    assert before.max() < 0.10
    assert est_err[:, 1].max() < 0.10  # the hold and the landing fly on the learnt noise
    assert core.ekf.monitor.fallback
    # the events: a warning with the counts, the hold and the landing with theirs
    texts = [(e.severity, e.text) for e in flight.events]
    warn = [x for sev, x in texts if x.startswith("estimator warning:")]
    assert warn and "rejected" in warn[0] and "re-anchored" in warn[0] and "NIS" in warn[0]
    hold = [x for sev, x in texts if "-> hold" in x]
    land = [(sev, x) for sev, x in texts if "hold -> land" in x]
    assert hold and "EKF HOLD" in hold[0]
    assert land and land[0][0] is Severity.CRITICAL and "EKF LAND" in land[0][1]
    c = core.ekf.counters.mocap
    assert core.ekf.monitor.rejected == c["gated"] + c["reanchored"] > 0
    assert core.sm.cause == "estimator_inconsistent" or seq[-1] is State.DISARMED


def test_without_adaptation_a_noisy_mocap_is_never_ready_to_arm(tmp_path):
    core, flight, _ = _flight(tmp_path, "nmpc-ff-cindi", adapt=False, noise_from_trajectory=False, duration_s=4.0)
    assert State.READY not in [s for _, s in flight.states]
    assert "estimator_inconsistent" in core.active_causes()
    ok, why = core.command(4.0, Command.ARM)
    assert not ok and "needs ready" in why
    # the status: the flag and the estimator's counts (encoded as on the wire)
    from dsam_companion.io.mavlink import dialect
    from dsam_companion.runtime.telemetry import Telemetry

    class Link:
        def __init__(self):
            self.sent = []

        def send(self, msg):
            self.sent.append(msg)

    fc, gcs = Link(), Link()
    Telemetry(fc, gcs, status_rate_hz=10.0, deadline_s=0.002, lockstep=True).status(4.0, core, None, 0.0)
    wire = dialect.MAVLink(None, srcSystem=1, srcComponent=191)
    status = [m for m in fc.sent if m.get_type() == "DSAM_CONTROLLER_STATUS"]
    assert len(status) == 1 and status[0].failsafe_flags & dialect.DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED
    mon = core.ekf.monitor
    for link in (fc, gcs):  # the counts in the status message itself, read back from the wire
        (m,) = [m for m in link.sent if m.get_type() == "DSAM_CONTROLLER_STATUS"]
        back = wire.decode(bytearray(m.pack(wire)))
        assert back.ekf_rejected_poses == mon.rejected > 0 and back.ekf_reanchors == mon.reanchored
        assert back.ekf_nis_mean == pytest.approx(mon.nis_mean, rel=1e-6) and back.ekf_nis_mean > mon.nis_upper
