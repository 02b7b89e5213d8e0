"""INDI laws (4-41, 4-43, 4-48, 4-50, 4-54) against the model's forward dynamics.

The set-up of the increment tests: a model state (q, v) with body rates and joint motion, the
current actuation tau_0 and an UNKNOWN disturbance D (an end-effector force, a body torque, joint
friction) that the laws never see. The "measured" accelerations are the model's v_dot at
tau_0 + D (filtering is tested elsewhere; here x_f = x). One INDI increment, applied through the
model, must produce exactly the commanded acceleration whatever D is.
"""

import numpy as np
import pytest

from dsam_companion.config.core import vary
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.control.indi import (
    X_ETA_DOT,
    X_V,
    X_W,
    EndEffectorOffsetBody,
    MassMatrix,
    arm_pd_acceleration,
    attitude_indi_decoupled,
    attitude_indi_whole_body,
    filtered_rotor_wrench,
    position_indi_decoupled,
    position_indi_whole_body,
    virtual_inputs_from_plan,
)
from dsam_companion.model.model import DSAMModel
from dsam_companion.model.so3 import quat_to_rot_np

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


@pytest.fixture(scope="module", params=["nominal", "off-axis"])
def model(request):
    v = load_vehicle("sim_nominal")
    if request.param == "off-axis":
        v = vary(
            v,
            **{
                "arm.p_ra_arm_m": np.array([0.07, 0.015, -0.02]),
                "arm.inertia_arm_kgm2": np.array([[1e-3, 1e-4, 0], [1e-4, 2e-3, 2e-4], [0, 2e-4, 1.5e-3]]),
            },
        )
    return DSAMModel(v)


def _random_state(rng):
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(0.1, 0.8)
    qb = np.r_[np.cos(ang / 2), np.sin(ang / 2) * axis]
    q = np.r_[rng.standard_normal(3), qb, rng.uniform(-1.0, 1.0), rng.uniform(-1.5, 1.5)]
    v = np.r_[rng.standard_normal(3), rng.standard_normal(3), rng.standard_normal(2)]
    return q, v


def _setup(model, seed):
    rng = np.random.default_rng(seed)
    q, v = _random_state(rng)
    w = 1000.0 + 40.0 * rng.standard_normal(4)
    R = quat_to_rot_np(q[3:7])
    torque_rb, force_rb = model.rotors.body_wrench(w)
    tau_eta0 = 0.05 * rng.standard_normal(2)
    tau0 = np.r_[R @ force_rb, torque_rb, tau_eta0]
    J_P_E = model.ee_jacobian(q)[:3]
    D = (
        J_P_E.T @ (2.0 * rng.standard_normal(3))
        + np.r_[np.zeros(3), 0.05 * rng.standard_normal(3), -0.02 * v[6:8]]
    )
    a0 = model.forward_dynamics(q, v, tau0 + D)
    nu = a0 + np.r_[rng.standard_normal(3), 5.0 * rng.standard_normal(3), 3.0 * rng.standard_normal(2)]
    return q, v, w, tau0, D, a0, nu, rng


def test_mass_matrix_evaluator_equals_the_model(model):
    mm = MassMatrix(model.vehicle)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, _ = _random_state(rng)
        np.testing.assert_allclose(mm(q), model.mass_matrix(q), rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        mm(np.zeros(8))


def test_end_effector_offset_evaluator_equals_the_models_ee_pose(model):
    """p_b + R_IB p_be (the evaluator) is the model's end-effector position (its own function)."""
    off = EndEffectorOffsetBody(model.vehicle)
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, _ = _random_state(rng)
        p_e, _ = model.ee_pose(q)
        np.testing.assert_allclose(
            q[0:3] + quat_to_rot_np(q[3:7]) @ off(q), np.asarray(p_e).ravel(), atol=1e-12
        )
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        off(np.zeros(8))


def test_virtual_inputs_are_the_first_interval_accelerations():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((21, 17))
    acc = rng.standard_normal(8)
    dt = 0.05
    x[1, X_V] = x[0, X_V] + dt * acc[0:3]
    x[1, X_W] = x[0, X_W] + dt * acc[3:6]
    x[1, X_ETA_DOT] = x[0, X_ETA_DOT] + dt * acc[6:8]
    vi = virtual_inputs_from_plan(x, dt)
    np.testing.assert_allclose(vi.stacked, acc, atol=1e-12)
    with pytest.raises(ValueError, match="x_traj must have shape"):
        virtual_inputs_from_plan(x[:1], dt)
    with pytest.raises(ValueError, match="x_traj must have shape"):
        virtual_inputs_from_plan(x[:, :16], dt)


def test_arm_pd_is_the_nmpc_arm_model():
    eta_r, eta, eta_dot = np.array([0.3, -0.2]), np.array([0.1, 0.1]), np.array([0.5, -1.0])
    kp, kd = 100.0, 20.0
    np.testing.assert_allclose(
        arm_pd_acceleration(eta_r, eta, eta_dot, kp, kd), kp * (eta_r - eta) - kd * eta_dot, atol=1e-14
    )
    np.testing.assert_allclose(
        arm_pd_acceleration(eta_r, eta, eta_dot, kp, kd, eta_dot_r=np.array([1.0, 1.0])),
        kp * (eta_r - eta) + kd * (1.0 - eta_dot),
        atol=1e-14,
    )


def test_filtered_rotor_wrench_is_g1_tilde(model):
    w = np.array([900.0, 1100.0, 1000.0, 950.0])
    np.testing.assert_allclose(
        filtered_rotor_wrench(model.rotors.G1_tilde, w), model.rotors.reduced_wrench(w), rtol=1e-14
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_whole_body_attitude_increment_achieves_the_command_despite_an_unknown_disturbance(model, seed):
    q, v, w, tau0, D, a0, nu, _ = _setup(model, seed)
    M = model.mass_matrix(q)
    tau_b_f = model.rotors.G1_tilde[0:3] @ (w * w)
    res = attitude_indi_whole_body(
        M, tau_b_f, nu[3:6], nu[6:8], nu[0:3], a0[3:6], a0[6:8], a0[0:3], joint_torque_f=tau0[6:8]
    )
    # The other rows of the whole-body INDI (4-45) set the thrust and joint torques consistently.
    T_new = tau0[0:3] + M[0:3] @ (nu - a0)
    a1 = model.forward_dynamics(q, v, np.r_[T_new, res.torque_body_nm, res.joint_torque_nm] + D)
    np.testing.assert_allclose(a1, nu, rtol=1e-9, atol=1e-8)
    # delta_lin (4-43) is the coupling of the linear acceleration change into rows 3:8
    np.testing.assert_allclose(res.delta_lin, M[3:8, 0:3] @ (nu[0:3] - a0[0:3]), atol=1e-12)
    # without the disturbance the model is not needed: a plain inversion would miss by M^-1 D
    a_naive = model.forward_dynamics(q, v, np.r_[T_new, res.torque_body_nm, res.joint_torque_nm])
    assert np.linalg.norm(a_naive - nu) > 1e-2


@pytest.mark.parametrize("seed", [3, 4])
def test_decoupled_and_whole_body_attitude_differ_exactly_by_the_coupling_terms(model, seed):
    q, v, w, tau0, D, a0, nu, rng = _setup(model, seed)
    M = model.mass_matrix(q)
    M12, M22, M23 = M[0:3, 3:6], M[3:6, 3:6], M[3:6, 6:8]
    tau_b_f = rng.standard_normal(3)
    wb = attitude_indi_whole_body(M, tau_b_f, nu[3:6], nu[6:8], nu[0:3], a0[3:6], a0[6:8], a0[0:3])
    dec = attitude_indi_decoupled(M22, tau_b_f, nu[3:6], a0[3:6])
    coupling = M23 @ (nu[6:8] - a0[6:8]) + M12.T @ (nu[0:3] - a0[0:3])
    np.testing.assert_allclose(wb.torque_body_nm - dec.torque_body_nm, coupling, rtol=1e-12, atol=1e-14)
    assert np.linalg.norm(coupling) > 1e-3  # the comparison is not between two zeros
    # when neither the linear nor the arm acceleration is asked to change, the two laws agree
    nu2 = np.r_[a0[0:3], nu[3:6], a0[6:8]]
    wb2 = attitude_indi_whole_body(M, tau_b_f, nu2[3:6], nu2[6:8], nu2[0:3], a0[3:6], a0[6:8], a0[0:3])
    dec2 = attitude_indi_decoupled(M22, tau_b_f, nu2[3:6], a0[3:6])
    np.testing.assert_allclose(wb2.torque_body_nm, dec2.torque_body_nm, atol=1e-14)


def test_decoupled_attitude_uses_the_total_inertia():
    """4-47: M22 is the base inertia plus the arm's, moved to the base CoG (parallel axes)."""
    vh = load_vehicle("sim_nominal")
    q = np.r_[0, 0, 1, 1, 0, 0, 0, 0.4, 0.3]
    M = DSAMModel(vh).mass_matrix(q)
    eta1, eta2 = 0.4, 0.3
    c1, s1, c2, s2 = np.cos(eta1), np.sin(eta1), np.cos(eta2), np.sin(eta2)
    R_BA = np.array([[c1, 0, s1], [0, 1, 0], [-s1, 0, c1]]) @ np.array([[1, 0, 0], [0, c2, -s2], [0, s2, c2]])
    p_ba = vh.arm.p_br_body_m + R_BA @ vh.arm.p_ra_arm_m
    P = np.array([[0, -p_ba[2], p_ba[1]], [p_ba[2], 0, -p_ba[0]], [-p_ba[1], p_ba[0], 0]])
    I_tot = vh.base.inertia_body_kgm2 + R_BA @ vh.arm.inertia_arm_kgm2 @ R_BA.T - vh.arm.mass_kg * P @ P
    np.testing.assert_allclose(M[3:6, 3:6], I_tot, rtol=1e-12, atol=1e-15)
    res = attitude_indi_decoupled(M[3:6, 3:6], np.zeros(3), np.array([1.0, 2.0, 3.0]), np.zeros(3))
    np.testing.assert_allclose(res.torque_body_nm, I_tot @ [1.0, 2.0, 3.0], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_whole_body_position_increment_achieves_the_planned_acceleration(model, seed):
    q, v, w, tau0, D, a0, nu, _ = _setup(model, seed)
    M = model.mass_matrix(q)
    T_f = tau0[0:3]  # world rotor force (the scheme feeds the filtered body-z thrust vector)
    T_cmd = position_indi_whole_body(M, T_f, nu[0:3], nu[3:6], nu[6:8], a0[0:3], a0[3:6], a0[6:8])
    rest = tau0[3:8] + M[3:8] @ (nu - a0)  # the attitude/arm rows of 4-45
    a1 = model.forward_dynamics(q, v, np.r_[T_cmd, rest] + D)
    np.testing.assert_allclose(a1, nu, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("seed", [8, 9])
def test_decoupled_position_law(model, seed):
    q, v, w, tau0, D, a0, nu, _ = _setup(model, seed)
    M = model.mass_matrix(q)
    M11, M12, M13 = M[0:3, 0:3], M[0:3, 3:6], M[0:3, 6:8]
    np.testing.assert_allclose(M11, model.vehicle.total_mass_kg * np.eye(3), atol=1e-14)
    T_f = tau0[0:3]
    wb = position_indi_whole_body(M, T_f, nu[0:3], nu[3:6], nu[6:8], a0[0:3], a0[3:6], a0[6:8])
    dec = position_indi_decoupled(M11, T_f, nu[0:3], a0[0:3])
    np.testing.assert_allclose(wb - dec, M12 @ (nu[3:6] - a0[3:6]) + M13 @ (nu[6:8] - a0[6:8]), atol=1e-12)
    # Under the decoupled assumption 4-55 (angular and arm accelerations unchanged) it is exact.
    nu2 = np.r_[nu[0:3], a0[3:8]]
    dec2 = position_indi_decoupled(M11, T_f, nu2[0:3], a0[0:3])
    rest = tau0[3:8] + M[3:8] @ (nu2 - a0)
    a1 = model.forward_dynamics(q, v, np.r_[dec2, rest] + D)
    np.testing.assert_allclose(a1, nu2, rtol=1e-9, atol=1e-8)
