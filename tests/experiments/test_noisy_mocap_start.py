"""An experiment started in the air on a noisy mocap (``eight_disturbed_noisy_mocap``: the
disturbed eight through a 2 mm / 5 mrad mocap the EKF believes is 0.5 mm / 2 mrad, flown on
the estimate): the vehicle rests at its initial pose before t = 0
(``experiments.core_loop.settle_at_rest``), as a vehicle rests before it arms, so that its EKF
has learnt the mocap noise and its health windows are full of poses judged on it when the
experiment starts.

* Without the rest (the EKF started on the first pose at t = 0) the health holds the vehicle
  within the first second: the EKF gates nearly every pose before the adaptation has a window,
  re-anchors, and the re-anchor in the window is an inconsistency.
* With it every scheme flies the eight's first 3 s unheld, as on the truth (within 1.25 times
  its EE RMSE; within 2.5 cm with INDI).
* Both ways: the marker set degrading to 2 mm / 5 mrad as the experiment starts, with the
  adaptation off, the health warns, holds and lands in the air before the end effector (or the
  estimate) is 10 cm off; an adaptation that cannot reach the real noise keeps the vehicle from
  being ready at rest, and the experiment started anyway is landed at once.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dsam_companion.config.estimation import load_estimation
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import load_sitl
from dsam_companion.model.state import qv_from_x
from dsam_companion.reference import build_reference
from dsam_companion.runtime.build import build_experiment_core
from dsam_companion.runtime.statemachine import FLYING, State
from experiments.core_loop import fly_core, fly_experiment, rest_duration_s, settle_at_rest, start_in_flight
from experiments.runner import load_param_sets, make_trajectory, run_experiment
from sitl.plant import Plant

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

NAME = "eight_disturbed_noisy_mocap"
PREFIX_S = 3.0  # the eight's hover (1 s) and the first 2 s of its ramp


def _sets(estimation: str | None = None, name: str = NAME):
    exp = load_experiment(name)
    if estimation is not None:
        exp = dataclasses.replace(exp, estimation=estimation)
    sets = load_param_sets(exp)
    c = sets.controller
    reference = build_reference(
        make_trajectory(exp),
        sets.vehicle,
        exp.duration_s + c.nmpc.horizon_steps * c.nmpc.step_s + 0.1,
        transition_width_m=c.contact.transition_width_m,
        arm_model_gains=(c.arm_model.kp_arm_per_s2, c.arm_model.kd_arm_per_s),
    )
    return exp, sets, reference


def _core_and_plant(exp, sets, reference, scheme: str, sitl):
    core = build_experiment_core(exp, scheme, reference, vehicle=sets.vehicle, controller=sets.controller)
    plant = Plant(sets.vehicle, sitl, seed=exp.seed)
    plant.reset(*qv_from_x(reference.x_ref[0]))
    return core, plant


def _est_file(tmp_path, body: str) -> str:
    path = tmp_path / "est.toml"
    path.write_text(f'extends = "{params_dir() / "estimation" / "default.toml"}"\n{body}')
    return str(path)


def test_the_experiment_flies_on_the_estimate_with_the_noisy_mocap_the_ekf_is_not_told():
    exp = load_experiment(NAME)
    assert exp.scheme.state_feedback == "estimate" and exp.estimation == "default"
    mocap = load_sitl(exp.sitl).mocap
    believed = load_estimation(exp.estimation).mocap
    assert (mocap.position_noise_std_m, mocap.attitude_noise_std_rad) == (0.002, 0.005)
    assert mocap.position_noise_std_m >= 4 * believed.position_std_m
    assert mocap.attitude_noise_std_rad >= 2.5 * believed.attitude_std_rad


def test_started_without_a_rest_the_health_holds_the_vehicle_at_once():
    """The start-up case the rest exists for: the EKF started on the first pose in the air."""
    exp, sets, reference = _sets()
    core, plant = _core_and_plant(exp, sets, reference, "nmpc-ff-cindi", sets.sitl)
    flight = fly_experiment(core, plant, 1.5, sets.sitl.flight_controller, dt_s=0.002, rest_s=0.0)
    texts = [e.text for e in flight.events]
    assert flight.diverged, texts
    assert any("re-anchored on the mocap" in x for x in texts)
    hold = [e for e in flight.events if "trajectory -> hold" in e.text]
    assert hold and hold[0].t_s < 1.0, texts
    assert core.ekf.monitor.reanchored >= 1


@pytest.mark.parametrize("scheme", ["nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi"])
def test_after_the_rest_every_scheme_flies_the_start_unheld_as_on_the_truth(scheme):
    """The prefix on the estimate against the same prefix of eight_disturbed on the truth: within
    1.25 times its RMSE, and within 2.5 cm for the schemes with INDI (NMPC-FF alone, without an
    offset-free model, is 4.6 cm off on the truth too: the thrust and arm mismatch)."""
    res = run_experiment(load_experiment(NAME), scheme, duration_s=PREFIX_S, plots=False)
    truth = run_experiment(
        load_experiment("eight_disturbed"), scheme, duration_s=PREFIX_S, plots=False, feedback="truth"
    )
    m, m_truth = res.metrics, truth.metrics
    print(
        f"{scheme}: EE RMSE {100 * m['ee_pos_rmse_m']:.2f} cm, max {100 * m['ee_pos_max_m']:.2f} cm "
        f"(truth {100 * m_truth['ee_pos_rmse_m']:.2f} cm)"
    )
    assert m["diverged"] is False, res.events
    assert m["sim_time_s"] == pytest.approx(PREFIX_S, abs=0.01)
    assert m["ee_pos_rmse_m"] <= 1.25 * m_truth["ee_pos_rmse_m"]
    if scheme != "nmpc-ff":
        assert m["ee_pos_rmse_m"] <= 0.025
    # the rest: inconsistent at first (the noise not learnt yet), READY before t = 0
    warn = [e for e in res.events if "estimator warning" in e]
    ready = [e for e in res.events if "-> ready" in e]
    assert warn and float(warn[0].split(" s ")[0]) < 0.0
    assert ready and float(ready[-1].split(" s ")[0]) < 0.0
    assert any("ready -> trajectory: experiment start in flight" in e for e in res.events), res.events
    assert not any("hold" in e or "land" in e or "not ready" in e for e in res.events), res.events


def test_the_rest_learns_the_noise_and_leaves_the_plant_run_as_it_is():
    exp, sets, reference = _sets()
    core, plant = _core_and_plant(exp, sets, reference, "nmpc-ff-cindi", sets.sitl)
    q0 = plant.state.q.copy()
    rest_s = rest_duration_s(core, plant)
    assert rest_s == pytest.approx((120 + 120) / 120.0 + 1.0)
    settle_at_rest(core, plant, sets.sitl.flight_controller, rest_s, dt_s=0.002)
    assert core.sm.state is State.READY and core.ekf.converged
    mon = core.ekf.monitor
    p_std, att_std = mon.noise_std
    assert 0.0017 < p_std < 0.0025 and 0.0042 < att_std < 0.006  # the SITL's 2 mm / 5 mrad
    assert mon.nis_mean < mon.nis_upper and mon.level.name == "OK"
    assert plant.t_s == 0.0 and np.array_equal(plant.state.q, q0)  # the flight's plant untouched
    assert np.linalg.norm(core.ekf.output().p_b_world - q0[0:3]) < 0.003  # the estimate where it rests


def test_a_reference_that_starts_in_motion_gets_no_rest():
    """A vehicle cannot rest in motion: the wall approach starts at 3.4 cm/s (its EKF starts on
    the first pose, with its initial velocity uncertainty); the eight starts at rest."""
    for name, moving in (("writing_vertical", True), (NAME, False)):
        exp, sets, reference = _sets(name=name)
        core, plant = _core_and_plant(exp, sets, reference, "nmpc-ff-cindi", sets.sitl)
        assert (float(np.abs(plant.state.v).max()) > 0.01) is moving
        assert (rest_duration_s(core, plant) == 0.0) is moving


def test_a_marker_set_degrading_at_the_start_without_adaptation_is_held_and_landed_in_the_air(tmp_path):
    """The in-air twin of the companion flight's test: the vehicle rested on the default marker
    set (0.5 mm / 2 mrad), it degrades to 2 mm / 5 mrad as the experiment starts, the EKF does
    not adapt: WARN, HOLD after 0.3 s, LAND 1 s later, before 10 cm of error."""
    exp, sets, reference = _sets(_est_file(tmp_path, "[adaptation]\nenabled = false\n"))
    clean = load_sitl("mismatch_5_1_2")  # the same world with the default mocap
    core, plant = _core_and_plant(exp, sets, reference, "nmpc-ff-cindi", clean)
    settle_at_rest(core, plant, sets.sitl.flight_controller, rest_duration_s(core, plant), dt_s=0.002)
    assert core.sm.state is State.READY
    plant.mocap.params = sets.sitl.mocap  # 2 mm / 5 mrad from t = 0
    start_in_flight(core, 0.0)
    est_err = []

    def watch(t, out):
        if out.state in FLYING:
            est_err.append((t, float(np.linalg.norm(out.q_est[0:3] - plant.state.q[0:3]))))

    flight = fly_core(core, plant, 4.0, on_tick=watch)
    seq = [s for _, s in flight.states]
    assert seq[:3] == [State.TRAJECTORY, State.HOLD, State.LAND], seq
    t_hold = next(t for t, s in flight.states if s is State.HOLD)
    t_land = next(t for t, s in flight.states if s is State.LAND)
    h = core.estimation.health
    assert t_hold < 1.5
    assert t_land - t_hold == pytest.approx(h.hold_to_land_s, abs=0.05)
    rec = flight.record.arrays()
    t = rec["t_s"]
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    print(f"EE error <= {100 * e[t <= t_land].max():.2f} cm until the landing; HOLD at {t_hold:.2f} s")
    assert e[t <= t_land].max() < 0.10
    est_err = np.array(est_err)
    assert est_err[:, 1].max() < 0.10
    texts = [x.text for x in flight.events]
    assert any("EKF HOLD" in x for x in texts) and any("EKF LAND" in x for x in texts), texts
    assert core.ekf.monitor.fallback  # the hold and the landing fly on the learnt noise


def test_an_adaptation_that_cannot_reach_the_noise_is_never_ready_and_lands_at_the_start(tmp_path):
    """Adaptation capped at 1.5 times the believed stds (0.75 mm / 3 mrad, the mocap has 2 mm /
    5 mrad): the rest never becomes consistent, so never READY; started in the air anyway, the
    health lands the vehicle at its first tick."""
    exp, sets, reference = _sets(_est_file(tmp_path, "[adaptation]\nmax_std_scale = 1.5\n"))
    core, plant = _core_and_plant(exp, sets, reference, "nmpc-ff-cindi", sets.sitl)
    flight = fly_experiment(core, plant, 1.0, sets.sitl.flight_controller, dt_s=0.002)
    texts = [e.text for e in flight.events]
    assert flight.diverged, texts
    assert not any("-> ready" in x for x in texts), texts
    not_ready = [e for e in flight.events if e.text.startswith("not ready to arm after 3 s at rest")]
    assert not_ready and "EKF LAND" in not_ready[0].text, texts
    land = [e for e in flight.events if "trajectory -> land" in e.text]
    assert land and land[0].t_s == 0.0, texts
    assert len(flight.record) <= 1  # nothing flown on that estimator
    assert math.isclose(core.ekf.monitor.noise_std[0], 0.00075, rel_tol=1e-6)


@pytest.mark.parametrize("scheme", ["nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi"])
def test_on_the_nominal_eight_every_scheme_stays_within_2_5_cm_on_the_noisy_mocap(scheme):
    """``eight_noisy_mocap``: the nominal eight (no mismatch, no pulses) on the same 2 mm / 5 mrad
    mocap the EKF is not told. After the rest, every scheme flies the hover and the ramp into the
    eight (the first 6 s) unheld and within 2.5 cm RMSE; over the whole 24 s (measured, not
    asserted here: ``tools/results_estimate.py eight_noisy_mocap``) 0.41 / 1.12 / 0.52 cm."""
    res = run_experiment(load_experiment("eight_noisy_mocap"), scheme, duration_s=6.0, plots=False)
    m = res.metrics
    assert m["diverged"] is False, res.events
    assert m["sim_time_s"] == pytest.approx(6.0, abs=0.01)
    assert not any("hold" in e or "land" in e for e in res.events), res.events
    assert m["ee_pos_rmse_m"] < 0.025
