"""NMPC-FF (thesis 4-1): the OCP's dynamics against an independent numpy formulation of the model,
the cost terms against hand computation, the RTI solution against its own constraints and
optimality, compiled against interpreted, contact awareness, fallbacks and bad inputs.

The compiled solver is built once per module (and cached on disk across runs). Every solver
used here gets a generous deadline: no test depends on how fast the machine is, except the one
that sets an impossible deadline on purpose.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dsam_companion.config import ParameterWarning
from dsam_companion.config.controller import load_controller
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.control.nmpc import NmpcFF, NmpcReference, NmpcSolution
from dsam_companion.model import DSAMModel
from dsam_companion.model.so3 import quat_to_rot_np

RELAXED_DEADLINE_S = 5.0


def _vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


@pytest.fixture(scope="module")
def vehicle():
    return _vehicle()


@pytest.fixture(scope="module")
def controller():
    return load_controller("sim")


@pytest.fixture(scope="module")
def nmpc(vehicle, controller):
    return NmpcFF(vehicle, controller, deadline_s=RELAXED_DEADLINE_S)


@pytest.fixture(scope="module")
def nmpc_interp(vehicle, controller):
    return NmpcFF(vehicle, controller, codegen=False, deadline_s=RELAXED_DEADLINE_S)


@pytest.fixture(scope="module")
def variants(vehicle, controller, nmpc):
    """The ablations of 5-1-4 (compiled; they share nmpc's library)."""
    out = {"full": nmpc}
    for name, dyn, cost in (("unaware", False, False), ("dyn_only", True, False), ("cost_only", False, True)):
        out[name] = NmpcFF(
            vehicle,
            controller,
            force_in_dynamics=dyn,
            force_in_cost=cost,
            deadline_s=RELAXED_DEADLINE_S,
        )
    return out


@pytest.fixture()
def fresh(nmpc):
    nmpc.reset()
    nmpc.deadline_s = RELAXED_DEADLINE_S
    return nmpc


# ---------------------------------------------------------------------------------------------
# an independent numpy formulation of the OCP's continuous dynamics, from the model's numeric API
# ---------------------------------------------------------------------------------------------
class NumpyPlant:
    def __init__(self, vehicle, controller):
        self.m = DSAMModel(vehicle)
        self.kp = controller.arm_model.kp_arm_per_s2
        self.kd = controller.arm_model.kd_arm_per_s

    def xdot(self, x, u, f_ee=None, f_dist=None, m_dist=None):
        """f_dist (world) / m_dist (body): a force / torque on the base, through the model's 2-15."""
        f_ee = np.zeros(3) if f_ee is None else f_ee
        m = self.m
        q = np.r_[x[0:3], x[6:10], x[13:15]]
        v = np.r_[x[3:6], x[10:13], x[15:17]]
        M, h, J = m.mass_matrix(q), m.bias(q, v), m.ee_jacobian(q)
        torque_b, force_b = m.rotors.body_wrench(u[0:4])
        tau = np.r_[quat_to_rot_np(x[6:10]) @ force_b, torque_b] + (J[0:3].T @ f_ee)[0:6]
        if f_dist is not None or m_dist is not None:
            R = quat_to_rot_np(x[6:10])
            fd = np.zeros(3) if f_dist is None else np.asarray(f_dist, float)
            md = np.zeros(3) if m_dist is None else np.asarray(m_dist, float)
            tau = tau + m.generalized_force(q, md, R.T @ fd)[0:6]
        eta_ddot = self.kp * (u[4:6] - x[13:15]) - self.kd * x[15:17]
        a = np.linalg.solve(M[0:6, 0:6], tau - h[0:6] - M[0:6, 6:8] @ eta_ddot)
        w, qx, qy, qz = x[6:10]
        Lam = np.array([[-qx, -qy, -qz], [w, -qz, qy], [qz, w, -qx], [-qy, qx, w]])
        return np.r_[x[3:6], a[0:3], 0.5 * Lam @ x[10:13], a[3:6], x[15:17], eta_ddot]

    def step(self, x, u, dt, f_ee=None, f_dist=None, m_dist=None):
        k1 = self.xdot(x, u, f_ee, f_dist, m_dist)
        k2 = self.xdot(x + 0.5 * dt * k1, u, f_ee, f_dist, m_dist)
        k3 = self.xdot(x + 0.5 * dt * k2, u, f_ee, f_dist, m_dist)
        k4 = self.xdot(x + dt * k3, u, f_ee, f_dist, m_dist)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[6:10] /= np.linalg.norm(x[6:10])
        return x


@pytest.fixture(scope="module")
def plant(vehicle, controller):
    return NumpyPlant(vehicle, controller)


def random_state(rng, nmpc, scale):
    x = nmpc.hover_state()
    x[3:6] = rng.normal(size=3) * scale
    q = np.r_[1.0, rng.normal(size=3) * 0.15]
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rng.normal(size=3) * scale
    x[13:15] = rng.normal(size=2) * 0.3
    x[15:17] = rng.normal(size=2) * scale
    return x


def quat_yaw(psi):
    return np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])


# ---------------------------------------------------------------------------------------------
# dynamics
# ---------------------------------------------------------------------------------------------
def test_continuous_dynamics_equal_independent_numpy_formulation(nmpc, plant):
    rng = np.random.default_rng(1)
    for _ in range(10):
        x = random_state(rng, nmpc, 1.0)
        u = np.r_[rng.uniform(600, 1400, 4), rng.uniform(-1, 1, 2)]
        f = rng.normal(size=3)
        ref = plant.xdot(x, u, f)
        assert np.allclose(nmpc.continuous_dynamics(x, u, f), ref, rtol=1e-10, atol=1e-10)


def test_disturbance_wrench_is_a_force_and_torque_on_the_base(nmpc, plant, vehicle):
    """The offset-free model's [F_dist (world); M_dist (body)] equals the model's generalized force
    of that base wrench (2-15), and with the rotors off and the arm held the whole vehicle obeys
    Newton: m_total a_CoM = F_dist + m_total g_I (the base force moves the composite body)."""
    rng = np.random.default_rng(4)
    for _ in range(6):
        x = random_state(rng, nmpc, 1.0)
        u = np.r_[rng.uniform(600, 1400, 4), rng.uniform(-1, 1, 2)]
        f, fd, md = rng.normal(size=3), rng.normal(size=3), 0.1 * rng.normal(size=3)
        ref = plant.xdot(x, u, f, fd, md)
        assert np.allclose(nmpc.continuous_dynamics(x, u, f, fd, md), ref, rtol=1e-10, atol=1e-10)
        assert not np.allclose(ref, plant.xdot(x, u, f), atol=1e-3)  # it does act
    m_b, m_a = vehicle.base.mass_kg, vehicle.arm.mass_kg
    for eta in ([0.0, 0.0], [0.5, -0.4]):
        x = nmpc.hover_state(eta=eta)
        x[6:10] = [np.cos(0.2), np.sin(0.2) * 0.6, 0.0, np.sin(0.2) * 0.8]
        u = np.r_[0.0, 0.0, 0.0, 0.0, eta]  # rotors off, arm held (eta_ddot = 0), at rest
        fd = np.array([0.7, -1.1, 3.0])
        xd = nmpc.continuous_dynamics(x, u, f_dist_world=fd)
        R = quat_to_rot_np(x[6:10])
        q = np.r_[x[0:3], x[6:10], x[13:15]]
        p_ba_body = R.T @ (DSAMModel(vehicle).arm_com(q) - x[0:3])
        a_b, w_dot = xd[3:6], xd[10:13]
        a_arm = a_b + R @ np.cross(w_dot, p_ba_body)  # rigid, at rest
        g_I = np.array([0.0, 0.0, -vehicle.gravity_mps2])
        np.testing.assert_allclose(m_b * a_b + m_a * a_arm, fd + (m_b + m_a) * g_I, atol=1e-9)


def test_hover_speeds_are_an_equilibrium_of_the_dynamics(nmpc):
    for eta in ([0.0, 0.0], [0.4, -0.3]):
        x = nmpc.hover_state(eta=eta)
        u = nmpc.hover_input(eta)
        assert np.max(np.abs(nmpc.continuous_dynamics(x, u))) < 1e-9
        assert np.allclose(nmpc.discrete_dynamics(x, u), x, atol=1e-10)


def test_discrete_dynamics_is_a_fourth_order_step_of_the_model(vehicle, controller, nmpc, plant):
    """f_d against a 1e-12-accurate integration of the numpy plant; two RK4 sub-steps shrink the
    error ~20x (4th order: ratio 16..32), so the difference is discretisation, not modelling."""
    nmpc2 = NmpcFF(vehicle, controller, codegen=False, substeps=2)
    rng = np.random.default_rng(2)
    for scale, joint_step in ((0.1, 0.0), (1.0, 0.3)):
        x = random_state(rng, nmpc, scale)
        u = np.r_[nmpc.hover_input([0, 0])[:4] + rng.normal(size=4) * 50 * scale, x[13:15] + joint_step]
        f = rng.normal(size=3)
        sol = solve_ivp(
            lambda t, y, u=u, f=f: plant.xdot(y, u, f),
            (0.0, nmpc.step_s),
            x,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        x_exact = sol.y[:, -1]
        x_exact[6:10] /= np.linalg.norm(x_exact[6:10])
        e1 = np.max(np.abs(nmpc.discrete_dynamics(x, u, f) - x_exact))
        e2 = np.max(np.abs(nmpc2.discrete_dynamics(x, u, f) - x_exact))
        assert e1 < (1e-3 if joint_step == 0 else 1e-2)
        assert 12.0 < e1 / e2 < 40.0


def test_discrete_dynamics_keep_the_quaternion_unit(nmpc):
    rng = np.random.default_rng(3)
    x = random_state(rng, nmpc, 2.0)
    u = np.r_[700.0, 1300.0, 900.0, 1200.0, 0.5, -0.5]
    xn = nmpc.discrete_dynamics(x, u)
    assert abs(np.linalg.norm(xn[6:10]) - 1.0) < 1e-14


def test_stage_linearisation_equals_finite_differences_of_the_discrete_dynamics(nmpc):
    """A, B of the compiled step (propagated sensitivities through RK4) against central
    differences of the public f_d."""
    rng = np.random.default_rng(4)
    ocp = nmpc._ocp
    x = random_state(rng, nmpc, 0.8)
    u = np.r_[rng.uniform(800, 1200, 4), rng.uniform(-0.5, 0.5, 2)]
    ref = NmpcReference.stationary(nmpc, nmpc.hover_state())
    p = ref.stage_matrix(nmpc.N)[0]
    fd_, md_ = np.array([0.4, -0.7, 1.1]), np.array([0.02, -0.05, 0.01])  # a disturbance wrench too
    gap, A, B, *_ = ocp.stage_lin(x, u, np.zeros(17), p, np.zeros(3), nmpc.theta, np.r_[fd_, md_])
    A, B = np.asarray(A), np.asarray(B) / ocp.u_scale  # B is w.r.t. scaled inputs

    def f_d(x, u):
        return nmpc.discrete_dynamics(x, u, f_dist_world=fd_, m_dist_body=md_)

    assert np.allclose(np.asarray(gap).ravel(), f_d(x, u))
    assert not np.allclose(f_d(x, u), nmpc.discrete_dynamics(x, u), atol=1e-3)
    h = 1e-6
    for j in range(17):
        d = np.zeros(17)
        d[j] = h
        fd = (f_d(x + d, u) - f_d(x - d, u)) / (2 * h)
        assert np.allclose(A[:, j], fd, rtol=1e-5, atol=1e-6), j
    for j in range(6):
        d = np.zeros(6)
        d[j] = h * (1e3 if j < 4 else 1.0)
        fd = (f_d(x, u + d) - f_d(x, u - d)) / (2 * d[j])
        assert np.allclose(B[:, j], fd, rtol=1e-5, atol=1e-8), j


# ---------------------------------------------------------------------------------------------
# costs (4-19 ... 4-30) by hand
# ---------------------------------------------------------------------------------------------
def test_objective_terms_match_hand_computation(nmpc, controller):
    W = controller.nmpc.weights
    N = nmpc.N
    x = nmpc.hover_state()
    u_h = nmpc.hover_input([0.0, 0.0])
    X = np.tile(x, (N + 1, 1))
    U = np.tile(u_h, (N, 1))
    base = NmpcReference.stationary(nmpc, x)
    assert nmpc.objective(X, U, base) == pytest.approx(0.0, abs=1e-20)

    # base and end-effector position (4-19, 4-25): reference shifted by d in y
    d = 0.1
    ref = NmpcReference.stationary(nmpc, x)
    ref.x_ref[:, 1] += d
    ref.p_E_ref[:, 1] += d
    assert nmpc.objective(X, U, ref) == pytest.approx((N + 1) * (W.Q_p_B[1] + W.Q_p_E[1]) * d**2, rel=1e-12)

    # attitude (4-21) and end-effector direction (4-26): reference yawed by psi
    psi = 0.3
    xr = x.copy()
    xr[6:10] = quat_yaw(psi)
    ref = NmpcReference.stationary(nmpc, xr, p_E_ref=base.p_E_ref[0], n_E_ref=[np.cos(psi), np.sin(psi), 0.0])
    e_n = np.array([1.0 - np.cos(psi), -np.sin(psi), 0.0])
    expect = (N + 1) * (W.Q_q_B[2] * np.sin(psi / 2) ** 2 + np.sum(W.Q_n_E * e_n**2))
    assert nmpc.objective(X, U, ref) == pytest.approx(expect, rel=1e-12)

    # body rate (4-22): the reference rate is expressed in the yawed reference frame B_r
    xr[10:13] = [0.2, 0.0, 0.0]
    ref.x_ref[:] = xr
    e_w = -np.array([np.cos(psi), np.sin(psi), 0.0]) * 0.2
    assert nmpc.objective(X, U, ref) == pytest.approx(
        expect + (N + 1) * np.sum(W.Q_omega * e_w**2), rel=1e-12
    )

    # rotor speeds (4-27, divided by the documented scale) and the modelled joint acceleration
    scale = controller.nmpc.rotor_speed_cost_scale_rad_s
    kp = controller.arm_model.kp_arm_per_s2
    U2 = U.copy()
    U2[:, 0] += 100.0
    U2[:, 5] += 0.01
    expect = N * (W.Q_u[0] * (100.0 / scale) ** 2 + W.Q_eta_ddot[1] * (kp * 0.01) ** 2)
    assert nmpc.objective(X, U2, base) == pytest.approx(expect, rel=1e-12)

    # velocity, joint angle and rate (4-20, 4-23, 4-24) on the terminal state only
    X2 = X.copy()
    X2[N, 3:6] = [0.1, 0.0, 0.0]
    X2[N, 14] = 0.05
    X2[N, 16] = 0.2
    p_e, n_e = nmpc.ee_position_direction(X2[N])
    e_pe, e_ne = p_e - base.p_E_ref[N], n_e - base.n_E_ref[N]
    expect = (
        W.Q_v[0] * 0.01
        + W.Q_eta[1] * 0.05**2
        + W.Q_eta_dot[1] * 0.04
        + np.sum(W.Q_p_E * e_pe**2)
        + np.sum(W.Q_n_E * e_ne**2)
    )
    assert nmpc.objective(X2, U, base) == pytest.approx(expect, rel=1e-10)


def test_force_cost_matches_4_6_and_4_28(variants, controller):
    """e_f = max(0, i_c F_hat^T e_n + k d_pen) - ||F_ref|| with i_c from the reference penetration."""
    k = controller.contact.k_p_contact_n_per_m
    Qf = controller.nmpc.weights.Q_f
    nm = variants["full"]
    N = nm.N
    x = nm.hover_state()
    p_e, _ = nm.ee_position_direction(x)
    e_n = np.array([-1.0, 0.0, 0.0])
    X = np.tile(x, (N + 1, 1))
    U = np.tile(nm.hover_input([0, 0]), (N, 1))
    for wall_gap, behind, F_hat, i_c in (
        (-0.02, 0.03, -0.7, 1.0),
        (0.0, -0.02, -0.7, 0.0),
        (0.0, 0.0, -0.7, 0.5),
    ):
        # wall 'wall_gap' beyond the EE (negative: EE already 2 cm behind it); reference 'behind' m
        # behind the wall
        wall_x = p_e[0] + wall_gap
        ref = NmpcReference.stationary(
            nm,
            x,
            p_E_ref=p_e + [wall_gap + behind, 0, 0],
            F_ref=1.5 * e_n,
            p_c=[wall_x, 0, 0],
            e_n=e_n,
            F_hat=[F_hat, 0.0, 0.0],
        )
        d_pen = (wall_x - p_e[0]) * -1.0
        e_f = max(0.0, i_c * F_hat * -1.0 + k * d_pen) - 1.5
        e_pe = p_e - ref.p_E_ref[0]
        expect = (N + 1) * (Qf * e_f**2 + np.sum(controller.nmpc.weights.Q_p_E * e_pe**2))
        assert nm.objective(X, U, ref) == pytest.approx(expect, rel=1e-12)
        assert np.allclose(nm.dynamics_force(ref), i_c * 1.5 * e_n)
        # the ablations drop exactly their term
        assert variants["dyn_only"].objective(X, U, ref) == pytest.approx(
            expect - (N + 1) * Qf * e_f**2, rel=1e-12, abs=1e-12
        )
        assert np.allclose(variants["cost_only"].dynamics_force(ref), 0.0)


# ---------------------------------------------------------------------------------------------
# the RTI solution
# ---------------------------------------------------------------------------------------------
def test_hover_reference_keeps_hover(fresh):
    x = fresh.hover_state(position=(0.3, -0.2, 1.5))
    ref = NmpcReference.stationary(fresh, x)
    sol = fresh.solve(x, ref)
    assert isinstance(sol, NmpcSolution)
    assert sol.ok and sol.status == 0 and sol.fallback_used is None
    assert np.allclose(sol.u0, fresh.hover_input([0, 0]), rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(sol.x_traj - x)) < 1e-8
    assert sol.cost < 1e-12
    assert sol.x_traj.shape == (fresh.N + 1, 17) and sol.u_traj.shape == (fresh.N, 6)


def _max_gap(nm, sol, ref):
    F = nm.dynamics_force(ref)
    return max(
        np.max(np.abs(sol.x_traj[k + 1] - nm.discrete_dynamics(sol.x_traj[k], sol.u_traj[k], F[k])))
        for k in range(nm.N)
    )


def offset_problem(nm):
    """Hover reference, vehicle 5 cm off, yawed 0.05 rad and turning: inside the region where
    repeated full Gauss-Newton steps at a fixed state converge (see the module doc)."""
    x_ref = nm.hover_state(position=(0.0, 0.0, 1.0))
    x0 = x_ref.copy()
    x0[0:3] += [0.05, -0.033, 0.017]
    x0[6:10] = quat_yaw(0.05)
    x0[10:13] = [0.1, -0.05, 0.05]
    return x0, NmpcReference.stationary(nm, x_ref)


def test_rti_converges_to_a_trajectory_of_its_own_dynamics(fresh):
    x0, ref = offset_problem(fresh)
    first = fresh.solve(x0, ref, shift_s=0.0)
    assert first.ok
    sol = fresh.solve(x0, ref, iterations=15, shift_s=0.0)
    assert sol.ok
    assert _max_gap(fresh, sol, ref) < 1e-7
    assert sol.max_gap < 1e-6  # the solver's own measure, at its last linearisation point
    assert np.all(sol.u_traj >= fresh.u_min - 1e-9) and np.all(sol.u_traj <= fresh.u_max + 1e-9)
    assert np.allclose(np.linalg.norm(sol.x_traj[:, 6:10], axis=1), 1.0, atol=1e-12)


def test_converged_rti_solution_is_a_local_minimum(fresh):
    """Feasible perturbations (roll-outs of perturbed inputs) never lower the objective."""
    x0, ref = offset_problem(fresh)
    sol = fresh.solve(x0, ref, iterations=20, shift_s=0.0)
    assert sol.ok and _max_gap(fresh, sol, ref) < 1e-8
    assert np.all(sol.u_traj[:, :4] > fresh.u_min[:4] + 50) and np.all(
        sol.u_traj[:, :4] < fresh.u_max[:4] - 50
    )

    def rollout(U):
        X = [x0]
        for k in range(fresh.N):
            X.append(fresh.discrete_dynamics(X[-1], U[k]))
        return np.array(X)

    J0 = fresh.objective(rollout(sol.u_traj), sol.u_traj, ref)
    assert J0 == pytest.approx(fresh.objective(sol.x_traj, sol.u_traj, ref), rel=1e-8)
    rng = np.random.default_rng(5)
    scale = np.r_[np.full(4, 5.0), 0.005, 0.005]
    for _ in range(8):
        dU = rng.normal(size=sol.u_traj.shape) * scale
        for s in (1.0, -1.0):
            U = sol.u_traj + s * dU
            assert fresh.objective(rollout(U), U, ref) >= J0 - 1e-9 * max(1.0, J0)


def test_inputs_stay_within_bounds_when_the_reference_asks_for_more(fresh):
    x = fresh.hover_state()
    x_ref = fresh.hover_state(position=(0.0, 0.0, 4.0), eta=(2.5, 0.0))  # beyond the eta1 limit
    ref = NmpcReference.stationary(fresh, x_ref, u_ref=fresh.hover_input([0, 0]))
    sol = fresh.solve(x, ref, iterations=3, shift_s=0.0)
    assert sol.ok
    lo, hi = fresh.u_min, fresh.u_max
    span = hi - lo
    assert np.all(sol.u_traj >= lo - 1e-6 * span) and np.all(sol.u_traj <= hi + 1e-6 * span)
    assert np.max(sol.u_traj[:, :4]) > hi[0] - 1e-3 * span[0]  # the rotor bound is active
    assert np.max(sol.u_traj[:, 4]) > hi[4] - 1e-3 * span[4]  # so is the joint limit


def test_position_step_moves_the_plan_towards_the_reference(fresh):
    x = fresh.hover_state()
    x_ref = fresh.hover_state(position=(0.5, 0.0, 1.0))
    sol = fresh.solve(x, NmpcReference.stationary(fresh, x_ref), iterations=2, shift_s=0.0)
    assert sol.ok
    px = sol.x_traj[:, 0]
    assert px[-1] > 0.25 and np.min(px) > -1e-3
    assert np.all(np.diff(px[2 : fresh.N // 2]) > 0)  # heading there, not wandering
    # to accelerate towards +x the thrust axis tilts forward early in the plan
    tilt_x = [quat_to_rot_np(q)[0, 2] for q in sol.x_traj[1:6, 6:10]]
    assert max(tilt_x) > 0.02
    assert np.max(np.abs(sol.x_traj[:, 1])) < 1e-6  # nothing asks for sideways motion


def test_compiled_and_interpreted_give_the_same_result(nmpc, nmpc_interp):
    nmpc.reset()
    nmpc_interp.reset()
    x0, ref = offset_problem(nmpc)
    for k in range(4):
        ref.x_ref[:, 0] = 0.05 * k
        a = nmpc.solve(x0, ref)
        b = nmpc_interp.solve(x0, ref)
        assert a.ok and b.ok and a.iterations == b.iterations
        assert np.allclose(a.u0, b.u0, rtol=1e-9, atol=1e-9)
        assert np.allclose(a.x_traj, b.x_traj, rtol=1e-9, atol=1e-10)
        assert a.cost == pytest.approx(b.cost, rel=1e-10)


def test_quaternion_sign_of_the_measurement_does_not_matter(fresh):
    x0, ref = offset_problem(fresh)
    a = fresh.solve(x0, ref)
    fresh.reset()
    fresh.solve(x0, ref)
    x_flip = x0.copy()
    x_flip[6:10] *= -1.0
    b = fresh.solve(x_flip, ref)  # warm start has the other sign
    fresh.reset()
    fresh.solve(x0, ref)
    c = fresh.solve(x0, ref)
    assert a.ok and b.ok and c.ok
    assert np.allclose(b.u0, c.u0, rtol=1e-7, atol=1e-6)


def test_all_table_b1_tunings_share_one_library_and_differ_where_their_weights_do(vehicle):
    sols, paths = {}, set()
    for i in range(1, 6):
        c = load_controller(f"tuning_b1_{i}")
        nm = NmpcFF(vehicle, c, deadline_s=RELAXED_DEADLINE_S)
        paths.add(nm.library_path)
        x0, ref = offset_problem(nm)
        s = nm.solve(x0, ref, iterations=3, shift_s=0.0)
        assert s.ok
        sols[i] = (c.nmpc.weights, s.u0)
    assert len(paths) == 1  # weights are runtime parameters: no recompilation per tuning
    for i in range(2, 6):
        w1, u1 = sols[1]
        wi, ui = sols[i]
        same = all(np.array_equal(getattr(w1, n), getattr(wi, n)) for n in ("Q_p_E", "Q_n_E", "Q_p_B"))
        assert np.allclose(u1, ui) == same


# ---------------------------------------------------------------------------------------------
# contact awareness (4-6 ... 4-10) and the ablations
# ---------------------------------------------------------------------------------------------
def wall_problem(nm, F_hat=(0.0, 0.0, 0.0), behind_m=0.01, f_ref_n=1.0):
    """A wall in front of the arm (normal -x), end effector touching it at hover, reference 1 cm
    behind the surface (as in the thesis's writing tasks), F_ref on the vehicle along e_n."""
    x = nm.hover_state()
    p_e, _ = nm.ee_position_direction(x)
    e_n = np.array([-1.0, 0.0, 0.0])
    ref = NmpcReference.stationary(
        nm,
        x,
        p_E_ref=p_e + [behind_m, 0.0, 0.0],
        F_ref=f_ref_n * e_n,
        p_c=p_e,
        e_n=e_n,
        F_hat=F_hat,
    )
    return x, ref, p_e[0]


def planned_world_force_x(nm, sol):
    G1 = nm.model.rotors.G1
    return np.mean(
        [(quat_to_rot_np(sol.x_traj[k, 6:10]) @ (G1 @ sol.u_traj[k, :4] ** 2)[3:])[0] for k in range(nm.N)]
    )


def test_reference_force_in_the_dynamics_makes_the_plan_push_towards_the_wall(variants):
    out = {}
    for name in ("full", "unaware", "dyn_only"):
        nm = variants[name]
        nm.reset()
        x, ref, _ = wall_problem(nm)
        sol = nm.solve(x, ref, shift_s=0.0)
        assert sol.ok
        out[name] = (planned_world_force_x(nm, sol), np.mean(sol.x_traj[:, 8]))  # force, pitch q_y
    # F_c,dyn = -1 N x pushes the vehicle back: the plan thrusts ~1 N towards the wall (+x) and
    # pitches its thrust axis forward; the contact-unaware plan does not
    assert abs(out["unaware"][0]) < 0.1
    for name in ("full", "dyn_only"):
        assert 0.5 < out[name][0] - out["unaware"][0] < 1.3
        assert out[name][1] > out["unaware"][1] + 0.02


def test_force_cost_plans_deeper_penetration_the_lower_the_estimated_force(variants):
    nm, unaware = variants["cost_only"], variants["unaware"]

    def ee_x_end(m, F_hat):
        m.reset()
        x, ref, wall_x = wall_problem(m, F_hat=F_hat)
        sol = m.solve(x, ref, iterations=3, shift_s=0.0)
        assert sol.ok
        return m.ee_position_direction(sol.x_traj[-1])[0][0] - wall_x

    base = ee_x_end(unaware, (0.0, 0.0, 0.0))
    pen = [ee_x_end(nm, (-f, 0.0, 0.0)) for f in (0.0, 1.0, 2.0)]  # F_hat on the vehicle along e_n
    assert pen[0] > base + 0.01  # no force measured yet: push further in than position tracking alone
    assert pen[0] > pen[1] + 0.01 > pen[2] + 0.02  # more measured force, less push


def test_no_contact_expected_means_the_force_estimate_is_ignored(variants):
    """An approach: surface 1 cm beyond the end effector, reference 5 cm in front of it, no
    reference force (d_pen^r < -w_t/2, so i_c = 0). A measured external force (a disturbance,
    not contact) must not change the plan (4-6), which is then the contact-unaware one."""
    full, unaware = variants["full"], variants["unaware"]
    plans = []
    for nm, F_hat in ((full, (-0.8, 0.3, 0.0)), (full, (0.0, 0.0, 0.0)), (unaware, (0.0, 0.0, 0.0))):
        nm.reset()
        x, ref, _ = wall_problem(nm, F_hat=F_hat, behind_m=-0.06, f_ref_n=0.0)
        ref.p_c[:, 0] += 0.01
        plans.append(nm.solve(x, ref, shift_s=0.0))
    assert all(p.ok for p in plans)
    for p in plans[1:]:
        assert np.allclose(plans[0].u_traj, p.u_traj, rtol=1e-12, atol=1e-9)
    assert plans[0].x_traj[-1, 0] < -0.03  # it did move away from the surface, as asked


# ---------------------------------------------------------------------------------------------
# failure handling
# ---------------------------------------------------------------------------------------------
def test_late_solves_return_the_shifted_plan_then_hover_then_recover(fresh):
    x0, ref = offset_problem(fresh)
    good = fresh.solve(x0, ref)
    assert good.ok
    fresh.deadline_s = 0.0  # impossible: every step is late
    K = fresh.max_shifted_fallbacks
    stage_per_call = fresh.shift_s / fresh.step_s
    for i in range(1, K + 1):
        s = fresh.solve(x0, ref)
        assert not s.ok and s.fallback_used == "shifted" and s.status_str == "late"
        held = np.minimum(np.floor(np.arange(fresh.N) + i * stage_per_call + 1e-9).astype(int), fresh.N - 1)
        assert np.array_equal(s.u_traj, good.u_traj[held])  # the old plan's held inputs, in time
        assert np.array_equal(s.u0, s.u_traj[0])
        assert s.x_traj.shape == good.x_traj.shape and s.u_traj.shape == good.u_traj.shape
        # the shifted plan starts where the last good plan is i periods later
        t = i * stage_per_call
        k = int(np.floor(t))
        x_expect = (1 - (t - k)) * good.x_traj[k] + (t - k) * good.x_traj[k + 1]
        assert np.allclose(s.x_traj[0, :6], x_expect[:6])
    s = fresh.solve(x0, ref)
    assert not s.ok and s.fallback_used == "hover"
    assert np.allclose(s.u0, fresh.hover_input(x0[13:15]))
    # the hover holds where the failure began, at rest (a reference that followed the vehicle
    # let it sink unnoticed): x0's pose and joints, zero rates, at every stage ...
    hold = x0.copy()
    hold[3:6] = hold[10:13] = hold[15:17] = 0.0
    assert np.allclose(s.x_traj, hold) and np.allclose(s.u_traj, s.u0)
    # ... and keeps holding there while the steps go on failing from elsewhere
    moved = x0.copy()
    moved[2] -= 0.2
    s2 = fresh.solve(moved, ref)
    assert s2.fallback_used == "hover" and np.allclose(s2.x_traj, hold)
    fresh.deadline_s = RELAXED_DEADLINE_S
    s = fresh.solve(x0, ref)
    assert s.ok and s.fallback_used is None
    fresh.deadline_s = 0.0
    assert fresh.solve(x0, ref).fallback_used == "shifted"  # the failure count was reset


def test_background_step_equals_solve(vehicle, controller, fresh):
    """start() + result() (the compiled step on the worker thread) gives exactly what solve() gives,
    step after warm-started step, and keeps the same warm start."""
    other = NmpcFF(vehicle, controller, deadline_s=RELAXED_DEADLINE_S)
    x0, ref = offset_problem(fresh)
    for i in range(4):
        x = x0.copy()
        x[0] += 0.01 * i
        a = fresh.solve(x, ref)
        job = other.start(x, ref)
        b = job.result()
        assert job.done() and job.result() is b  # taking it again: the same solution
        assert a.ok and b.ok and a.status == b.status and a.iterations == b.iterations
        np.testing.assert_array_equal(a.x_traj, b.x_traj)
        np.testing.assert_array_equal(a.u_traj, b.u_traj)
        assert b.solve_time_s > 0.0 and other.last_compiled_call_s > 0.0


def test_background_step_rules(vehicle, controller):
    nm = NmpcFF(vehicle, controller, deadline_s=RELAXED_DEADLINE_S)
    x0, ref = offset_problem(nm)
    job = nm.start(x0, ref)
    with pytest.raises(RuntimeError, match="result"):
        nm.start(x0, ref)  # one job at a time
    assert job.result().ok
    nm.start(x0, ref)
    nm.reset()  # waits for the job in flight and drops it: the next step starts afresh
    assert nm.start(x0, ref).result().ok
    nm.deadline_s = 0.0  # a late background step takes the same fallback as a late solve
    late = nm.start(x0, ref).result()
    assert not late.ok and late.status_str == "late" and late.fallback_used == "shifted"


def test_background_step_without_the_compiler_runs_in_place(nmpc_interp):
    nmpc_interp.reset()
    x0, ref = offset_problem(nmpc_interp)
    job = nmpc_interp.start(x0, ref)
    assert job.done() and job.result().ok


@pytest.mark.parametrize("which", ["compiled", "interpreted"])
def test_numerical_failure_is_survived_and_never_poisons_the_warm_start(which, nmpc, nmpc_interp):
    nm = nmpc if which == "compiled" else nmpc_interp
    nm.reset()
    nm.deadline_s = RELAXED_DEADLINE_S
    x0, ref = offset_problem(nm)
    good = nm.solve(x0, ref)
    assert good.ok
    bad = NmpcReference.stationary(nm, x0)
    bad.x_ref[:, 0] = 1e200  # finite, valid-looking input that overflows the QP
    bad.p_E_ref[:, 0] = 1e200
    s = nm.solve(x0, bad)
    assert not s.ok and s.fallback_used == "shifted"
    assert s.status_str not in ("success", "late")
    assert np.all(np.isfinite(s.u0)) and np.array_equal(s.u0, good.u_traj[0])
    recovered = nm.solve(x0, ref)
    assert recovered.ok and np.all(np.isfinite(recovered.x_traj))
    # identical to a solver that never saw the bad step: its warm start is the good plan
    # advanced by the two periods since it was computed
    nm.reset()
    nm.solve(x0, ref)
    twin = nm.solve(x0, ref, shift_s=2 * nm.shift_s)
    assert np.allclose(recovered.u_traj, twin.u_traj, rtol=1e-12, atol=1e-9)
    assert np.allclose(recovered.x_traj, twin.x_traj, rtol=1e-12, atol=1e-12)


def test_failure_without_a_previous_solution_commands_hover(fresh):
    x0, _ = offset_problem(fresh)
    x0[13:15] = [0.3, -0.2]
    bad = NmpcReference.stationary(fresh, fresh.hover_state())
    bad.x_ref[:, 2] = 1e200
    s = fresh.solve(x0, bad)
    assert not s.ok and s.fallback_used == "hover"
    assert np.allclose(s.u0, np.r_[fresh.model.hover_rotor_speeds([0.3, -0.2]), 0.3, -0.2])


def test_bad_inputs_raise_clear_errors(fresh):
    x0, ref = offset_problem(fresh)
    with pytest.raises(ValueError, match="x0: shape"):
        fresh.solve(x0[:16], ref)
    x = x0.copy()
    x[4] = np.nan
    with pytest.raises(ValueError, match="x0: non-finite"):
        fresh.solve(x, ref)
    x = x0.copy()
    x[6:10] *= 2.0
    with pytest.raises(ValueError, match="quaternion"):
        fresh.solve(x, ref)
    r = NmpcReference.stationary(fresh, x0)
    r.F_ref = r.F_ref[:-1]
    with pytest.raises(ValueError, match="F_ref: shape"):
        fresh.solve(x0, r)
    r = NmpcReference.stationary(fresh, x0)
    r.p_c[3, 1] = np.inf
    with pytest.raises(ValueError, match="non-finite values in p_c"):
        fresh.solve(x0, r)
    r = NmpcReference.stationary(fresh, x0, e_n=(0.0, 0.0, 2.0))
    with pytest.raises(ValueError, match="e_n"):
        fresh.solve(x0, r)
    r = NmpcReference.stationary(fresh, x0)
    r.x_ref[:, 6:10] *= 1.01
    with pytest.raises(ValueError, match="quaternion"):
        fresh.solve(x0, r)
    r = NmpcReference.stationary(fresh, x0)
    r.F_hat = np.array([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="F_hat"):
        fresh.solve(x0, r)
    for name, bad in (("F_dist", [0.0, np.inf, 0.0]), ("M_dist", [0.0, 0.0])):
        r = NmpcReference.stationary(fresh, x0)
        setattr(r, name, np.array(bad))
        with pytest.raises(ValueError, match=name):
            fresh.solve(x0, r)
    # nothing of that reached the solver's state: the next good call is a normal first solve
    first = fresh.solve(x0, ref)
    assert first.ok
    # rounding-level deviations from unit length are normalised, not refused
    fresh.reset()
    r = NmpcReference.stationary(fresh, offset_problem(fresh)[1].x_ref[0])
    r.x_ref[:, 6:10] *= 1.0 + 1e-5
    r.e_n[:] *= 1.0 - 1e-5
    again = fresh.solve(x0, r)
    assert np.allclose(again.u_traj, first.u_traj, rtol=1e-9, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# closed loop on the model (the runner against the independent plant is elsewhere)
# ---------------------------------------------------------------------------------------------
def test_closed_loop_on_the_model_returns_towards_hover(fresh, plant):
    x_ref = fresh.hover_state(position=(0.0, 0.0, 1.0))
    ref = NmpcReference.stationary(fresh, x_ref)
    x = x_ref.copy()
    x[0:3] += [0.05, -0.05, 0.03]
    x[6:10] = quat_yaw(np.deg2rad(5.0))
    x[10:13] = [0.1, -0.1, 0.05]
    e0 = np.linalg.norm(x[0:3] - x_ref[0:3])
    dt = 1e-3
    ticks = round(1.0 / (fresh.controller.rates.nmpc_rate_hz * dt))
    worst_tilt = 0.0
    for k in range(500):
        if k % ticks == 0:
            sol = fresh.solve(x, ref)
            assert sol.ok
            u = sol.u0
        x = plant.step(x, u, dt)
        worst_tilt = max(worst_tilt, np.degrees(np.arccos(np.clip(quat_to_rot_np(x[6:10])[2, 2], -1, 1))))
    e = np.linalg.norm(x[0:3] - x_ref[0:3])
    assert e < 0.7 * e0
    assert abs(x[2] - x_ref[2]) < 0.01
    assert worst_tilt < 5.0
    yaw = 2 * np.arctan2(x[9], x[6])
    assert abs(yaw) < np.deg2rad(2.0)


def test_disturbance_in_the_model_removes_the_steady_offset(fresh, plant):
    """Offset-free NMPC on the independent plant with a constant unmodelled base wrench (like
    the 5-1-2 mismatch: an upward force and a pitch moment, plus a side force): the thesis's model
    (no disturbance) settles centimetres off; the same wrench given as F_dist / M_dist settles on
    the reference."""
    f_dist, m_dist = np.array([0.3, -0.4, 0.5]), np.array([0.0, 0.04, 0.0])
    x_ref = fresh.hover_state(position=(0.0, 0.0, 1.0), eta=(0.3, 0.0))
    p_e_ref, _ = fresh.ee_position_direction(x_ref)
    dt = 5e-3
    ticks = round(1.0 / (fresh.controller.rates.nmpc_rate_hz * dt))

    def settle(with_model: bool):
        fresh.reset()
        z = (0.0, 0.0, 0.0)
        ref = NmpcReference.stationary(
            fresh, x_ref, F_dist=f_dist if with_model else z, M_dist=m_dist if with_model else z
        )
        x = x_ref.copy()
        errs = []
        for k in range(600):  # 3 s
            if k % ticks == 0:
                sol = fresh.solve(x, ref)
                assert sol.ok
                u = sol.u0
            x = plant.step(x, u, dt, f_dist=f_dist, m_dist=m_dist)
            errs.append(np.linalg.norm(fresh.ee_position_direction(x)[0] - p_e_ref))
        return np.array(errs), x

    e_off, _ = settle(False)
    e_on, x_on = settle(True)
    assert e_off[-100:].min() > 0.05  # the thesis's NMPC: a steady offset (measured 10.8 cm)
    assert e_on[-100:].max() < 0.002, e_on[-100:].max()  # offset-free (measured 0.7 mm)
    assert np.linalg.norm(x_on[3:6]) < 1e-3  # and at rest


# ---------------------------------------------------------------------------------------------
# code generation and the cache
# ---------------------------------------------------------------------------------------------
def test_set_tuning_equals_building_with_that_tuning(vehicle, controller):
    other = load_controller("tuning_b1_3")
    a = NmpcFF(vehicle, controller, deadline_s=RELAXED_DEADLINE_S)
    a.set_tuning(other)
    b = NmpcFF(vehicle, other, deadline_s=RELAXED_DEADLINE_S)
    x0, ref = offset_problem(a)
    sa, sb = a.solve(x0, ref), b.solve(x0, ref)
    assert np.array_equal(sa.u_traj, sb.u_traj) and np.array_equal(sa.x_traj, sb.x_traj)


def test_compiled_library_is_cached_by_source_hash(tmp_path):
    import casadi as ca

    from dsam_companion import codegen

    x = ca.SX.sym("x", 3)
    f1 = ca.Function("dsam_test_fn", [x], [ca.sin(x) * 2.0])
    f2 = ca.Function("dsam_test_fn", [x], [ca.sin(x) * 3.0])
    a = codegen.compile_cached(f1, directory=tmp_path)
    mtime = a.path.stat().st_mtime_ns
    again = codegen.compile_cached(f1, directory=tmp_path)
    assert again.path == a.path and again.path.stat().st_mtime_ns == mtime  # not recompiled
    b = codegen.compile_cached(f2, directory=tmp_path)
    assert b.path != a.path
    v = np.array([0.1, 0.2, 0.3])
    assert np.allclose(np.asarray(a.function(v)).ravel(), 2 * np.sin(v))
    assert np.allclose(np.asarray(b.function(v)).ravel(), 3 * np.sin(v))
    # the ctypes fast path computes the same as casadi.external
    inp, out = np.array(v), np.zeros(3)
    run = b.bind([inp], [out])
    assert run() == 0 and np.allclose(out, 3 * np.sin(v))
    inp[:] = [1.0, 2.0, 3.0]
    assert run() == 0 and np.allclose(out, 3 * np.sin(inp))
    with pytest.raises(ValueError, match="C-contiguous float64"):
        b.bind([np.zeros(2)], [out])


def test_generated_hpipm_reports_its_status_instead_of_failing(tmp_path):
    """A two-stage toy QP through the patched generated HPIPM code: a solvable one gives status 0
    and the right answer, a NaN in the data gives a non-zero status and still returns."""
    import casadi as ca

    from dsam_companion import codegen

    # x1 = x0 + u0 with x0 eliminated (nx = [0, 1]); min u0^2 + (x1 - 1)^2, x1 - u0 = b
    H = ca.DM([[2.0, 0.0], [0.0, 2.0]])
    A = ca.DM([[1.0, -1.0]])
    qp = ca.conic(
        "toy",
        "hpipm",
        {"h": ca.sparsify(H).sparsity(), "a": ca.sparsify(A).sparsity()},
        {"N": 1, "nx": [0, 1], "nu": [1, 0], "ng": [0, 0], "error_on_fail": False},
    )
    g, b = ca.MX.sym("g", 2), ca.MX.sym("b", 1)
    sol = qp(h=H, g=g, a=A, lba=b, uba=b, lbx=-10.0, ubx=10.0)
    fn = ca.Function("dsam_toy_qp", [g, b], [sol["x"], sol["lam_a"], sol["lam_x"]])
    lib = codegen.compile_cached(fn, link_hpipm=True, directory=tmp_path)
    # u0 = x1 (b = 0): minimise u^2 + (u - 1)^2 -> u = 0.5
    z, _, _ = lib.function(ca.DM([0.0, -2.0]), 0.0)
    status, iters = lib.qp_info()[0:2]
    assert status == 0 and iters > 0
    assert np.allclose(np.asarray(z).ravel(), [0.5, 0.5], atol=1e-6)
    lib.function(ca.DM([np.nan, 0.0]), 0.0)  # must not raise
    assert lib.qp_info()[0] != 0


def test_unexpected_generated_code_is_refused():
    from dsam_companion import codegen

    with pytest.raises(codegen.CodegenError, match="unexpected shape"):
        codegen.patch_hpipm_status("int main(void) { casadi_hpipm_solve(&d, arg, res, iw, w); }", "x")


def test_auto_mode_without_a_compiler_falls_back_to_the_interpreted_solver(vehicle, controller, monkeypatch):
    from dsam_companion import codegen

    monkeypatch.setattr(codegen, "have_compiler", lambda: False)
    with pytest.warns(RuntimeWarning, match="gcc not found"):
        nm = NmpcFF(vehicle, controller, deadline_s=RELAXED_DEADLINE_S)
    assert not nm.codegen and nm.library_path is None
    x0, ref = offset_problem(nm)
    assert nm.solve(x0, ref).ok
    with pytest.raises(codegen.CodegenError, match="gcc not found"):
        NmpcFF(vehicle, controller, codegen=True)


def test_the_nmpc_package_modules_stay_small():
    """Every module of the NMPC package (and the reference window it consumes) stays under 600
    lines, so the OCP, the solver, its warm start and its fallbacks stay apart."""
    import dsam_companion.control.nmpc as pkg
    import dsam_companion.reference.window as window

    paths = [*Path(pkg.__file__).parent.glob("*.py"), Path(window.__file__)]
    assert len(paths) >= 6
    for p in paths:
        n = len(p.read_text(encoding="utf-8").splitlines())
        assert n < 600, f"{p.name}: {n} lines"
