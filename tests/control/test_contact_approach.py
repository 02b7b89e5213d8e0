"""Contact that a pen survives: the writing reference approaches the surface at a bounded normal
speed and ramps the force up after the touch, so the first-touch force peak stays within twice
the reference force; after a writing task the mission backs off the surface before it hovers."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.sitl import load_sitl
from dsam_companion.control.schemes import ControlInput, build_scheme
from dsam_companion.model import DSAMModel
from dsam_companion.model.so3 import quat_to_rot_np
from dsam_companion.model.state import qv_from_x
from dsam_companion.reference import blackboard_line, build_reference, surface_writing
from dsam_companion.reference.trajectories import NO_SURFACE_N, NO_SURFACE_P
from dsam_companion.runtime.mission import Mission, Phase
from experiments.metrics import compute_metrics
from experiments.runner import make_trajectory, quiet_load_vehicle, run_experiment
from sitl.plant import Plant
from sitl.run import fly

T_CUT_S = 8.5  # writing_vertical cut short: the approach is over (8 s), it presses on the wall
APPROACH = dict(approach_standoff_m=0.02, approach_speed_mps=0.01, force_ramp_s=1.0, t_write_s=7.0)


def _normal_state(traj, t):
    g = traj(t)
    return float((g.p_c_world_m - g.p_e_world_m) @ g.e_n_world), g.f_n_ref_n


def test_the_approach_bounds_the_normal_speed_and_ramps_the_force():
    traj = surface_writing(surface="vertical", **APPROACH)
    t = np.arange(0.0, 8.0, 0.001)
    d, f = np.array([_normal_state(traj, tk) for tk in t]).T
    speed = np.gradient(d, t)
    near = d > -0.02 + 1e-4  # past the stand-off: the reference approaches at the bounded speed
    assert near.any() and speed[near].max() <= 0.01 * 1.001
    assert d[t < 3.0].max() < -0.0195  # the move stops at the stand-off (0.2 mm overshoot)
    assert d[-1] == pytest.approx(0.01, abs=1e-9)  # then 1 cm behind the surface, as printed
    touch = t[np.argmax(d >= 0.0)]
    assert f[t < touch].max() == 0.0  # no force asked before the reference reaches the surface
    assert f[t >= touch + 1.0].min() == pytest.approx(1.0)  # full force one ramp later
    assert np.all(np.diff(f) >= -1e-12)  # rising only


def test_a_writing_start_inside_the_approach_is_refused():
    with pytest.raises(ValueError, match="t_write_s"):
        surface_writing(surface="vertical", **{**APPROACH, "t_write_s": 5.0})
    with pytest.raises(ValueError, match="approach_speed_mps"):
        surface_writing(surface="vertical", approach_speed_mps=-1.0)


def test_the_retreat_leaves_the_surface_with_the_force_ramped_down():
    traj = surface_writing(
        surface="vertical", **APPROACH, write_duration_s=2.0, retreat_m=0.05, retreat_s=2.0
    )
    d_end, f_end = _normal_state(traj, 7.0 + 2.0 + 2.0)
    assert d_end == pytest.approx(0.01 - 0.05) and f_end == 0.0
    assert 0.0 < _normal_state(traj, 10.0)[1] < 1.0  # ramping down


@pytest.mark.parametrize("name", ["writing_vertical", "writing_horizontal", "writing_inclined"])
def test_first_touch_peak_within_twice_the_reference_force_on_every_writing_surface(name):
    """Truth feedback, NMPC-FF-CINDI, through the touch (reference at 6.75 s), the metric's 1 s
    window after it and the first of the writing."""
    exp = load_experiment(name)
    res = run_experiment(exp, "nmpc-ff-cindi", plots=False, duration_s=9.0)
    m = res.metrics
    assert not m["diverged"]
    assert 0.5 < m["force_first_touch_peak_n"] <= 2.0 * 1.0
    fn = np.linalg.norm(res.record["f_normal_world_n"], axis=1)
    t = res.record["t_s"]
    assert t[np.argmax(fn > 1e-6)] > 5.5  # the touch comes with the approach, not the move


def test_on_the_estimate_the_vertical_wall_is_touched_gently_and_kept():
    """The companion core's EKF on the SITL's sensors (NMPC-FF-CINDI), through the touch and the
    first 2 s of the writing: first-touch peak within 2 N, in contact wherever the reference
    expects it, the force within 15 %, the EE within 5 cm."""
    exp = load_experiment("writing_vertical")
    m = run_experiment(exp, "nmpc-ff-cindi", plots=False, duration_s=10.0, feedback="estimate").metrics
    assert not m["diverged"]
    assert 0.5 < m["force_first_touch_peak_n"] <= 2.0
    assert m["contact_fraction"] >= 0.95
    assert 0.85 <= m["force_normal_mean_n"] <= 1.15
    assert m["ee_pos_max_m"] <= 0.05


def test_the_first_touch_peak_metric_is_the_largest_force_of_the_first_second():
    t = np.arange(0.0, 3.0, 0.01)
    f = np.where(t >= 1.0, 1.0, 0.0)
    f[(t > 1.2) & (t < 1.3)] = 5.0
    f[t > 2.5] = 9.0  # after the transient: not the first touch
    n = len(t)
    rec = {
        "t_s": t,
        "p_e_world_m": np.zeros((n, 3)),
        "p_e_ref_world_m": np.zeros((n, 3)),
        "n_e_world": np.tile([1.0, 0.0, 0.0], (n, 1)),
        "n_e_ref_world": np.tile([1.0, 0.0, 0.0], (n, 1)),
        "f_normal_world_n": np.c_[np.zeros(n), f, np.zeros(n)],
        "contact_indicator_ref": np.ones(n),
        "f_n_ref_n": np.ones(n),
        "rotor_cmd_rad_s": np.full((n, 4), 500.0),
    }
    m = compute_metrics(rec, speed_min_rad_s=0.0, speed_max_rad_s=1000.0, contact_transient_s=1.0)
    assert m["force_first_touch_peak_n"] == 5.0
    rec["f_normal_world_n"][:] = 0.0
    m = compute_metrics(rec, speed_min_rad_s=0.0, speed_max_rad_s=1000.0)
    assert math.isnan(m["force_first_touch_peak_n"])


def test_the_contact_fraction_counts_the_expected_contact_ticks_that_touch():
    t = np.arange(0.0, 4.0, 0.01)
    n = len(t)
    i_c = np.where(t >= 1.0, 1.0, 0.0)
    f = np.where(t >= 1.5, 1.0, 0.0)  # touches 0.5 s late, then lifts off for 0.5 s
    f[(t >= 3.0) & (t < 3.5)] = 0.0
    rec = {
        "t_s": t,
        "p_e_world_m": np.zeros((n, 3)),
        "p_e_ref_world_m": np.zeros((n, 3)),
        "n_e_world": np.tile([1.0, 0.0, 0.0], (n, 1)),
        "n_e_ref_world": np.tile([1.0, 0.0, 0.0], (n, 1)),
        "f_normal_world_n": np.c_[np.zeros(n), f, np.zeros(n)],
        "contact_indicator_ref": i_c,
        "f_n_ref_n": np.ones(n),
        "rotor_cmd_rad_s": np.full((n, 4), 500.0),
    }
    m = compute_metrics(rec, speed_min_rad_s=0.0, speed_max_rad_s=1000.0)
    assert m["contact_fraction"] == pytest.approx(2.0 / 3.0)  # 2 s of the 3 s expected
    rec["contact_indicator_ref"][:] = 0.0
    m = compute_metrics(rec, speed_min_rad_s=0.0, speed_max_rad_s=1000.0)
    assert math.isnan(m["contact_fraction"])


def test_the_blackboard_line_approaches_at_the_bounded_speed_and_ramps_the_force():
    traj = blackboard_line(
        t_write_s=8.0, approach_standoff_m=0.035, approach_speed_mps=0.01, force_ramp_s=1.0
    )
    t = np.arange(0.0, 9.0, 0.001)
    d, f = np.array([_normal_state(traj, tk) for tk in t]).T
    speed = np.gradient(d, t)
    assert d[t < 3.0].max() < -0.034  # the move stops at the stand-off
    assert speed[d > -0.035 + 1e-4].max() <= 0.01 * 1.001
    assert d[-1] == pytest.approx(0.01, abs=1e-9)
    touch = t[np.argmax(d >= 0.0)]
    assert f[t < touch].max() == 0.0 and f[t >= touch + 1.0].min() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="t_write_s"):
        blackboard_line(t_write_s=5.0, approach_standoff_m=0.035, approach_speed_mps=0.01, force_ramp_s=1.0)


@pytest.fixture(scope="module")
def wall_setup():
    exp = load_experiment("writing_vertical")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = quiet_load_vehicle(exp.vehicle)
    controller = load_controller(exp.controller)
    gains = (controller.arm_model.kp_arm_per_s2, controller.arm_model.kd_arm_per_s)
    table = build_reference(  # ends pressing on the wall: the writing task cut short
        make_trajectory(exp), vehicle, T_CUT_S, transition_width_m=controller.contact.transition_width_m,
        arm_model_gains=gains,
    )  # fmt: skip
    return exp, vehicle, controller, table


def test_the_mission_backs_off_the_surface_before_it_hovers(wall_setup):
    _, vehicle, controller, table = wall_setup
    assert table.contact_indicator[-1] > 0.99  # the trajectory ends in contact
    mission = Mission(
        DSAMModel(vehicle), table, controller.nmpc.horizon_steps, controller.nmpc.step_s, ground_z_m=-1.0
    )
    mission.start_trajectory(0.0)
    mission.hover(T_CUT_S)
    e_n = table.e_n_world[-1]
    assert mission.backing_off and not mission.backoff_done(T_CUT_S + 0.5)
    assert mission.contact_reference_now(T_CUT_S) == pytest.approx((1.0, table.contact_indicator[-1]))
    moved = mission.base_reference_now(T_CUT_S + mission.backoff_s) - table.x_ref[-1, 0:3]
    np.testing.assert_allclose(moved, mission.backoff_m * e_n, atol=1e-12)
    assert mission.contact_reference_now(T_CUT_S + mission.backoff_s) == (0.0, 0.0)
    ref = mission(T_CUT_S)
    assert np.all(np.diff(ref.F_ref @ e_n) <= 1e-12) and ref.F_ref[0] @ e_n == pytest.approx(1.0, rel=0.02)
    assert mission.backoff_done(T_CUT_S + mission.backoff_s)


def test_after_a_writing_task_the_vehicle_leaves_the_wall_and_hovers_clear(wall_setup):
    """Closed loop on the plant (truth feedback): the trajectory phase ends pressing on the wall;
    the hover that follows backs off: no contact force 1 s after the back-off, EE clear of the
    wall, no divergence."""
    exp, vehicle, controller, table = wall_setup
    mission = Mission(
        DSAMModel(vehicle), table, controller.nmpc.horizon_steps, controller.nmpc.step_s, ground_z_m=-1.0
    )
    scheme = build_scheme(
        "nmpc-ff-cindi", vehicle, controller, mission, exp.scheme.variant(), deadline_s=math.inf
    )
    plant = Plant(vehicle, load_sitl(exp.sitl), seed=exp.seed, sample_sensors=False)
    plant.reset(*qv_from_x(table.x_ref[0]))
    mission.start_trajectory(0.0)
    dt = 1.0 / controller.rates.inner_rate_hz
    g_I = np.array([0.0, 0.0, -vehicle.gravity_mps2])
    t_end = table.duration_s + mission.backoff_s + 1.5
    log = []

    def step(_k, t):
        if mission.phase is Phase.TRAJECTORY and mission.trajectory_done(t):
            mission.hover(t)
        st = plant.state
        f_body = quat_to_rot_np(st.q[3:7]).T @ (st.v_dot[0:3] - g_I)
        cmd = scheme.tick(t, ControlInput(st.q, st.v, f_body, st.v[3:6], st.rotor_speed_rad_s))
        log.append((t, float(np.linalg.norm(st.contact.normal_force_world_n)), st.contact.p_ee_world_m[1]))
        return cmd.rotor_speeds_rad_s, cmd.joint_positions_rad

    n = int(round(t_end / dt))
    assert fly(plant, step, n, dt) == n
    t, fn, y_e = np.array(log).T
    assert fn[(t > 7.5) & (t < table.duration_s)].mean() > 0.5  # it was writing on the wall
    after = t > table.duration_s + mission.backoff_s + 1.0
    assert fn[after].max() == 0.0
    assert y_e[after].max() < 0.95 - 0.03  # at least 3 cm clear of the wall (y = 0.95)


def _wall_reference(n=5, depth_m=0.01):
    """A stationary NMPC reference pressing 1 N on the wall y = 0.95 (e_n = -y), the EE
    ``depth_m`` behind it; the base 0.2 m in front of the EE."""
    from dsam_companion.reference.window import NmpcReference

    e_n = np.array([0.0, -1.0, 0.0])
    p_c = np.array([0.0, 0.95, 0.0])
    p_E = p_c - depth_m * e_n
    x = np.zeros((n, 17))
    x[:, 0:3] = p_E + 0.2 * e_n
    x[:, 6] = 1.0
    return NmpcReference(
        x_ref=x, u_ref=np.zeros((n, 6)), p_E_ref=np.tile(p_E, (n, 1)), n_E_ref=np.tile([0.0, 1.0, 0.0], (n, 1)),
        F_ref=np.tile(1.0 * e_n, (n, 1)), p_c=np.tile(p_c, (n, 1)), e_n=np.tile(e_n, (n, 1)),
    )  # fmt: skip


def _tracker():
    from dsam_companion.control.indi import EndEffectorOffsetBody
    from dsam_companion.control.surface import SurfaceTracker

    vehicle = quiet_load_vehicle("sim_nominal")
    return SurfaceTracker(
        load_controller("sim").surface_tracking, EndEffectorOffsetBody(vehicle), 0.01, 0.05
    ), vehicle


def _q_with_ee_at(vehicle, y_e):
    """q (9,) of a level base with the arm straight (eta = 0), its EE at y = y_e (heading +y)."""
    from dsam_companion.control.indi import EndEffectorOffsetBody

    q = np.zeros(9)
    q[3:7] = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # yaw pi/2: body x along world y
    p_be = quat_to_rot_np(q[3:7]) @ EndEffectorOffsetBody(vehicle)(q)
    q[0:3] = np.array([0.0, y_e, 0.0]) - p_be
    return q


def test_surface_tracking_caps_the_penetration_at_a_closer_wall_and_searches_a_farther_one():
    tracker, vehicle = _tracker()
    ref = _wall_reference()
    push = np.array([0.0, -1.0, 0.0])  # the wall pushes the vehicle along e_n: 1 N
    closer = tracker.adjust(ref, 0.0, _q_with_ee_at(vehicle, 0.93), push)  # touching 2 cm early
    assert tracker.in_contact and tracker.depth_m == pytest.approx(-0.02, abs=1e-9)
    np.testing.assert_allclose(closer.p_E_ref[:, 1], 0.93 + 0.01, atol=1e-9)  # 1 cm behind the real wall
    np.testing.assert_allclose(closer.x_ref[:, 1] - ref.x_ref[:, 1], closer.p_E_ref[:, 1] - ref.p_E_ref[:, 1])
    np.testing.assert_allclose(closer.p_c[:, 1], 0.93, atol=1e-9)
    f_closer = closer.F_ref @ np.array([0.0, -1.0, 0.0])  # the expected force ramps from the touch on
    assert f_closer[0] == 0.0 and np.all(np.diff(f_closer) > 0.0) and f_closer[-1] < 1.0
    tracker.reset()
    for _ in range(100):  # 1 s without contact although the reference presses: search deeper
        farther = tracker.adjust(ref, 0.0, _q_with_ee_at(vehicle, 0.955), np.zeros(3))
    assert not tracker.in_contact and tracker.search_m == pytest.approx(0.01)
    np.testing.assert_allclose(farther.p_E_ref[:, 1], 0.96 + 0.01, atol=1e-9)
    assert tracker.overdue and not farther.F_ref.any()  # no force expected from a surface not found
    found = tracker.adjust(ref, 2.0, _q_with_ee_at(vehicle, 0.97), push)  # touched at t = 2 s
    f_n = found.F_ref @ np.array([0.0, -1.0, 0.0])  # the expected force ramps from the touch on
    assert f_n[0] == 0.0 and 0.0 < f_n[-1] < 1.0 and np.all(np.diff(f_n) > 0.0)
    assert tracker.depth_m == pytest.approx(0.02, abs=1e-9)
    # pressed in with the force ramp: from the touched wall, no step in the position reference
    np.testing.assert_allclose(found.p_E_ref[:, 1], 0.97 + 0.01 * f_n, atol=1e-9)
    for _ in range(1000):
        tracker.adjust(ref, 0.0, _q_with_ee_at(vehicle, 0.955), np.zeros(3))
    assert tracker.search_m == pytest.approx(0.03)  # bounded by max_surface_error_m
    tracker.reset()
    early = _wall_reference(depth_m=-0.005)  # still approaching, 5 mm short of the expected wall
    early.F_ref[:] = 0.0
    assert tracker.adjust(early, 0.0, _q_with_ee_at(vehicle, 0.96), np.zeros(3)) is early  # untouched
    held = tracker.adjust(early, 0.0, _q_with_ee_at(vehicle, 0.93), push)  # the wall 2 cm closer
    assert tracker.in_contact and tracker.depth_m == pytest.approx(-0.02, abs=1e-9)
    np.testing.assert_allclose(held.p_E_ref[:, 1], 0.93, atol=1e-9)  # held at the touched wall
    np.testing.assert_allclose(held.x_ref[:, 1] - early.x_ref[:, 1], held.p_E_ref[:, 1] - early.p_E_ref[:, 1])
    assert not held.F_ref.any()  # no force asked yet: none added
    pressing = _wall_reference()  # the reference asks its force (1 cm behind the expected wall)
    np.testing.assert_allclose(
        tracker.adjust(pressing, 1.0, _q_with_ee_at(vehicle, 0.93), push).p_E_ref[:, 1], 0.94
    )
    tracker.reset()
    free = _wall_reference()
    free.F_ref[:] = 0.0
    free.p_c[:], free.e_n[:] = NO_SURFACE_P, NO_SURFACE_N  # free flight: never adjusted
    assert tracker.adjust(free, 0.0, _q_with_ee_at(vehicle, 0.93), push) is free


@pytest.mark.parametrize("where", ["closer", "farther"])
def test_a_wall_2cm_off_still_gets_the_reference_force_within_20_percent(where):
    """The real wall 2 cm closer / farther than the task's (truth feedback, NMPC-FF-CINDI, the
    first 4 s of the writing): the stand-off (3.5 cm) is larger than the wall's error, so even the
    closer wall is touched at the approach speed (first-touch peak within 2 N), and surface
    tracking keeps the mean normal force within 20 %."""
    exp = load_experiment(f"writing_vertical_wall_2cm_{where}")
    m = run_experiment(exp, "nmpc-ff-cindi", plots=False, duration_s=12.0).metrics
    assert not m["diverged"]
    assert 0.8 <= m["force_normal_mean_n"] <= 1.2
    assert m["force_first_touch_peak_n"] <= 2.0
