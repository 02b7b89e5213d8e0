"""Reference trajectories: the thesis's numbers, smoothness, and a full-state reference that is
kinematically exact and dynamically consistent with the model."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning, load_vehicle
from dsam_companion.model import DSAMModel
from dsam_companion.reference import (
    blackboard_line,
    build_reference,
    eight,
    fixed_end_effector,
    min_jerk,
    surface_writing,
    warped_time,
)


@pytest.fixture(scope="module")
def vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def sampled(traj, t_end, dt=1e-3):
    t = np.arange(0.0, t_end + dt / 2, dt)
    p = np.array([traj(tk).p_e_world_m for tk in t])
    v = np.gradient(p, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    return t, p, v, a


def test_min_jerk_and_warped_time_are_smooth():
    u = np.linspace(0, 1, 1001)
    s = np.array([min_jerk(x) for x in u])
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    t = np.linspace(0, 10, 10001)
    tau = np.array([warped_time(x, 1.0, 8.0, 2.0) for x in t])
    rate = np.gradient(tau, t)
    assert rate[0] == pytest.approx(0, abs=1e-9) and rate[-1] == pytest.approx(0, abs=1e-9)
    assert rate[t.searchsorted(5.0)] == pytest.approx(1.0, abs=1e-6)
    assert tau[-1] == pytest.approx(6.0)  # duration - ramp
    assert np.max(np.abs(np.diff(rate))) < 2e-3  # continuous rate


def test_eight_peak_speed_and_smooth_ends():
    """Erratum 7: peak speed ~ 1.8 m/s as quoted; starts and ends at rest."""
    traj = eight()
    t, p, v, a = sampled(traj, 22.0)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() == pytest.approx(2 * np.pi * 0.2 * np.sqrt(2), rel=0.01)  # 1.78 m/s
    assert 1.7 < speed.max() < 1.85
    assert speed[0] < 1e-6 and speed[-1] < 1e-6
    assert np.linalg.norm(a, axis=1).max() < 6.0  # no jumps (the thesis quotes 3.3 m/s^2 peak)
    np.testing.assert_allclose(p[0], 0.0, atol=1e-12)


@pytest.mark.parametrize("surface", ["vertical", "horizontal", "inclined"])
def test_writing_references_follow_the_thesis(surface):
    traj = surface_writing(surface=surface)
    t, p, v, a = sampled(traj, 25.0)
    g = traj(10.0)
    # the writing reference sits 1 cm behind the surface during the writing phase
    d_pen = (g.p_c_world_m - g.p_e_world_m) @ g.e_n_world
    assert d_pen == pytest.approx(0.01, abs=1e-6)
    speed = np.linalg.norm(v, axis=1)
    assert speed[0] < 1e-5  # starts at rest (min-jerk approach; one-sided difference at t = 0)
    writing = t > 5.0
    if surface == "inclined":
        # 5-9 as printed peaks at 0.3 * 0.3 pi * sqrt(2) = 0.40 m/s (the text's 0.27 m/s is
        # copied from the other two tasks)
        assert speed[writing].max() == pytest.approx(0.3 * 0.3 * np.pi * np.sqrt(2), rel=0.01)
    else:
        assert 0.24 < speed[writing].max() < 0.30  # thesis: sliding velocities up to 0.27 m/s
    assert np.linalg.norm(a, axis=1).max() < 1.5
    assert np.linalg.norm(g.n_e_world) == pytest.approx(1.0)
    assert g.f_n_ref_n == 1.0


def test_vertical_wall_values():
    g = surface_writing(surface="vertical")(4.0)
    np.testing.assert_allclose(g.p_e_world_m, [0.0, 0.96, 0.0], atol=1e-12)
    np.testing.assert_allclose(g.e_n_world, [0.0, -1.0, 0.0])
    assert g.p_c_world_m[1] == 0.95 and g.psi_rad == pytest.approx(np.pi / 2) and g.eta1_rad == 0.0


def test_blackboard_line_holds_at_minus_20_cm():
    traj = blackboard_line()
    for tk in (9.0, 12.0, 17.5):
        assert traj(tk).p_e_world_m[0] == pytest.approx(-0.2, abs=1e-12)
    assert traj(30.0).p_e_world_m[0] == pytest.approx(0.2, abs=1e-12)


def test_fixed_end_effector_keeps_the_point():
    traj = fixed_end_effector()
    ps = np.array([traj(tk).p_e_world_m for tk in np.linspace(0, 22, 50)])
    np.testing.assert_allclose(ps, 0.0)
    assert max(abs(traj(tk).eta1_rad) for tk in np.linspace(0, 22, 200)) == pytest.approx(0.5, rel=0.01)


@pytest.fixture(scope="module")
def eight_reference(vehicle):
    return build_reference(eight(), vehicle, 22.0)


@pytest.fixture(scope="module")
def wall_reference(vehicle):
    return build_reference(surface_writing(surface="vertical"), vehicle, 25.0)


@pytest.mark.parametrize("which", ["eight_reference", "wall_reference"])
def test_full_state_reference_is_consistent(which, request, vehicle):
    ref = request.getfixturevalue(which)
    model = DSAMModel(vehicle)
    idx = np.linspace(0, len(ref.t_s) - 1, 40).astype(int)
    worst_lateral = 0.0
    for k in idx:
        x = ref.x_ref[k]
        q = np.r_[x[0:3], x[6:10], x[13:15]]
        v = np.r_[x[3:6], x[10:13], x[15:17]]
        # kinematically exact: the base and joint references put the EE on its reference
        p_e, R_IE = model.ee_pose(q)
        np.testing.assert_allclose(p_e, ref.p_e_ref_world_m[k], atol=1e-9)
        assert np.linalg.norm(x[6:10]) == pytest.approx(1.0, abs=1e-12)
        # dynamically consistent: the force the base must produce is along body z
        vdot = np.r_[ref.a_b_world_mps2[k], ref.omega_dot_b_body_rad_s2[k], ref.eta_ddot_rad_s2[k]]
        gen = (
            model.mass_matrix(q) @ vdot + model.bias(q, v) - model.ee_jacobian(q)[:3].T @ ref.f_ref_world_n[k]
        )
        R_IB = model.ee_pose(np.r_[q[:7], 0.0, 0.0])[1]
        f_body = R_IB.T @ gen[:3]
        worst_lateral = max(worst_lateral, np.linalg.norm(f_body[:2]) / f_body[2])
    assert worst_lateral < 0.025


def test_reference_velocities_match_positions(eight_reference):
    ref = eight_reference
    dt = ref.dt_s
    fd = np.gradient(ref.x_ref[:, 0:3], dt, axis=0)
    np.testing.assert_allclose(ref.x_ref[:, 3:6], fd, atol=1e-9)
    fd_eta = np.gradient(ref.x_ref[:, 13:15], dt, axis=0)
    np.testing.assert_allclose(ref.x_ref[:, 15:17], fd_eta, atol=1e-9)
    speed = np.linalg.norm(ref.x_ref[:, 3:6], axis=1)
    assert speed[0] < 1e-3 and speed[-1] < 1e-3


def test_contact_reference_force_and_indicator(wall_reference):
    ref = wall_reference
    k_free = np.searchsorted(ref.t_s, 0.5)
    k_contact = np.searchsorted(ref.t_s, 10.0)
    assert ref.contact_indicator[k_free] == 0.0 and ref.contact_indicator[k_contact] == 1.0
    np.testing.assert_allclose(ref.f_ref_world_n[k_contact], [0.0, -1.0, 0.0])
    # the base leans towards the wall to push: body z has a +y component in contact
    w = ref.window(10.0, 21, 0.05)
    assert w.x_ref.shape == (21, 17) and w.u_ref.shape == (21, 6)
    np.testing.assert_allclose(w.t_s[-1], 11.0)
    assert np.all(w.u_ref[:, :4] > 500) and np.all(w.u_ref[:, :4] < 2000)


def test_window_clamps_past_the_end(eight_reference):
    w = eight_reference.window(eight_reference.duration_s + 5.0, 3, 0.05)
    np.testing.assert_allclose(w.x_ref[0], eight_reference.x_ref[-1], atol=1e-9)


@pytest.mark.parametrize("surface", ["vertical", "horizontal", "inclined"])
@pytest.mark.parametrize("behind", [0.0, 0.03])
def test_reference_penetration_depth_is_a_parameter(surface, behind):
    a = surface_writing(surface=surface)(10.0)
    b = surface_writing(surface=surface, behind_m=behind)(10.0)
    np.testing.assert_allclose(b.p_c_world_m, a.p_c_world_m)  # the surface does not move
    assert (b.p_c_world_m - b.p_e_world_m) @ b.e_n_world == pytest.approx(behind, abs=1e-9)


def test_free_eta1_points_the_arm_along_the_reference_direction(eight_reference, vehicle):
    """The eight leaves eta1 free: the joint reference keeps the EE direction exactly on n_e
    while the base pitches and rolls."""
    ref = eight_reference
    model = DSAMModel(vehicle)
    worst = 0.0
    for k in range(0, len(ref.t_s), 97):
        x = ref.x_ref[k]
        _, R_IE = model.ee_pose(np.r_[x[0:3], x[6:10], x[13:15]])
        worst = max(worst, np.linalg.norm(R_IE[:, 0] - ref.n_e_ref_world[k]))
    assert worst < 1e-9
    assert np.abs(ref.x_ref[:, 13]).max() > 0.1  # the arm really moves (the base pitches ~18 deg)


def test_joint_input_reference_reproduces_the_joint_motion(vehicle):
    ref = build_reference(eight(), vehicle, 22.0, arm_model_gains=(100.0, 20.0))
    eta, eta_dot = ref.x_ref[:, 13:15], ref.x_ref[:, 15:17]
    modelled = 100.0 * (ref.u_ref[:, 4:6] - eta) - 20.0 * eta_dot  # 4-13 with the input reference
    np.testing.assert_allclose(modelled, ref.eta_ddot_rad_s2, atol=1e-9)


@pytest.mark.parametrize("which", ["eight_reference", "wall_reference"])
def test_task_at_agrees_with_the_window(which, request):
    """The per-tick task lookup is the window's interpolation, on and between grid points and
    past both ends."""
    ref = request.getfixturevalue(which)
    ts = np.r_[-0.1, 0.0, ref.t_s[7], np.linspace(0.0, ref.duration_s, 97) + 0.0013, ref.duration_s + 1.0]
    w = ref.at(ts)
    for k, t in enumerate(ts):
        task = ref.task_at(t)
        np.testing.assert_allclose(task.p_e_ref_world_m, w.p_e_ref_world_m[k], atol=1e-12)
        np.testing.assert_allclose(task.n_e_ref_world, w.n_e_ref_world[k], atol=1e-12)
        assert task.f_n_ref_n == pytest.approx(w.f_n_ref_n[k], abs=1e-12)
        assert task.contact_indicator == pytest.approx(w.contact_indicator[k], abs=1e-12)


@pytest.mark.parametrize("which", ["eight_reference", "wall_reference"])
def test_window_is_the_linear_interpolation_of_every_field(which, request):
    """at() (one interpolation of all fields packed together) against each field interpolated on
    its own with numpy's interp, clamped at both ends; quaternions and n_e renormalised."""
    ref = request.getfixturevalue(which)
    ts = np.r_[-0.1, 0.0, ref.t_s[7], np.linspace(0.0, ref.duration_s, 61) + 0.0017, ref.duration_s + 1.0]
    w = ref.at(ts)
    # (held 1e-6 of a sample before the last one, as the table clamps)
    t_clamped = np.clip(ts, ref.t_s[0], (len(ref.t_s) - 1.000001) * ref.dt_s)
    for name in (
        "x_ref", "a_b_world_mps2", "omega_dot_b_body_rad_s2", "eta_ddot_rad_s2", "u_ref", "p_e_ref_world_m",
        "n_e_ref_world", "f_ref_world_n", "f_n_ref_n", "contact_indicator", "p_c_world_m", "e_n_world",
    ):  # fmt: skip
        table = getattr(ref, name)
        cols = table[:, None] if table.ndim == 1 else table
        expect = np.stack([np.interp(t_clamped, ref.t_s, cols[:, j]) for j in range(cols.shape[1])], axis=1)
        if name == "x_ref":
            expect[:, 6:10] /= np.linalg.norm(expect[:, 6:10], axis=1, keepdims=True)
        if name == "n_e_ref_world":
            expect /= np.linalg.norm(expect, axis=1, keepdims=True)
        got = getattr(w, name)
        got = got[:, None] if got.ndim == 1 else got
        assert got.shape == expect.shape, name
        np.testing.assert_allclose(got, expect, atol=1e-9, err_msg=name)
