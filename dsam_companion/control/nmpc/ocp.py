"""The optimal control problem of the NMPC (see :mod:`dsam_companion.control.nmpc`): the
symbolic dynamics (RK4 of the DSAM model with its exact sensitivities), the least-squares cost
and its Gauss–Newton linearisation, the input bounds, the QP assembly of one RTI step, and the
layout of the runtime parameter vector theta.

Per stage the OCP takes one row of the reference's stage matrix
(:data:`~dsam_companion.reference.window.STAGE_SLICES`); per solve the force estimate F_hat,
the disturbance wrench w_dist and theta (:func:`theta_vector`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ...config.controller import ControllerParams
from ...model import DSAMModel
from ...model.contact import contact_indicator, ee_force_generalized, force_in_cost, penetration_depth
from ...model.so3 import quat_conj, quat_mul, quat_rate_matrix, quat_to_rot
from ...model.state import NX, X_ETA, X_ETA_DOT, X_OMEGA, X_POS, X_QUAT, X_VEL
from ...reference.window import NP, NU, STAGE_SLICES

NTHETA = 37  # 29 weights, 7 model/contact constants and switches, the SQP step size
U_ROTORS, U_ETA_REF = slice(0, 4), slice(4, 6)
# residual layout of a stage: (name, size); the terminal stage drops e_u and e_eta_ddot
RESIDUALS = (
    ("Q_p_B", 3),
    ("Q_v", 3),
    ("Q_q_B", 3),
    ("Q_omega", 3),
    ("Q_eta", 2),
    ("Q_eta_dot", 2),
    ("Q_p_E", 3),
    ("Q_n_E", 3),
    ("Q_u", 4),
    ("Q_eta_ddot", 2),
    ("Q_f", 1),
)


def theta_vector(c: ControllerParams, force_in_dynamics: bool, force_in_cost: bool) -> np.ndarray:
    """The runtime parameters theta (NTHETA,) of a tuning: the weights of :data:`RESIDUALS`, the
    rotor-speed cost scale, the contact and arm-model constants, the two ablation switches and
    the SQP step size (1)."""
    w = c.nmpc.weights
    parts = [np.asarray(getattr(w, name), dtype=float).reshape(n) for name, n in RESIDUALS]
    extra = [
        1.0 / c.nmpc.rotor_speed_cost_scale_rad_s,
        c.contact.k_p_contact_n_per_m,
        c.contact.transition_width_m,
        c.arm_model.kp_arm_per_s2,
        c.arm_model.kd_arm_per_s,
        1.0 if force_in_dynamics else 0.0,
        1.0 if force_in_cost else 0.0,
        1.0,  # SQP step size (solve(..., step_size=))
    ]
    th = np.concatenate([*parts, extra])
    assert th.shape == (NTHETA,)
    return th


def _ldl_solve(A, b):
    """x = A^-1 b for a symmetric positive definite A (n x n, small), by an unpivoted LDL^T
    factorisation written out in scalar operations (much cheaper than CasADi's symbolic QR)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k] * d[k]
        d[j] = s
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = s / d[j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i] / d[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s
    return ca.vertcat(*x)


class Ocp:
    """The symbolic pieces of the OCP for one vehicle / horizon / step (see :mod:`dsam_companion.control.nmpc`)."""

    def __init__(self, model: DSAMModel, N: int, step_s: float, substeps: int):
        self.model = model
        self.N, self.step_s, self.substeps = N, step_s, substeps
        v = model.vehicle
        self.G1 = ca.DM(model.rotors.G1)
        self.u_scale = np.r_[np.full(4, v.rotors.speed_max_rad_s), 1.0, 1.0]
        self.u_min = np.r_[np.full(4, v.rotors.speed_min_rad_s), v.arm.joint_min_rad]
        self.u_max = np.r_[np.full(4, v.rotors.speed_max_rad_s), v.arm.joint_max_rad]
        self._build()

    # -- dynamics --------------------------------------------------------------------------------
    def xdot(self, x, u, f_ee_world, kp, kd, w_dist):
        """State derivative; ``w_dist`` = [F_dist (3, world, N) on the base; M_dist (3, body, N m)],
        the constant disturbance wrench of the offset-free model (zero: the thesis's model)."""
        fn = self.model.fn
        q_b = x[X_QUAT]
        qg = ca.vertcat(x[X_POS], q_b, x[X_ETA])
        vg = ca.vertcat(x[X_VEL], x[X_OMEGA], x[X_ETA_DOT])
        M = fn.mass_matrix(qg)
        h = fn.bias(qg, vg)
        J_E = fn.ee_jacobian(qg)
        wrench = self.G1 @ (u[U_ROTORS] * u[U_ROTORS])  # [torque_B; force_B] (4-14)
        tau6 = ca.vertcat(quat_to_rot(q_b) @ wrench[3:6], wrench[0:3])  # (2-15)
        tau6 = tau6 + ee_force_generalized(J_E, f_ee_world)[0:6]  # J_E^T F_c,dyn (4-10)
        tau6 = tau6 + w_dist  # disturbance wrench on the base (offset-free model, package doc)
        eta_ddot = kp * (u[U_ETA_REF] - x[X_ETA]) - kd * x[X_ETA_DOT]  # (4-13)
        a = _ldl_solve(M[0:6, 0:6], tau6 - h[0:6] - M[0:6, 6:8] @ eta_ddot)
        return ca.vertcat(
            x[X_VEL], a[0:3], 0.5 * quat_rate_matrix(q_b) @ x[X_OMEGA], a[3:6], x[X_ETA_DOT], eta_ddot
        )

    def _rk4_with_jacobian(self, fj, x, u, F, kp, kd, wd):
        """RK4 step and its exact Jacobian w.r.t. [x; u] by forward sensitivity propagation
        through the RK4 stages (the variational equations of the discrete scheme): the same
        numbers as differentiating the RK4 expression, at ~55 % of CasADi's operation count."""
        dt = self.step_s / self.substeps
        E = ca.horzcat(ca.DM.eye(NX), ca.DM(NX, NU))
        Z = ca.DM(NX, NX)
        D = E  # d x / d [x0; u]
        for _ in range(self.substeps):
            k1, J1 = fj(x, u, F, kp, kd, wd)
            dk1 = J1[:, 0:NX] @ D + ca.horzcat(Z, J1[:, NX:])
            x2, D2 = x + 0.5 * dt * k1, D + 0.5 * dt * dk1
            k2, J2 = fj(x2, u, F, kp, kd, wd)
            dk2 = J2[:, 0:NX] @ D2 + ca.horzcat(Z, J2[:, NX:])
            x3, D3 = x + 0.5 * dt * k2, D + 0.5 * dt * dk2
            k3, J3 = fj(x3, u, F, kp, kd, wd)
            dk3 = J3[:, 0:NX] @ D3 + ca.horzcat(Z, J3[:, NX:])
            x4, D4 = x + dt * k3, D + dt * dk3
            k4, J4 = fj(x4, u, F, kp, kd, wd)
            dk4 = J4[:, 0:NX] @ D4 + ca.horzcat(Z, J4[:, NX:])
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            D = D + dt / 6.0 * (dk1 + 2 * dk2 + 2 * dk3 + dk4)
            q = x[X_QUAT]
            nq = ca.norm_2(q)
            qn = q / nq
            Dq = (ca.DM.eye(4) - qn @ qn.T) @ D[X_QUAT, :] / nq
            x = ca.vertcat(x[0:6], qn, x[10:17])
            D = ca.vertcat(D[0:6, :], Dq, D[10:17, :])
        return x, D

    def _rk4(self, f, x, u, F, kp, kd, wd):
        dt = self.step_s / self.substeps
        for _ in range(self.substeps):
            k1 = f(x, u, F, kp, kd, wd)
            k2 = f(x + 0.5 * dt * k1, u, F, kp, kd, wd)
            k3 = f(x + 0.5 * dt * k2, u, F, kp, kd, wd)
            k4 = f(x + dt * k3, u, F, kp, kd, wd)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            q = x[X_QUAT]
            x = ca.vertcat(x[0:6], q / ca.norm_2(q), x[10:17])
        return x

    # -- costs -----------------------------------------------------------------------------------
    def _residual(self, x, u, p, F_hat, th, terminal: bool):
        """Stage residual vector (29, or 23 terminal) and its weights."""
        xr = p[STAGE_SLICES["x_ref"]]
        ur = p[STAGE_SLICES["u_ref"]]
        p_E_ref, n_E_ref = p[STAGE_SLICES["p_E_ref"]], p[STAGE_SLICES["n_E_ref"]]
        F_ref, p_c, e_n = p[STAGE_SLICES["F_ref"]], p[STAGE_SLICES["p_c"]], p[STAGE_SLICES["e_n"]]
        inv_scale, k_contact, w_t, kp, kd, _c_dyn, c_cost = (th[29 + i] for i in range(7))
        q, q_r = x[X_QUAT], xr[X_QUAT]
        R_IB, R_IBr = quat_to_rot(q), quat_to_rot(q_r)
        p_e, R_IE = self.model.fn.ee_pose(ca.vertcat(x[X_POS], q, x[X_ETA]))
        e_q = quat_mul(quat_conj(q), q_r)[1:4]  # (4-21)
        e_w = x[X_OMEGA] - R_IB.T @ R_IBr @ xr[X_OMEGA]  # (4-22)
        # force cost (4-6 ... 4-8, 4-28)
        i_c = contact_indicator(penetration_depth(p_c, p_E_ref, e_n), w_t)
        d_pen = penetration_depth(p_c, p_e, e_n)
        F_cost = force_in_cost(i_c, F_hat, e_n, d_pen, k_contact)
        e_f = ca.dot(F_cost, e_n) - ca.norm_2(F_ref)
        r = [
            x[X_POS] - xr[X_POS],
            x[X_VEL] - xr[X_VEL],
            e_q,
            e_w,
            x[X_ETA] - xr[X_ETA],
            x[X_ETA_DOT] - xr[X_ETA_DOT],
            p_e - p_E_ref,
            R_IE[:, 0] - n_E_ref,
        ]
        W = [th[0:22]]
        if not terminal:
            eta_ddot = kp * (u[U_ETA_REF] - x[X_ETA]) - kd * x[X_ETA_DOT]
            eta_ddot_ref = kp * (ur[U_ETA_REF] - xr[X_ETA]) - kd * xr[X_ETA_DOT]
            r += [(u[U_ROTORS] - ur[U_ROTORS]) * inv_scale, eta_ddot - eta_ddot_ref]
            W.append(th[22:28])
        r.append(e_f)
        W.append(th[28] * c_cost)
        return ca.vertcat(*r), ca.vertcat(*W)

    def _build(self):
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        x_next = ca.SX.sym("x_next", NX)
        p = ca.SX.sym("p", NP)
        F_hat = ca.SX.sym("F_hat", 3)
        th = ca.SX.sym("theta", NTHETA)
        F = ca.SX.sym("F", 3)
        kp, kd = ca.SX.sym("kp"), ca.SX.sym("kd")
        wd = ca.SX.sym("w_dist", 6)
        opts = {"cse": True}
        f_ct = ca.Function("nmpc_xdot", [x, u, F, kp, kd, wd], [self.xdot(x, u, F, kp, kd, wd)], opts)
        self.f_cont = f_ct
        self.f_disc = ca.Function(
            "nmpc_fd",
            [x, u, F, kp, kd, wd],
            [self._rk4(f_ct, x, u, F, kp, kd, wd)],
            ["x", "u", "F", "kp", "kd", "w_dist"],
            ["x_next"],
            opts,
        )
        # contact force in the dynamics of a stage (4-9), switched by theta's c_dyn
        i_c = contact_indicator(
            penetration_depth(p[STAGE_SLICES["p_c"]], p[STAGE_SLICES["p_E_ref"]], p[STAGE_SLICES["e_n"]]),
            th[31],
        )
        F_dyn = th[34] * i_c * p[STAGE_SLICES["F_ref"]]
        self.force_dyn = ca.Function("nmpc_fdyn", [p, th], [F_dyn], opts)
        su = ca.DM(self.u_scale)
        # stage linearisation: gap, A, B (scaled), GN Hessian and gradient over [x; u_scaled]
        xu = ca.vertcat(x, u)
        xd = self.xdot(x, u, F, kp, kd, wd)
        f_jac = ca.Function("nmpc_xdot_jac", [x, u, F, kp, kd, wd], [xd, ca.jacobian(xd, xu)], opts)
        xn, D = self._rk4_with_jacobian(f_jac, x, u, F_dyn, th[32], th[33], wd)
        gap = xn - x_next
        A = D[:, 0:NX]
        B = D[:, NX:] @ ca.diag(su)
        r, W = self._residual(x, u, p, F_hat, th, terminal=False)
        Jr = ca.horzcat(ca.jacobian(r, x), ca.jacobian(r, u) @ ca.diag(su))
        WJ = ca.diag(W) @ Jr
        H = 2.0 * (Jr.T @ WJ)
        g = 2.0 * (WJ.T @ r)
        cost = ca.dot(W * r, r)
        self.stage_lin = ca.Function(
            "nmpc_stage", [x, u, x_next, p, F_hat, th, wd], [gap, A, B, H, g, cost], opts
        )
        rN, WN = self._residual(x, u, p, F_hat, th, terminal=True)
        JN = ca.jacobian(rN, x)
        WJN = ca.diag(WN) @ JN
        self.term_lin = ca.Function(
            "nmpc_term",
            [x, p, F_hat, th],
            [2.0 * (JN.T @ WJN), 2.0 * (WJN.T @ rN), ca.dot(WN * rN, rN)],
            opts,
        )
        self.stage_cost = ca.Function("nmpc_stage_cost", [x, u, p, F_hat, th], [cost], opts)
        self.term_cost = ca.Function("nmpc_term_cost", [x, p, F_hat, th], [ca.dot(WN * rN, rN)], opts)

    # -- QP assembly -------------------------------------------------------------------------------
    def build_functions(self):
        """MX functions ``qp_build`` (guess, parameters -> QP data, cost, max gap) and ``update``
        (guess, QP step, step size -> new iterate). QP variables: z = [du_0, dx_1, du_1, ...,
        du_{N-1}, dx_N] with the rotor parts of du scaled by speed_max."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        Xg = ca.MX.sym("Xg", NX, N)  # guesses of x_1 ... x_N
        Ug = ca.MX.sym("Ug", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        F_hat = ca.MX.sym("F_hat", 3)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        qp_build = self._qp_build_function(x0, Xg, Ug, P, F_hat, th, wd)
        update = self._update_function(Xg, Ug)
        return qp_build, update

    def _qp_build_function(self, x0, Xg, Ug, P, F_hat, th, wd):
        N = self.N
        X_prev = ca.horzcat(x0, Xg[:, 0 : N - 1])
        gap, A, B, H, g, cost = self.stage_lin.map(N, "serial")(X_prev, Ug, Xg, P[:, 0:N], F_hat, th, wd)
        HN, gN, costN = self.term_lin(Xg[:, N - 1], P[:, N], F_hat, th)
        Hqp, gqp = self._qp_objective(H, g, HN, gN)
        Aqp = self._qp_dynamics(A, B)
        b = -ca.vec(gap)
        lbx, ubx = self._qp_bounds(Ug)
        total_cost = ca.sum2(cost) + costN
        max_gap = ca.mmax(ca.fabs(gap))
        ins = [x0, Xg, Ug, P, F_hat, th, wd]
        names = ["x0", "Xg", "Ug", "P", "F_hat", "theta", "w_dist"]
        return ca.Function(
            "nmpc_qp_build",
            ins,
            [Hqp, gqp, Aqp, b, lbx, ubx, total_cost, max_gap],
            names,
            ["h", "g", "a", "b", "lbx", "ubx", "cost", "max_gap"],
        )

    def _qp_objective(self, H, g, HN, gN):
        """Block-diagonal QP Hessian and gradient; stage 0 keeps only its input block (x0 is
        eliminated)."""
        blocks_H = [H[NX:, NX : NX + NU]]
        blocks_g = [g[NX:, 0]]
        for k in range(1, self.N):
            blocks_H.append(H[:, (NX + NU) * k : (NX + NU) * (k + 1)])
            blocks_g.append(g[:, k])
        blocks_H.append(HN)
        blocks_g.append(gN)
        return ca.diagcat(*blocks_H), ca.vertcat(*blocks_g)

    def _qp_dynamics(self, A, B):
        """The dynamics rows A_k dx_k + B_k du_k - dx_{k+1} = -gap_k of the QP."""
        N = self.N
        nz = (NX + NU) * N
        rows = []
        minus_I = -ca.DM.eye(NX)
        for k in range(N):
            Bk = B[:, NU * k : NU * (k + 1)]
            if k == 0:
                left = [Bk]
                col = NU
            else:
                Ak = A[:, NX * k : NX * (k + 1)]
                col0 = NU + (NX + NU) * (k - 1)
                left = [ca.MX(NX, col0), Ak, Bk] if col0 > 0 else [Ak, Bk]
                col = col0 + NX + NU
            right = nz - col - NX
            row = [*left, ca.MX(minus_I)]
            if right > 0:
                row.append(ca.MX(NX, right))
            rows.append(ca.horzcat(*row))
        return ca.vertcat(*rows)

    def _qp_bounds(self, Ug):
        """Bounds of the QP variables: inputs only (scaled deltas)."""
        N = self.N
        su = ca.DM(self.u_scale)
        lo = (ca.repmat(ca.DM(self.u_min), 1, N) - Ug) / ca.repmat(su, 1, N)
        hi = (ca.repmat(ca.DM(self.u_max), 1, N) - Ug) / ca.repmat(su, 1, N)
        inf_x = ca.DM.inf(NX, 1)
        lbx_parts, ubx_parts = [lo[:, 0]], [hi[:, 0]]
        for k in range(1, N):
            lbx_parts += [-inf_x, lo[:, k]]
            ubx_parts += [inf_x, hi[:, k]]
        lbx_parts.append(-inf_x)
        ubx_parts.append(inf_x)
        return ca.vertcat(*lbx_parts), ca.vertcat(*ubx_parts)

    def _update_function(self, Xg, Ug):
        """The new iterate of a QP step z = [du0, dx1, du1, ..., dx_N] times the step size."""
        N = self.N
        nz = (NX + NU) * N
        su = ca.DM(self.u_scale)
        dz = ca.MX.sym("dz", nz)
        alpha = ca.MX.sym("alpha")
        du_cols, dx_cols = [], []
        du_cols.append(dz[0:NU])
        for k in range(1, N + 1):
            o = NU + (NX + NU) * (k - 1)
            dx_cols.append(dz[o : o + NX])
            if k < N:
                du_cols.append(dz[o + NX : o + NX + NU])
        dX = alpha * ca.horzcat(*dx_cols)
        dU = alpha * ca.horzcat(*du_cols) * ca.repmat(su, 1, N)
        Xn = Xg + dX
        qn = Xn[X_QUAT, :]
        qn = qn / ca.repmat(ca.sqrt(ca.sum1(qn * qn)), 4, 1)
        Xn = ca.vertcat(Xn[0:6, :], qn, Xn[10:17, :])
        Un = Ug + dU
        return ca.Function(
            "nmpc_update", [Xg, Ug, dz, alpha], [Xn, Un], ["Xg", "Ug", "dz", "step_size"], ["X", "U"]
        )

    def rollout(self):
        """MX function: x0, U (6xN), P, theta, w_dist -> X (17xN) by the discrete dynamics."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        U = ca.MX.sym("U", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        xs = []
        xk = x0
        F = self.force_dyn.map(N)(P[:, 0:N], th)
        for k in range(N):
            xk = self.f_disc(xk, U[:, k], F[:, k], th[32], th[33], wd)
            xs.append(xk)
        return ca.Function("nmpc_rollout", [x0, U, P, th, wd], [ca.horzcat(*xs)])
