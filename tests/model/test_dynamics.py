"""The DSAM model proven: M against kinetic energy from independently computed body velocities,
C v + g against an Euler–Lagrange derivation from M and V, the power identity, dT/dt, energy
conservation, and Jacobians against finite differences. Nominal and random non-nominal vehicles.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from dsam_companion.model import DSAMModel
from dsam_companion.model.so3 import quat_conj, quat_mul

from .conftest import random_state

N_STATES = 6


def model_for(vehicle, cache={}):  # noqa: B006 - deliberate per-process cache
    key = id(vehicle)
    if key not in cache:
        cache[key] = DSAMModel(vehicle)
    return cache[key]


# ---------------------------------------------------------------------------------------------
# Independent numpy kinematics (not the model's code): used to build reference quantities.
# ---------------------------------------------------------------------------------------------
def rot(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def fk(vehicle, q):
    """Arm CoG, end effector and R_IA by direct composition of the chain (2-5)."""
    R_IB = rot(q[3:7])
    R_BA = ry(q[7]) @ rx(q[8])
    a = vehicle.arm
    p_a = q[:3] + R_IB @ (a.p_br_body_m + R_BA @ a.p_ra_arm_m)
    p_e = q[:3] + R_IB @ (a.p_br_body_m + R_BA @ a.p_re_arm_m)
    return p_a, p_e, R_IB @ R_BA


def quat_exp(phi):
    ang = np.linalg.norm(phi)
    if ang < 1e-15:
        return np.array([1.0, 0, 0, 0])
    return np.r_[np.cos(ang / 2), np.sin(ang / 2) * phi / ang]


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def advance(q, v, h):
    """q moved for time h at constant generalized velocity v (exact on the quaternion)."""
    return np.r_[q[:3] + h * v[:3], qmul(q[3:7], quat_exp(h * v[3:6])), q[7:9] + h * v[6:8]]


def vee(S):
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


def fd_velocities(vehicle, q, v, h=1e-6):
    """World velocities of arm CoG and EE, world angular velocity of the arm: central differences."""
    pa_p, pe_p, R_p = fk(vehicle, advance(q, v, h))
    pa_m, pe_m, R_m = fk(vehicle, advance(q, v, -h))
    _, _, R0 = fk(vehicle, q)
    dR = (R_p - R_m) / (2 * h)
    return (pa_p - pa_m) / (2 * h), (pe_p - pe_m) / (2 * h), vee(dR @ R0.T)


def kinetic_energy_reference(vehicle, q, v):
    """T from explicit body velocities, each body's own mass and inertia (no Jacobians)."""
    va, _, wa_world = fd_velocities(vehicle, q, v)
    _, _, R_IA = fk(vehicle, q)
    I_a_world = R_IA @ vehicle.arm.inertia_arm_kgm2 @ R_IA.T
    wb = v[3:6]
    return 0.5 * (
        vehicle.base.mass_kg * v[:3] @ v[:3]
        + wb @ vehicle.base.inertia_body_kgm2 @ wb
        + vehicle.arm.mass_kg * va @ va
        + wa_world @ I_a_world @ wa_world
    )


# ---------------------------------------------------------------------------------------------
def test_mass_matrix_symmetric_positive_definite(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(1)
    for _ in range(N_STATES):
        q, _ = random_state(rng)
        M = m.mass_matrix(q)
        assert np.allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_mass_matrix_equals_kinetic_energy_of_the_bodies(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(2)
    for _ in range(N_STATES):
        q, v = random_state(rng)
        T_model = 0.5 * v @ m.mass_matrix(q) @ v
        T_ref = kinetic_energy_reference(vehicle, q, v)
        assert T_model == pytest.approx(T_ref, rel=1e-8, abs=1e-10)


def test_mass_matrix_blocks_match_appendix_a(nominal_vehicle):
    """A-23 ... A-28 as printed (erratum 2: they are right)."""
    v = nominal_vehicle
    m = model_for(v)
    rng = np.random.default_rng(3)
    q, _ = random_state(rng)
    M = m.mass_matrix(q)
    R_IB = rot(q[3:7])
    R_BA = ry(q[7]) @ rx(q[8])
    a = v.arm
    p_ba = a.p_br_body_m + R_BA @ a.p_ra_arm_m
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    r = R_BA @ a.p_ra_arm_m
    J_P_man = np.c_[np.cross(e2, r), R_BA @ np.cross(e1, a.p_ra_arm_m)]
    J_R_man = np.c_[e2, R_BA @ e1]
    S = np.array([[0, -p_ba[2], p_ba[1]], [p_ba[2], 0, -p_ba[0]], [-p_ba[1], p_ba[0], 0]])
    I_aB = R_BA @ a.inertia_arm_kgm2 @ R_BA.T
    ma = a.mass_kg
    np.testing.assert_allclose(M[:3, :3], (v.base.mass_kg + ma) * np.eye(3), atol=1e-14)
    np.testing.assert_allclose(M[3:6, 3:6], v.base.inertia_body_kgm2 + I_aB - ma * S @ S, atol=1e-14)
    np.testing.assert_allclose(M[6:, 6:], ma * J_P_man.T @ J_P_man + J_R_man.T @ I_aB @ J_R_man, atol=1e-14)
    np.testing.assert_allclose(M[:3, 3:6], -ma * R_IB @ S, atol=1e-14)
    np.testing.assert_allclose(M[:3, 6:], ma * R_IB @ J_P_man, atol=1e-14)
    np.testing.assert_allclose(M[3:6, 6:], ma * S @ J_P_man + I_aB @ J_R_man, atol=1e-14)


def lagrangian_bias(m: DSAMModel, q0: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """C v + g from the Euler–Lagrange equations of T = 1/2 v^T M v and V, in local coordinates
    x = [p, phi, eta] around q0 (q_b = q0_b (x) normalise([1, phi/2]))."""
    x = ca.SX.sym("x", 8)
    xd = ca.SX.sym("xd", 8)
    quat = quat_mul(ca.DM(q0[3:7]), ca.vertcat(1, x[3:6] / 2))
    quat = quat / ca.norm_2(quat)
    dquat = ca.jtimes(quat, x[3:6], xd[3:6])
    omega = 2 * quat_mul(quat_conj(quat), dquat)[1:4]
    q = ca.vertcat(x[0:3], quat, x[6:8])
    v = ca.vertcat(xd[0:3], omega, xd[6:8])
    M = m.fn.mass_matrix(q)
    T = 0.5 * ca.dot(v, M @ v)
    _, V = m.fn.energy(q, v)
    dT_dxd = ca.gradient(T, xd)
    h = ca.jtimes(dT_dxd, x, xd) - ca.gradient(T, x) + ca.gradient(V, x)
    Wdot_xd = ca.jtimes(v, x, xd)  # d/dt (W(x)) xd at constant xd
    bias = h - M @ Wdot_xd
    f = ca.Function("lag", [x, xd], [bias])
    x0 = np.r_[q0[:3], 0, 0, 0, q0[7:9]]
    return np.asarray(f(x0, v0)).ravel()


def test_bias_equals_euler_lagrange(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(4)
    for _ in range(N_STATES):
        q, v = random_state(rng, speed=2.0)
        ref = lagrangian_bias(m, q, v)
        np.testing.assert_allclose(m.bias(q, v), ref, rtol=1e-9, atol=1e-9 * (1 + np.abs(ref).max()))


def test_gravity_is_gradient_of_potential(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(5)
    q, _ = random_state(rng)
    g = m.gravity(q)
    h = 1e-6
    for i in range(8):
        dv = np.zeros(8)
        dv[i] = 1.0
        dV = (m.energy(advance(q, dv, h), np.zeros(8))[1] - m.energy(advance(q, dv, -h), np.zeros(8))[1]) / (
            2 * h
        )
        assert g[i] == pytest.approx(dV, abs=1e-7)
    np.testing.assert_allclose(m.bias(q, np.zeros(8)), g, atol=1e-14)


def test_power_identity_mdot_minus_2c(vehicle):
    """v^T (Mdot - 2 C) v = 0, i.e. v^T C v = 1/2 v^T Mdot v (Mdot by central differences)."""
    m = model_for(vehicle)
    rng = np.random.default_rng(6)
    for _ in range(N_STATES):
        q, v = random_state(rng, speed=2.0)
        h = 1e-6
        Mdot = (m.mass_matrix(advance(q, v, h)) - m.mass_matrix(advance(q, v, -h))) / (2 * h)
        lhs = v @ m.coriolis(q, v)
        rhs = 0.5 * v @ Mdot @ v
        assert lhs == pytest.approx(rhs, rel=1e-7, abs=1e-8)


def _rk4_function(m: DSAMModel, dt: float, tau_of_q=None):
    """One RK4 step (q, v, tau) -> (q+, v+); with ``tau_of_q`` the actuation is tau_of_q(q)
    evaluated at every stage instead of the tau argument."""
    q = ca.SX.sym("q", 9)
    v = ca.SX.sym("v", 8)
    tau = ca.SX.sym("tau", 8)

    def f(qq, vv):
        t = tau if tau_of_q is None else tau_of_q(qq)
        return m.fn.q_dot(qq, vv), m.fn.forward_dynamics(qq, vv, t)

    k1q, k1v = f(q, v)
    k2q, k2v = f(q + dt / 2 * k1q, v + dt / 2 * k1v)
    k3q, k3v = f(q + dt / 2 * k2q, v + dt / 2 * k2v)
    k4q, k4v = f(q + dt * k3q, v + dt * k3v)
    qn = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
    vn = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    qn = ca.vertcat(qn[0:3], qn[3:7] / ca.norm_2(qn[3:7]), qn[7:9])
    return ca.Function("rk4", [q, v, tau], [qn, vn])


def _simulate(m: DSAMModel, q, v, dt: float, duration_s: float, tau_of_q=None):
    n = int(round(duration_s / dt))
    step = _rk4_function(m, dt, tau_of_q).expand().mapaccum("rk4_n", n, 2)
    qs, vs = step(q, v, np.zeros((8, n)))
    return np.asarray(qs), np.asarray(vs)


def test_energy_conserved_in_unforced_flight(vehicle):
    """No actuation, gravity on: T + V constant over 2 s of fine RK4, drift < 1e-6 of the
    largest kinetic energy reached."""
    m = model_for(vehicle)
    rng = np.random.default_rng(7)
    q, v = random_state(rng, speed=1.0)
    qs, vs = _simulate(m, q, v, 5e-4, 2.0)
    energies = np.array([m.energy(qs[:, i], vs[:, i]) for i in range(0, qs.shape[1], 100)])
    E0 = sum(m.energy(q, v))
    T_scale = max(m.energy(q, v)[0], energies[:, 0].max())
    drift = np.max(np.abs(energies.sum(axis=1) - E0))
    assert drift < 1e-6 * T_scale, (drift, T_scale)


def test_kinetic_energy_conserved_when_gravity_is_cancelled(vehicle):
    """With tau = g(q) applied at every stage no work is done on the system: T stays constant,
    which exercises C v alone. Drift < 1e-6 of T over 2 s."""
    m = model_for(vehicle)
    rng = np.random.default_rng(8)
    q, v = random_state(rng, speed=1.0)
    qs, vs = _simulate(m, q, v, 5e-4, 2.0, tau_of_q=m.fn.gravity)
    T0 = m.energy(q, v)[0]
    T = np.array([m.energy(qs[:, i], vs[:, i])[0] for i in range(0, qs.shape[1], 100)])
    assert np.max(np.abs(T - T0)) < 1e-6 * T0


def test_dT_dt_equals_power_of_non_conservative_forces(vehicle):
    """dT/dt = v^T (tau - g) for an arbitrary actuation tau (central difference in time)."""
    m = model_for(vehicle)
    rng = np.random.default_rng(9)
    for _ in range(3):
        q, v = random_state(rng, speed=1.5)
        tau = rng.normal(size=8)
        dt = 1e-5
        step = _rk4_function(m, dt)
        qp, vp = (np.asarray(x).ravel() for x in step(q, v, tau))
        step_back = _rk4_function(m, -dt)
        qm, vm = (np.asarray(x).ravel() for x in step_back(q, v, tau))
        dT = (m.energy(qp, vp)[0] - m.energy(qm, vm)[0]) / (2 * dt)
        assert dT == pytest.approx(v @ (tau - m.gravity(q)), rel=1e-6, abs=1e-8)


def test_forward_dynamics_inverts_the_equation_of_motion(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(10)
    q, v = random_state(rng)
    tau = rng.normal(size=8)
    vdot = m.forward_dynamics(q, v, tau)
    np.testing.assert_allclose(m.mass_matrix(q) @ vdot + m.bias(q, v), tau, atol=1e-10)


def test_end_effector_jacobian_equals_finite_differences(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(11)
    for _ in range(N_STATES):
        q, v = random_state(rng)
        _, pe_dot, w_arm = fd_velocities(vehicle, q, v)
        J = m.ee_jacobian(q)
        np.testing.assert_allclose(J[:3] @ v, pe_dot, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(J[3:] @ v, w_arm, rtol=1e-7, atol=1e-8)


def test_ee_pose_equals_the_transformation_chain(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(12)
    q, _ = random_state(rng)
    _, p_e, R_IA = fk(vehicle, q)
    p, R = m.ee_pose(q)
    np.testing.assert_allclose(p, p_e, atol=1e-14)
    np.testing.assert_allclose(R, R_IA, atol=1e-14)
    np.testing.assert_allclose(m.arm_com(q), fk(vehicle, q)[0], atol=1e-14)


def test_q_dot_matches_eq_2_3(vehicle):
    m = model_for(vehicle)
    rng = np.random.default_rng(13)
    q, v = random_state(rng)
    h = 1e-6
    fd = (advance(q, v, h) - advance(q, v, -h)) / (2 * h)
    np.testing.assert_allclose(m.q_dot(q, v), fd, atol=1e-8)
