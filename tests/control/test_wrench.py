"""External wrench estimate (4-4, 4-5) against the model's dynamics with a known applied wrench."""

import numpy as np
import pytest

from dsam_companion.config.core import vary
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.estimation.wrench import external_force_world, external_moment_body, rotor_force_body
from dsam_companion.model.model import DSAMModel
from dsam_companion.model.so3 import quat_to_rot_np

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


@pytest.fixture(scope="module", params=["nominal", "off-axis"])
def model(request):
    v = load_vehicle("sim_nominal")
    if request.param == "off-axis":  # off-axis arm CoG and anisotropic inertia: no term vanishes
        v = vary(
            v,
            **{
                "arm.p_ra_arm_m": np.array([0.07, 0.01, -0.02]),
                "arm.inertia_arm_kgm2": np.array([[1e-3, 1e-4, 0], [1e-4, 2e-3, 2e-4], [0, 2e-4, 1.5e-3]]),
            },
        )
    return DSAMModel(v)


def _g(model):
    return np.array([0.0, 0.0, -model.vehicle.gravity_mps2])


def test_force_estimate_recovers_a_force_at_the_end_effector(model):
    """Steady translation (omega = omega_dot = eta_dot = eta_ddot = 0): the vehicle moves as one rigid
    body, so 4-4 is exact; the accelerometer reading is built from the model's acceleration."""
    vh = model.vehicle
    q = np.r_[0.3, -0.2, 1.1, _quat([0.3, -0.5, 1.0], 0.6), 0.4, -0.3]
    v = np.r_[0.3, -0.2, 0.1, 0, 0, 0, 0, 0]
    w = np.array([1000.0, 1020.0, 990.0, 1010.0])
    F_ext = np.array([1.0, -2.0, 0.5])
    R = quat_to_rot_np(q[3:7])
    torque_rb, force_rb = model.rotors.body_wrench(w)
    M = model.mass_matrix(q)
    h = model.bias(q, v)
    J_P_E = model.ee_jacobian(q)[:3]
    a = (R @ force_rb + F_ext - h[0:3]) / vh.total_mass_kg
    tau = np.r_[R @ force_rb, M[3:8, 0:3] @ a + h[3:8] - (J_P_E.T @ F_ext)[3:8]]
    vdot = model.forward_dynamics(q, v, tau + J_P_E.T @ F_ext)
    np.testing.assert_allclose(vdot, np.r_[a, np.zeros(5)], atol=1e-10)  # the state is what we claim
    f_body = R.T @ (vdot[0:3] - _g(model))  # what an accelerometer at the base CoG reads
    est = external_force_world(R, vh.total_mass_kg, f_body, rotor_force_body(model.rotors.G1, w))
    np.testing.assert_allclose(est, F_ext, atol=1e-10)


def test_force_estimate_is_zero_in_hover_and_counts_the_tilted_rotors_side_force(model):
    vh = model.vehicle
    eta = np.array([0.5, 0.2])
    w = model.hover_rotor_speeds(eta)
    q = np.r_[0, 0, 1, 1, 0, 0, 0, eta]
    R = np.eye(3)
    _, force_rb = model.rotors.body_wrench(w)
    a = (force_rb - model.bias(q, np.zeros(8))[0:3]) / vh.total_mass_kg
    f_body = a - _g(model)
    est = external_force_world(R, vh.total_mass_kg, f_body, rotor_force_body(model.rotors.G1, w))
    np.testing.assert_allclose(est, 0.0, atol=1e-10)
    # Using only the body-z thrust (dropping the tilted rotors' y force) would report a fake force
    # unless the y forces cancel: the full G1 rows are what make it exact.
    thrust_only = np.array([0.0, 0.0, force_rb[2]])
    fake = external_force_world(R, vh.total_mass_kg, f_body, thrust_only)
    np.testing.assert_allclose(fake, [0.0, force_rb[1], 0.0], atol=1e-10)


def test_force_estimate_frames_rotate_with_the_attitude(model):
    """The same body-frame reading at two attitudes gives world forces rotated by R_IB."""
    vh = model.vehicle
    f_body = np.array([0.4, -0.1, 9.0])
    F_b = np.array([0.0, 0.3, 8.0])
    q1, q2 = _quat([1, 0, 0], 0.0), _quat([0.2, 1.0, 0.3], 0.8)
    e1 = external_force_world(quat_to_rot_np(q1), vh.total_mass_kg, f_body, F_b)
    e2 = external_force_world(quat_to_rot_np(q2), vh.total_mass_kg, f_body, F_b)
    np.testing.assert_allclose(e2, quat_to_rot_np(q2) @ e1, atol=1e-12)
    np.testing.assert_allclose(e1, vh.total_mass_kg * f_body - F_b, atol=1e-12)


@pytest.mark.parametrize("omega", [np.zeros(3), np.array([0.8, -0.5, 1.2])])
def test_moment_estimate_recovers_an_applied_moment(model, omega):
    """Arm held rigid (eta_dot = eta_ddot = 0, the joint torque that does it is solved for), a known
    external moment on the base: 4-5 with the arm coupling term M12^T R_IB f recovers it exactly,
    also while rotating (the gyroscopic term)."""
    q = np.r_[0.0, 0.0, 1.0, _quat([0.2, -0.4, 1.0], 0.5), 0.6, -0.4]
    v = np.r_[0.1, 0.0, -0.2, omega, 0.0, 0.0]
    w = np.array([990.0, 1015.0, 1005.0, 1000.0])
    M_ext = np.array([0.05, -0.03, 0.02])
    R = quat_to_rot_np(q[3:7])
    torque_rb, force_rb = model.rotors.body_wrench(w)
    M = model.mass_matrix(q)
    h = model.bias(q, v)
    rhs = np.r_[R @ force_rb, torque_rb + M_ext] - h[0:6]
    acc6 = np.linalg.solve(M[0:6, 0:6], rhs)
    tau_eta = M[6:8, 0:6] @ acc6 + h[6:8]
    vdot = model.forward_dynamics(q, v, np.r_[R @ force_rb, torque_rb + M_ext, tau_eta])
    np.testing.assert_allclose(vdot[6:8], 0.0, atol=1e-9)
    f_body = R.T @ (vdot[0:3] - _g(model))
    tau_f = model.rotors.G1_tilde[0:3] @ (w * w)
    coupling = M[3:6, 0:3] @ (R @ f_body)
    est = external_moment_body(M[3:6, 3:6], vdot[3:6], omega, tau_f, coupling)
    np.testing.assert_allclose(est, M_ext, atol=1e-9)
    printed = external_moment_body(M[3:6, 3:6], vdot[3:6], omega, tau_f)
    np.testing.assert_allclose(printed - est, -coupling, atol=1e-12)


def test_printed_moment_estimate_reports_the_arm_weight_in_hover(model):
    """Level hover, arm out, no external moment: the printed 4-5 reads the arm's weight moment about
    the base CoG as external; the coupling term removes it."""
    eta = np.array([0.3, 0.0])
    w = model.hover_rotor_speeds(eta)
    q = np.r_[0, 0, 1, 1, 0, 0, 0, eta]
    M = model.mass_matrix(q)
    f_body = -_g(model)  # hovering: a = 0, specific force = +g up
    tau_f = model.rotors.G1_tilde[0:3] @ (w * w)
    printed = external_moment_body(M[3:6, 3:6], np.zeros(3), np.zeros(3), tau_f)
    corrected = external_moment_body(M[3:6, 3:6], np.zeros(3), np.zeros(3), tau_f, M[3:6, 0:3] @ f_body)
    np.testing.assert_allclose(corrected, 0.0, atol=1e-9)
    arm_weight_moment = model.gravity(q)[3:6]  # g_2(q): the arm's gravity moment (sign of 2-14)
    assert np.linalg.norm(arm_weight_moment) > 1e-2
    np.testing.assert_allclose(printed, -arm_weight_moment, atol=1e-9)
