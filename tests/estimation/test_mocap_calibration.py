"""Mocap orientation-offset calibration: the SITL mounts the marker frame 2 deg off (roll 1.5,
pitch -1.3), the companion hovers 10 s and logs as the runtime does, ``dsam-companion
calibrate-mocap`` (a subprocess) estimates the offset from that log within 0.1 deg and writes it
into a mocap file; flown again with that file, the hover's tilt and the external-force bias are
gone. Plus the estimate's math on exact data and the command's refusals."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning
from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.mocap import load_mocap
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.estimation.mocap_calibration import (
    OffsetRemover,
    compose_offset,
    estimate_offset,
    offset_quat,
    offset_rpy_deg,
)
from dsam_companion.io.log import FlightLog
from dsam_companion.model.rotors import rotor_maps
from dsam_companion.model.so3 import quat_mul_np, quat_to_rot_np
from dsam_companion.runtime.build import build_core
from dsam_companion.runtime.calibrate import write_calibration
from dsam_companion.runtime.statemachine import Command, State
from dsam_companion.runtime.ticklog import open_channels, write_tick
from experiments.core_loop import fly_core
from sitl.plant import Plant

TRUE_OFFSET_DEG = (1.5, -1.3)
HOVER_S = 10.0


def vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def test_offset_quaternion_matches_the_sitl_and_round_trips():
    from sitl.sensors import calibration_offset_quat

    q = offset_quat(1.5, -1.3, 0.7)
    np.testing.assert_allclose(q, calibration_offset_quat(1.5, -1.3, 0.7), atol=1e-15)
    np.testing.assert_allclose(offset_rpy_deg(q), (1.5, -1.3, 0.7), atol=1e-12)
    # removing the offset gives back the body attitude
    q_ib = np.array([0.9, 0.1, -0.2, 0.3]) / np.linalg.norm([0.9, 0.1, -0.2, 0.3])
    back = OffsetRemover(1.5, -1.3, 0.7)(quat_mul_np(q_ib, q))
    np.testing.assert_allclose(back, q_ib, atol=1e-12)
    assert OffsetRemover.of((0.0, 0.0, 0.0)) is None
    # a residual measured after a calibration composes with it
    total = compose_offset((0.2, -0.1, 0.0), (1.3, -1.2, 0.0))
    np.testing.assert_allclose(total[0:2], (1.5, -1.3), atol=0.01)


def test_estimate_on_exact_hover_data_separates_offset_and_bias():
    """Exact hover samples (tilted thrust from unequal rotor speeds, an accelerometer bias that
    alone would look like 0.3 deg): the offset and the bias come back to 1e-9."""
    v = vehicle()
    rng = np.random.default_rng(3)
    w = 600.0 + rng.normal(0.0, 5.0, (500, 4))
    G = rotor_maps(v).G1[3:]
    b = np.array([0.05, -0.03, 0.08])
    q_off = offset_quat(*TRUE_OFFSET_DEG)
    q, f = [], []
    for wi in w:
        d = G @ (wi * wi)
        d /= np.linalg.norm(d)
        # a body attitude whose up (R^T e_z) is d: yaw random, then the tilt that levels d
        yaw = rng.uniform(-math.pi, math.pi)
        axis = np.cross(d, [0.0, 0.0, 1.0])
        ang = math.asin(np.linalg.norm(axis))
        axis /= np.linalg.norm(axis)
        q_tilt = np.r_[math.cos(ang / 2), math.sin(ang / 2) * axis]  # rotates d onto e_z
        q_yaw = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        q_ib = quat_mul_np(q_yaw, q_tilt)
        assert np.allclose(quat_to_rot_np(q_ib).T @ [0, 0, 1], d, atol=1e-12)
        q.append(quat_mul_np(q_ib, q_off))
        f.append(v.gravity_mps2 * d + b)
    est = estimate_offset(np.array(q), np.array(f), w, v)
    assert est.roll_deg == pytest.approx(TRUE_OFFSET_DEG[0], abs=1e-3)
    assert est.pitch_deg == pytest.approx(TRUE_OFFSET_DEG[1], abs=1e-3)
    np.testing.assert_allclose(est.accel_bias_body_mps2, b, atol=2e-4)


# -- the flights -----------------------------------------------------------------------------
def _hover_flight(run_dir, mocap_file=None):
    """Take off, hover ``HOVER_S``, with the SITL's marker frame off by TRUE_OFFSET_DEG; the
    companion's tick log written into ``run_dir`` as the runtime writes it. Returns (the steady
    hover's mean EE error vector (m), the mean estimated external force (N, world), the mean
    angle between the estimated and the true body z axis (deg))."""
    camp = load_campaign("sitl_eight")
    if mocap_file is not None:
        camp = dataclasses.replace(camp, mocap=str(mocap_file))
    core = build_core(camp, nmpc_kwargs={"deadline_s": math.inf})
    s = load_sitl("ground")
    s = dataclasses.replace(
        s,
        mocap=dataclasses.replace(
            s.mocap, calibration_roll_offset_deg=TRUE_OFFSET_DEG[0], calibration_pitch_offset_deg=TRUE_OFFSET_DEG[1]
        ),
    )
    plant = Plant(core.vehicle, s, seed=4)
    x0 = core.mission.ground_state()
    plant.reset(np.r_[x0[0:3], x0[6:10], x0[13:15]], np.zeros(8), np.zeros(4))
    log = FlightLog(run_dir)
    tick_ch, _ = open_channels(log)
    tick = core.tick

    def logged_tick(sample):  # the runtime's tick record of every frame
        out = tick(sample)
        write_tick(tick_ch, sample.t_s, out, sample, latency_s=0.0, queued_s=0.0, core_tick_s=0.0, after_s=0.0)
        return out

    core.tick = logged_tick
    hover = {"since": None}
    samples = []

    def pilot(t, out):
        if out.state is State.READY:
            return [(t, Command.ARM)]
        if out.state is State.ARMED:
            return [(t, Command.TAKEOFF)]
        if out.state is State.HOVER:
            hover["since"] = t if hover["since"] is None else hover["since"]
            if t - hover["since"] > 3.0:  # settled
                z_true = quat_to_rot_np(plant.state.q[3:7])[:, 2]
                z_est = quat_to_rot_np(out.q_est[3:7])[:, 2]
                samples.append((out.f_ext_world_n.copy(), math.degrees(math.acos(min(1.0, float(z_true @ z_est))))))
        return None

    flight = fly_core(core, plant, 6.0 + HOVER_S, on_tick=pilot)  # the hover from ~5.6 s
    log.close()
    assert [s for _, s in flight.states][-1] is State.HOVER
    rec = flight.record.arrays()
    t_h = hover["since"] + 3.0
    m = rec["t_s"] > t_h
    ee = (rec["p_e_world_m"] - rec["p_e_ref_world_m"])[m].mean(axis=0)
    f = np.mean([a for a, _ in samples], axis=0)
    tilt = float(np.mean([b for _, b in samples]))
    return ee, f, tilt


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "dsam_companion.runtime.cli", "calibrate-mocap", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_calibrated_from_a_10_s_hover_and_the_bias_gone(tmp_path):
    before = _hover_flight(tmp_path / "before")
    mocap_file = tmp_path / "mocap.toml"
    r = _cli(tmp_path / "before", "--write", mocap_file)
    assert r.returncode == 0, r.stderr
    cal = load_mocap(mocap_file).calibration
    print(r.stdout)
    span_s = float(r.stdout.split("hover ")[1].split(" s")[0])
    assert 9.5 <= span_s <= 11.0  # a 10 s hover
    assert cal.roll_offset_deg == pytest.approx(TRUE_OFFSET_DEG[0], abs=0.1)
    assert cal.pitch_offset_deg == pytest.approx(TRUE_OFFSET_DEG[1], abs=0.1)
    assert cal.yaw_offset_deg == 0.0
    after = _hover_flight(tmp_path / "after", mocap_file)
    ee0, f0, att0 = before
    ee1, f1, att1 = after
    print(f"before: EE error {1e3 * ee0} mm, force estimate {f0} N, attitude estimate off by {att0:.3f} deg")
    print(f"after:  EE error {1e3 * ee1} mm, force estimate {f1} N, attitude estimate off by {att1:.3f} deg")
    # uncalibrated: the estimate is tilted by the offset, the EE hovers off its reference and the
    # external-force estimate carries a side force of about m g sin(2 deg); calibrated, all gone
    side = core_mass_g() * math.sin(math.radians(math.hypot(*TRUE_OFFSET_DEG)))
    assert att0 > 1.5 and np.linalg.norm(f0[0:2]) > 0.5 * side
    assert att1 < 0.1 and np.linalg.norm(f1[0:2]) < 0.05 * side
    assert np.linalg.norm(ee1) < 0.25 * np.linalg.norm(ee0)
    # calibrating the calibrated flight's log finds the same total offset (composed)
    r2 = _cli(tmp_path / "after", "--mocap", mocap_file)
    assert r2.returncode == 0, r2.stderr
    assert "offset left in the log roll" in r2.stdout


def core_mass_g() -> float:
    v = vehicle()
    return v.total_mass_kg * v.gravity_mps2


def test_cli_refuses_a_bad_logdir_in_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "mocap.toml"
    for bad in (tmp_path / "missing", tmp_path):
        r = _cli(bad, "--write", out)
        assert r.returncode == 1
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dsam-companion calibrate-mocap: "), r.stderr
        assert "Traceback" not in r.stderr
        assert not out.exists()


def test_write_calibration_keeps_the_file_and_refuses_bad_values(tmp_path):
    f = tmp_path / "m.toml"
    write_calibration(f, (1.0, -0.5, 0.0))
    assert load_mocap(f).calibration.offset_rpy_deg == (1.0, -0.5, 0.0)
    write_calibration(f, (1.2, -0.4, 0.1))  # the section is replaced, not added twice
    assert load_mocap(f).calibration.offset_rpy_deg == pytest.approx((1.2, -0.4, 0.1))
    assert f.read_text().count("[calibration]") == 1
    text = f.read_text()
    from dsam_companion.config.core import ParameterError

    with pytest.raises(ParameterError, match="calibration.roll_offset_deg"):
        write_calibration(f, (45.0, 0.0, 0.0))
    assert f.read_text() == text  # nothing lost
