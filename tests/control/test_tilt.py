"""Tilt-prioritised attitude (4-57 ... 4-61) and the eta1 correction (4-62)."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsam_companion.config.controller import load_controller
from dsam_companion.control.indi import arm_pd_acceleration
from dsam_companion.control.tilt import (
    TiltPrioritizedAttitude,
    attitude_error,
    attitude_error_from_qe,
    desired_attitude,
    eta1_correction,
    quat_conj,
    quat_mul,
    quat_to_rot,
    rot_to_quat,
)
from dsam_companion.model.so3 import quat_to_rot_np

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]


def _angle_between(qa, qb):
    d = quat_mul(quat_conj(qa), qb)
    return 2.0 * math.atan2(np.linalg.norm(d[1:]), abs(d[0]))


unit3 = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1)
angles = st.floats(-3.0, 3.0)


@pytest.fixture(scope="module")
def params():
    return load_controller("sim").attitude


def test_quaternion_helpers_match_the_model():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        np.testing.assert_allclose(quat_to_rot(q), quat_to_rot_np(q), atol=1e-15)
        q2 = rot_to_quat(quat_to_rot(q))
        np.testing.assert_allclose(q2, q if q[0] >= 0 else -q, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(T_dir=unit3, T_mag=st.floats(0.5, 30.0), axis=unit3, ang=angles)
def test_desired_attitude_has_z_along_thrust_and_x_in_the_yaw_plane(T_dir, T_mag, axis, ang):
    T = T_mag * np.asarray(T_dir) / np.linalg.norm(T_dir)
    q_r = _quat(axis, ang)
    x_c = quat_to_rot(q_r)[:, 0]
    z_hat = T / np.linalg.norm(T)
    if np.linalg.norm(np.cross(z_hat, x_c)) < 1e-3:
        return  # degenerate case, tested separately
    R_d = quat_to_rot(desired_attitude(T, q_r))
    np.testing.assert_allclose(R_d.T @ R_d, np.eye(3), atol=1e-12)
    assert np.linalg.det(R_d) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R_d[:, 2], z_hat, atol=1e-12)  # 4-59: z_d = T / |T|
    assert abs(R_d[:, 0] @ np.cross(z_hat, x_c)) < 1e-12  # x_d in span(z_d, x_c)
    assert R_d[:, 0] @ x_c > 0.0  # and on x_c's side: the heading is kept, not flipped


def test_desired_attitude_degenerate_cases():
    q_r = _quat([0.1, 0.2, 1.0], 0.7)
    np.testing.assert_allclose(desired_attitude(np.zeros(3), q_r), q_r, atol=1e-15)
    x_c = quat_to_rot(q_r)[:, 0]
    R_d = quat_to_rot(desired_attitude(5.0 * x_c, q_r))  # thrust along the predicted yaw axis
    np.testing.assert_allclose(R_d[:, 2], x_c, atol=1e-12)
    np.testing.assert_allclose(R_d.T @ R_d, np.eye(3), atol=1e-12)


def test_zero_error_and_zero_command_at_the_reference(params):
    q_r = _quat([0.3, -0.2, 1.0], 1.1)
    T = 9.5 * quat_to_rot(q_r)[:, 2]  # thrust along the reference's body z
    q_d = desired_attitude(T, q_r)
    assert _angle_between(q_d, q_r) < 1e-9
    err = attitude_error(q_r, q_d)
    np.testing.assert_allclose(err.reduced, 0.0, atol=1e-9)
    np.testing.assert_allclose(err.yaw, 0.0, atol=1e-9)
    ctl = TiltPrioritizedAttitude(dataclasses.replace(params, K_rate=np.array([5.0, 5.0, 3.0])))
    w_r = np.array([0.2, -0.1, 0.3])
    cmd = ctl.command(q_r, w_r, T, q_r, w_r, np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(
        cmd.omega_dot_cmd_body, [1.0, 2.0, 3.0] if params.use_mpc_feedforward else 0.0, atol=1e-7
    )


def test_pure_tilt_and_pure_yaw_errors_separate():
    q = _quat([0.2, 0.5, 1.0], 0.9)
    q_tilt = quat_mul(q, _quat([1.0, -0.4, 0.0], 0.3))  # body-frame rotation about a body x-y axis
    e = attitude_error(q, q_tilt)
    np.testing.assert_allclose(e.yaw, 0.0, atol=1e-12)
    axis = np.array([1.0, -0.4, 0.0]) / np.linalg.norm([1.0, -0.4, 0.0])
    np.testing.assert_allclose(e.reduced, math.sin(0.15) * axis, atol=1e-12)
    q_yaw = quat_mul(q, _quat([0.0, 0.0, 1.0], -0.4))
    e = attitude_error(q, q_yaw)
    np.testing.assert_allclose(e.reduced, 0.0, atol=1e-12)
    np.testing.assert_allclose(e.yaw, [0.0, 0.0, math.sin(-0.2)], atol=1e-12)


def test_reduced_yaw_split_is_tilt_then_yaw():
    """q_e = q_red (x) q_yaw with q_red = [sqrt(w^2+z^2), e_red] and q_yaw about z (eqs. 26, 27)."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        qe = rng.standard_normal(4)
        qe /= np.linalg.norm(qe)
        e = attitude_error_from_qe(qe)
        n = math.hypot(qe[0], qe[3])
        q_red = np.r_[n, e.reduced[0], e.reduced[1], 0.0]
        q_yaw = np.r_[qe[0] / n, 0.0, 0.0, e.yaw[2]]
        np.testing.assert_allclose(quat_mul(q_red, q_yaw), qe, atol=1e-12)


def test_command_is_invariant_to_the_quaternion_sign(params):
    ctl = TiltPrioritizedAttitude(params)
    q = _quat([0.3, 0.1, 1.0], 0.5)
    T = np.array([1.0, -2.0, 9.0])
    q_r = _quat([0.0, 0.0, 1.0], 2.0)
    a = ctl.command(q, np.zeros(3), T, q_r, np.zeros(3), np.zeros(3)).omega_dot_cmd_body
    b = ctl.command(-q, np.zeros(3), T, -q_r, np.zeros(3), np.zeros(3)).omega_dot_cmd_body
    np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 1.2, math.pi])
def test_body_frame_error_turns_the_body_towards_the_desired_tilt(params, yaw):
    """A yawed, tilted base: rotating (in B) along the command must reduce the tilt error. The
    printed order q_d (x) q^-1 is the world-frame error and turns the wrong way once yawed."""
    ctl = TiltPrioritizedAttitude(dataclasses.replace(params, K_rate=np.zeros(3), use_mpc_feedforward=False))
    q = quat_mul(_quat([0, 0, 1], yaw), _quat([1.0, 0.3, 0.0], 0.2))
    q_r = q.copy()
    T = 9.0 * quat_to_rot(quat_mul(q, _quat([0.0, 1.0, 0.0], 0.25)))[:, 2]  # 0.25 rad more pitch
    cmd = ctl.command(q, np.zeros(3), T, q_r, np.zeros(3), np.zeros(3)).omega_dot_cmd_body

    def tilt_after(omega_dir):
        h = 1e-3
        step = _quat(omega_dir, h) if np.linalg.norm(omega_dir) > 0 else np.r_[1.0, 0, 0, 0]
        z_new = quat_to_rot(quat_mul(q, step))[:, 2]  # body-frame increment
        return math.acos(np.clip(z_new @ T / np.linalg.norm(T), -1, 1))

    tilt0 = math.acos(quat_to_rot(q)[:, 2] @ T / np.linalg.norm(T))
    assert tilt_after(cmd) < tilt0 - 5e-4  # moves about as fast as a step of 1e-3 rad can
    printed = quat_mul(desired_attitude(T, q_r), quat_conj(q))  # 4-3-3's q_d (x) q^-1
    e_pr = attitude_error_from_qe(printed).reduced
    if yaw == math.pi:
        assert tilt_after(e_pr) > tilt0  # the printed order increases the tilt error
    if yaw == 0.0:
        assert tilt_after(e_pr) < tilt0  # ...and is harmless without yaw: why it goes unnoticed


def test_feedforward_flag_adds_exactly_the_mpc_acceleration(params):
    on = TiltPrioritizedAttitude(dataclasses.replace(params, use_mpc_feedforward=True))
    off = TiltPrioritizedAttitude(dataclasses.replace(params, use_mpc_feedforward=False))
    args = (
        _quat([1, 2, 3], 0.3),
        np.array([0.1, 0.2, 0.0]),
        np.array([0.5, 0.5, 9.0]),
        _quat([0, 0, 1], 0.4),
    )
    ff = np.array([3.0, -1.0, 0.5])
    a = on.command(*args, np.zeros(3), ff).omega_dot_cmd_body
    b = off.command(*args, np.zeros(3), ff).omega_dot_cmd_body
    np.testing.assert_allclose(a - b, ff, atol=1e-12)


def test_rate_term_uses_K_rate(params):
    ctl = TiltPrioritizedAttitude(
        dataclasses.replace(params, K_rate=np.array([2.0, 3.0, 4.0]), use_mpc_feedforward=False)
    )
    q = _quat([0, 0, 1], 0.2)
    T = 9.0 * quat_to_rot(q)[:, 2]
    cmd = ctl.command(q, np.array([0.1, 0.0, -0.1]), T, q, np.array([0.3, 0.2, 0.1]), np.zeros(3))
    np.testing.assert_allclose(cmd.omega_dot_cmd_body, [2.0 * 0.2, 3.0 * 0.2, 4.0 * 0.2], atol=1e-9)


def test_eta1_correction_keeps_the_arm_world_pitch_acceleration():
    """With 4-62, the PD arm model's joint-1 acceleration cancels the extra body pitch acceleration
    asked by the tilt layer: omega_dot_y + eta1_ddot (the arm's pitch acceleration, both about body
    y) is the NMPC's. Joint 2 is untouched."""
    c = load_controller("sim").arm_model
    kp, kd = c.kp_arm_per_s2, c.kd_arm_per_s
    eta, eta_dot = np.array([0.2, -0.4]), np.array([0.3, 0.1])
    eta_r_mpc = np.array([0.35, -0.2])
    wdot_mpc = np.array([0.5, -1.0, 0.2])
    wdot_cmd = np.array([2.0, 4.0, -1.0])
    eta_r = eta1_correction(eta_r_mpc, wdot_cmd, wdot_mpc, kp)
    assert eta_r[1] == eta_r_mpc[1]
    assert eta_r[0] < eta_r_mpc[0]  # more nose-down pitch acceleration asked -> joint 1 gives way
    a_new = arm_pd_acceleration(eta_r, eta, eta_dot, kp, kd)
    a_mpc = arm_pd_acceleration(eta_r_mpc, eta, eta_dot, kp, kd)
    assert wdot_cmd[1] + a_new[0] == pytest.approx(wdot_mpc[1] + a_mpc[0], abs=1e-12)
    with pytest.raises(ValueError, match="kp_arm"):
        eta1_correction(eta_r_mpc, wdot_cmd, wdot_mpc, 0.0)
