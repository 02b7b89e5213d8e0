"""Rigid multibody dynamics of the DSAM (base + 2-DoF arm) in plain floats, written from the
physics and independently of ``dsam_companion.model``.

Coordinates as the thesis (2-1, 2-2): q = [p_b (world), q_IB (wxyz), eta], v = [v_b (world),
omega_b (body), eta_dot]; generalized forces [force (world); torque about the base CoG (B);
joint torques]. R_BA(eta) = R_y(eta1) R_x(eta2); the arm CoG is at p_br + R_BA p_ra in B.

Formulation (not the projected Newton-Euler with Jacobian derivatives the model uses):

* **Inverse dynamics, RNEA style.** Forward pass: from (q, v, v_dot) the explicit inertial
  accelerations of both bodies -- base CoG a_b (world), base angular acceleration (B), arm
  angular acceleration alpha_a = omega_dot + omega x omega_rel + d/dt|_B omega_rel (inertial,
  expressed in B: the omega x omega_rel transport term comes out of differentiating in a rotating
  frame) and arm CoG acceleration a_a = a_b + R_IB(omega_dot x r + omega x (omega x r)
  + 2 omega x r_dot + r_ddot|_B). Newton-Euler per body: F = m (a - g_vec),
  N = I alpha + Omega x I Omega. Backward pass: the joint rows are the projections of the arm's
  wrench about the joint onto the joint axes u1 = e2, u2 = R_BA e1; the base rows collect the
  base wrench plus the arm wrench transported to the base CoG.
  ``bias(q, v)`` = inverse dynamics at zero acceleration (C v + g); ``mass_matrix(q)`` = inverse
  dynamics without gravity and velocity at unit accelerations (one column each).
* **Forward dynamics (the integrator's hot path).** The translational rows are eliminated in
  closed form (M11 = m I), leaving a 5x5 SPD system in [omega_dot, eta_ddot] with the reduced
  mass mu = m_a m_b / m, solved by block elimination with closed-form 3x3 / 2x2 inverses. The
  factorisation is reused for the contact's inverse-inertia columns. It is checked against
  ``np.linalg.solve(mass_matrix, tau - bias)`` in the tests.
"""

from __future__ import annotations

import math

import numpy as np

from dsam_companion.config.vehicle import VehicleParams


def quat_to_rot(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """R_IB as a 9-tuple (row major) from a unit quaternion [w, x, y, z]."""
    return (
        1.0 - 2.0 * (qy * qy + qz * qz),
        2.0 * (qx * qy - qw * qz),
        2.0 * (qx * qz + qw * qy),
        2.0 * (qx * qy + qw * qz),
        1.0 - 2.0 * (qx * qx + qz * qz),
        2.0 * (qy * qz - qw * qx),
        2.0 * (qx * qz - qw * qy),
        2.0 * (qy * qz + qw * qx),
        1.0 - 2.0 * (qx * qx + qy * qy),
    )


class RigidBodyDynamics:
    """Mass, inertia and geometry of one vehicle (the plant's *true* vehicle) as floats."""

    def __init__(self, vehicle: VehicleParams):
        self.vehicle = vehicle
        self.mb = float(vehicle.base.mass_kg)
        self.ma = float(vehicle.arm.mass_kg)
        self.m = self.mb + self.ma
        self.mu = self.ma * self.mb / self.m
        self.g = float(vehicle.gravity_mps2)
        Ib = np.asarray(vehicle.base.inertia_body_kgm2, dtype=float)
        Ia = np.asarray(vehicle.arm.inertia_arm_kgm2, dtype=float)
        Ib = 0.5 * (Ib + Ib.T)
        Ia = 0.5 * (Ia + Ia.T)
        self.Ib = tuple(float(x) for x in Ib.ravel())
        self.Ia = tuple(float(x) for x in Ia.ravel())
        self.pbr = tuple(float(x) for x in vehicle.arm.p_br_body_m)
        self.pra = tuple(float(x) for x in vehicle.arm.p_ra_arm_m)
        self.pre = tuple(float(x) for x in vehicle.arm.p_re_arm_m)

    # ------------------------------------------------------------------------------------------
    # kinematics (floats)
    # ------------------------------------------------------------------------------------------
    def kin(self, q) -> tuple:
        """Everything configuration-dependent, as floats:
        (R (9), RBA (9), u2 (3), s (3), r (3), se (3), re (3), IaB (6: xx yy zz xy xz yz),
        c1 (3), c2 (3)) with s = R_BA p_ra, r = p_br + s, se = R_BA p_re, re = p_br + se,
        c_j = u_j x s (u1 = e2)."""
        R = quat_to_rot(q[3], q[4], q[5], q[6])
        e1 = q[7]
        e2 = q[8]
        c1 = math.cos(e1)
        s1 = math.sin(e1)
        cb = math.cos(e2)
        sb = math.sin(e2)
        # R_BA = R_y(e1) R_x(e2)
        A = (c1, s1 * sb, s1 * cb, 0.0, cb, -sb, -s1, c1 * sb, c1 * cb)
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
        px, py, pz = self.pra
        sx = a00 * px + a01 * py + a02 * pz
        sy = a10 * px + a11 * py + a12 * pz
        sz = a20 * px + a21 * py + a22 * pz
        ex, ey, ez = self.pre
        sex = a00 * ex + a01 * ey + a02 * ez
        sey = a10 * ex + a11 * ey + a12 * ez
        sez = a20 * ex + a21 * ey + a22 * ez
        bx, by, bz = self.pbr
        # IaB = A Ia A^T
        i00, i01, i02, _, i11, i12, _, _, i22 = self.Ia
        t00 = a00 * i00 + a01 * i01 + a02 * i02
        t01 = a00 * i01 + a01 * i11 + a02 * i12
        t02 = a00 * i02 + a01 * i12 + a02 * i22
        t10 = a10 * i00 + a11 * i01 + a12 * i02
        t11 = a10 * i01 + a11 * i11 + a12 * i12
        t12 = a10 * i02 + a11 * i12 + a12 * i22
        t20 = a20 * i00 + a21 * i01 + a22 * i02
        t21 = a20 * i01 + a21 * i11 + a22 * i12
        t22 = a20 * i02 + a21 * i12 + a22 * i22
        Jxx = t00 * a00 + t01 * a01 + t02 * a02
        Jyy = t10 * a10 + t11 * a11 + t12 * a12
        Jzz = t20 * a20 + t21 * a21 + t22 * a22
        Jxy = t00 * a10 + t01 * a11 + t02 * a12
        Jxz = t00 * a20 + t01 * a21 + t02 * a22
        Jyz = t10 * a20 + t11 * a21 + t12 * a22
        # u1 = e2 = (0, 1, 0); u2 = R_BA e1 = (c1, 0, -s1)
        u2 = (c1, 0.0, -s1)
        # c1v = e2 x s = (sz, 0, -sx); c2v = u2 x s
        cv1 = (sz, 0.0, -sx)
        cv2 = (0.0 * sz - (-s1) * sy, (-s1) * sx - c1 * sz, c1 * sy - 0.0 * sx)
        return (
            R,
            A,
            u2,
            (sx, sy, sz),
            (bx + sx, by + sy, bz + sz),
            (sex, sey, sez),
            (bx + sex, by + sey, bz + sez),
            (Jxx, Jyy, Jzz, Jxy, Jxz, Jyz),
            cv1,
            cv2,
        )

    # ------------------------------------------------------------------------------------------
    # RNEA inverse dynamics (reference formulation)
    # ------------------------------------------------------------------------------------------
    def inverse_dynamics(self, q, v, vdot, gravity: bool = True) -> np.ndarray:
        """Generalized force tau = M vdot + C v + g (if ``gravity``), by per-body Newton-Euler."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        vdot = np.asarray(vdot, dtype=float)
        R, _, u2, s, r, _, _, J, _, _ = self.kin(q)
        Rm = np.array(R).reshape(3, 3)
        u1 = np.array([0.0, 1.0, 0.0])
        u2 = np.array(u2)
        s = np.array(s)
        r = np.array(r)
        IaB = np.array([[J[0], J[3], J[4]], [J[3], J[1], J[5]], [J[4], J[5], J[2]]])
        Ib = np.array(self.Ib).reshape(3, 3)
        w = v[3:6]
        ed = v[6:8]
        a_b_w = vdot[0:3]
        wd = vdot[3:6]
        edd = vdot[6:8]
        g_w = np.array([0.0, 0.0, -self.g]) if gravity else np.zeros(3)
        # forward pass: velocities
        w_rel = u1 * ed[0] + u2 * ed[1]
        W_a = w + w_rel
        # d/dt|_B of u2 = R_BA e1: rotates with eta1 about u1
        wrel_dot_B = u1 * edd[0] + u2 * edd[1] + ed[0] * ed[1] * np.cross(u1, u2)
        alpha_a = wd + np.cross(w, w_rel) + wrel_dot_B  # inertial angular acceleration, in B
        r_dot_B = np.cross(w_rel, s)
        r_ddot_B = np.cross(wrel_dot_B, s) + np.cross(w_rel, r_dot_B)
        a_rel_B = np.cross(wd, r) + np.cross(w, np.cross(w, r)) + 2.0 * np.cross(w, r_dot_B) + r_ddot_B
        a_b_B = Rm.T @ a_b_w
        g_B = Rm.T @ g_w
        # Newton-Euler per body
        F_a = self.ma * (a_b_B + a_rel_B - g_B)
        F_b = self.mb * (a_b_B - g_B)
        N_a = IaB @ alpha_a + np.cross(W_a, IaB @ W_a)
        N_b = Ib @ wd + np.cross(w, Ib @ w)
        # backward pass
        tau = np.empty(8)
        tau[0:3] = Rm @ (F_b + F_a)
        tau[3:6] = N_b + N_a + np.cross(r, F_a)
        N_root = N_a + np.cross(s, F_a)
        tau[6] = u1 @ N_root
        tau[7] = u2 @ N_root
        return tau

    def mass_matrix(self, q) -> np.ndarray:
        """M(q), column j = inverse dynamics at v = 0, vdot = e_j, without gravity."""
        M = np.empty((8, 8))
        z = np.zeros(8)
        for j in range(8):
            e = np.zeros(8)
            e[j] = 1.0
            M[:, j] = self.inverse_dynamics(q, z, e, gravity=False)
        return M

    def bias(self, q, v) -> np.ndarray:
        """C(q, v) v + g(q): inverse dynamics at zero acceleration."""
        return self.inverse_dynamics(q, v, np.zeros(8), gravity=True)

    def gravity(self, q) -> np.ndarray:
        return self.inverse_dynamics(q, np.zeros(8), np.zeros(8), gravity=True)

    # ------------------------------------------------------------------------------------------
    # energies and end-effector kinematics (from body velocities, not from M)
    # ------------------------------------------------------------------------------------------
    def body_velocities(self, q, v):
        """(v_b world, omega_b B, v_a world, Omega_a B) of the two bodies."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        R, _, u2, s, r, _, _, _, _, _ = self.kin(q)
        Rm = np.array(R).reshape(3, 3)
        w = v[3:6]
        w_rel = np.array([0.0, 1.0, 0.0]) * v[6] + np.array(u2) * v[7]
        v_a = v[0:3] + Rm @ (np.cross(w, np.array(r)) + np.cross(w_rel, np.array(s)))
        return v[0:3].copy(), w.copy(), v_a, w + w_rel

    def kinetic_energy(self, q, v) -> float:
        _, _, _, _, _, _, _, J, _, _ = self.kin(np.asarray(q, dtype=float))
        IaB = np.array([[J[0], J[3], J[4]], [J[3], J[1], J[5]], [J[4], J[5], J[2]]])
        Ib = np.array(self.Ib).reshape(3, 3)
        vb, w, va, Wa = self.body_velocities(q, v)
        return float(
            0.5 * self.mb * vb @ vb + 0.5 * w @ Ib @ w + 0.5 * self.ma * va @ va + 0.5 * Wa @ IaB @ Wa
        )

    def arm_com_world(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        R, _, _, _, r, _, _, _, _, _ = self.kin(q)
        return q[0:3] + np.array(R).reshape(3, 3) @ np.array(r)

    def potential_energy(self, q) -> float:
        q = np.asarray(q, dtype=float)
        return float(self.g * (self.mb * q[2] + self.ma * self.arm_com_world(q)[2]))

    def ee_position(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        R, _, _, _, _, _, re, _, _, _ = self.kin(q)
        return q[0:3] + np.array(R).reshape(3, 3) @ np.array(re)

    def ee_jacobian(self, q) -> np.ndarray:
        """J_P,E (3x8, world): p_e_dot = J v."""
        q = np.asarray(q, dtype=float)
        R, _, u2, _, _, se, re, _, _, _ = self.kin(q)
        Rm = np.array(R).reshape(3, 3)
        J = np.zeros((3, 8))
        J[:, 0:3] = np.eye(3)
        re = np.array(re)
        se = np.array(se)
        J[:, 3:6] = -Rm @ _skew(re)
        J[:, 6] = Rm @ np.cross(np.array([0.0, 1.0, 0.0]), se)
        J[:, 7] = Rm @ np.cross(np.array(u2), se)
        return J

    # ------------------------------------------------------------------------------------------
    # hot path: bias with translational rows in B, and the factorised forward dynamics
    # ------------------------------------------------------------------------------------------
    def bias_fast(self, kin, v) -> tuple:
        """C v + g as 8 floats with the three force rows expressed in **B** (not world)."""
        R, _, u2, s, r, _, _, J, _, _ = kin
        ma = self.ma
        g = self.g
        wx, wy, wz, ed1, ed2 = v[3], v[4], v[5], v[6], v[7]
        u2x, _, u2z = u2
        sx, sy, sz = s
        rx, ry, rz = r
        Jxx, Jyy, Jzz, Jxy, Jxz, Jyz = J
        # gravity in B: R^T (0, 0, -g)
        gBx = -g * R[6]
        gBy = -g * R[7]
        gBz = -g * R[8]
        # w_rel = e2 ed1 + u2 ed2
        wrx = u2x * ed2
        wry = ed1
        wrz = u2z * ed2
        # e2 x u2 = (u2z, 0, -u2x); wrel_dot_B at zero accel = ed1 ed2 (e2 x u2)
        k = ed1 * ed2
        wdx = k * u2z
        wdz = -k * u2x
        # alpha_a = w x w_rel + wrel_dot_B
        alx = wy * wrz - wz * wry + wdx
        aly = wz * wrx - wx * wrz
        alz = wx * wry - wy * wrx + wdz
        # r_dot = w_rel x s
        rdx = wry * sz - wrz * sy
        rdy = wrz * sx - wrx * sz
        rdz = wrx * sy - wry * sx
        # r_ddot = wrel_dot x s + w_rel x r_dot  (wrel_dot y-component is 0)
        rddx = -wdz * sy + (wry * rdz - wrz * rdy)
        rddy = wdz * sx - wdx * sz + (wrz * rdx - wrx * rdz)
        rddz = wdx * sy + (wrx * rdy - wry * rdx)
        # w x r, w x (w x r), w x r_dot
        cx = wy * rz - wz * ry
        cy = wz * rx - wx * rz
        cz = wx * ry - wy * rx
        ccx = wy * cz - wz * cy
        ccy = wz * cx - wx * cz
        ccz = wx * cy - wy * cx
        dx = wy * rdz - wz * rdy
        dy = wz * rdx - wx * rdz
        dz = wx * rdy - wy * rdx
        Fax = ma * (ccx + 2.0 * dx + rddx - gBx)
        Fay = ma * (ccy + 2.0 * dy + rddy - gBy)
        Faz = ma * (ccz + 2.0 * dz + rddz - gBz)
        mb = self.mb
        b1x = Fax - mb * gBx
        b1y = Fay - mb * gBy
        b1z = Faz - mb * gBz
        # arm: N_a = IaB alpha + W x IaB W, W = w + w_rel
        Wx = wx + wrx
        Wy = wy + wry
        Wz = wz + wrz
        hx = Jxx * Wx + Jxy * Wy + Jxz * Wz
        hy = Jxy * Wx + Jyy * Wy + Jyz * Wz
        hz = Jxz * Wx + Jyz * Wy + Jzz * Wz
        Nax = Jxx * alx + Jxy * aly + Jxz * alz + (Wy * hz - Wz * hy)
        Nay = Jxy * alx + Jyy * aly + Jyz * alz + (Wz * hx - Wx * hz)
        Naz = Jxz * alx + Jyz * aly + Jzz * alz + (Wx * hy - Wy * hx)
        # base: w x Ib w
        i00, i01, i02, _, i11, i12, _, _, i22 = self.Ib
        hbx = i00 * wx + i01 * wy + i02 * wz
        hby = i01 * wx + i11 * wy + i12 * wz
        hbz = i02 * wx + i12 * wy + i22 * wz
        b2x = (wy * hbz - wz * hby) + Nax + (ry * Faz - rz * Fay)
        b2y = (wz * hbx - wx * hbz) + Nay + (rz * Fax - rx * Faz)
        b2z = (wx * hby - wy * hbx) + Naz + (rx * Fay - ry * Fax)
        # root moment N_a + s x F_a projected on u1 = e2 and u2
        nrx = Nax + (sy * Faz - sz * Fay)
        nry = Nay + (sz * Fax - sx * Faz)
        nrz = Naz + (sx * Fay - sy * Fax)
        return (b1x, b1y, b1z, b2x, b2y, b2z, nry, u2x * nrx + u2z * nrz)

    def factor(self, kin) -> tuple:
        """Factorisation of the reduced 5x5 system K [omega_dot; eta_ddot] = h (see module doc):
        K = [[A, B], [B^T, D]]; returns (Ainv (6 sym), AinvB (3x2 as 6), Sinv (3 sym of 2x2))."""
        _, _, u2, _, r, _, _, J, cv1, cv2 = kin
        mu = self.mu
        Jxx, Jyy, Jzz, Jxy, Jxz, Jyz = J
        i00, i01, i02, _, i11, i12, _, _, i22 = self.Ib
        rx, ry, rz = r
        rr = rx * rx + ry * ry + rz * rz
        # A = Ib + IaB + mu (|r|^2 I - r r^T)
        A00 = i00 + Jxx + mu * (rr - rx * rx)
        A11 = i11 + Jyy + mu * (rr - ry * ry)
        A22 = i22 + Jzz + mu * (rr - rz * rz)
        A01 = i01 + Jxy - mu * rx * ry
        A02 = i02 + Jxz - mu * rx * rz
        A12 = i12 + Jyz - mu * ry * rz
        # B column j = IaB u_j + mu r x c_j ; u1 = e2
        u2x, _, u2z = u2
        c1x, c1y, c1z = cv1
        c2x, c2y, c2z = cv2
        B0 = Jxy + mu * (ry * c1z - rz * c1y)
        B1 = Jyy + mu * (rz * c1x - rx * c1z)
        B2 = Jyz + mu * (rx * c1y - ry * c1x)
        B3 = Jxx * u2x + Jxz * u2z + mu * (ry * c2z - rz * c2y)
        B4 = Jxy * u2x + Jyz * u2z + mu * (rz * c2x - rx * c2z)
        B5 = Jxz * u2x + Jzz * u2z + mu * (rx * c2y - ry * c2x)
        # D = U^T IaB U + mu C^T C
        D00 = Jyy + mu * (c1x * c1x + c1y * c1y + c1z * c1z)
        D11 = (
            u2x * (Jxx * u2x + Jxz * u2z)
            + u2z * (Jxz * u2x + Jzz * u2z)
            + mu * (c2x * c2x + c2y * c2y + c2z * c2z)
        )
        D01 = Jxy * u2x + Jyz * u2z + mu * (c1x * c2x + c1y * c2y + c1z * c2z)
        # closed-form inverse of symmetric A
        C00 = A11 * A22 - A12 * A12
        C01 = A02 * A12 - A01 * A22
        C02 = A01 * A12 - A02 * A11
        det = A00 * C00 + A01 * C01 + A02 * C02
        idet = 1.0 / det
        X00 = C00 * idet
        X01 = C01 * idet
        X02 = C02 * idet
        X11 = (A00 * A22 - A02 * A02) * idet
        X12 = (A01 * A02 - A00 * A12) * idet
        X22 = (A00 * A11 - A01 * A01) * idet
        # Y = A^-1 B (3x2)
        Y00 = X00 * B0 + X01 * B1 + X02 * B2
        Y10 = X01 * B0 + X11 * B1 + X12 * B2
        Y20 = X02 * B0 + X12 * B1 + X22 * B2
        Y01 = X00 * B3 + X01 * B4 + X02 * B5
        Y11 = X01 * B3 + X11 * B4 + X12 * B5
        Y21 = X02 * B3 + X12 * B4 + X22 * B5
        # S = D - B^T A^-1 B
        S00 = D00 - (B0 * Y00 + B1 * Y10 + B2 * Y20)
        S01 = D01 - (B0 * Y01 + B1 * Y11 + B2 * Y21)
        S11 = D11 - (B3 * Y01 + B4 * Y11 + B5 * Y21)
        isd = 1.0 / (S00 * S11 - S01 * S01)
        return (
            (X00, X01, X02, X11, X12, X22),
            (Y00, Y10, Y20, Y01, Y11, Y21),
            (S11 * isd, -S01 * isd, S00 * isd),
        )

    def solve(self, kin, fac, f) -> tuple:
        """Accelerations (a_b in **B** (3), omega_dot (3), eta_ddot (2)) for the generalized force
        residual f = tau - bias given with its force rows in **B** (8 floats)."""
        _, _, _, _, r, _, _, _, cv1, cv2 = kin
        (X00, X01, X02, X11, X12, X22), (Y00, Y10, Y20, Y01, Y11, Y21), (T00, T01, T11) = fac
        ma = self.ma
        k = ma / self.m
        f1x, f1y, f1z, f2x, f2y, f2z, f3a, f3b = f
        rx, ry, rz = r
        c1x, c1y, c1z = cv1
        c2x, c2y, c2z = cv2
        # h = f_r - (ma/m) P^T f1B
        h2x = f2x - k * (ry * f1z - rz * f1y)
        h2y = f2y - k * (rz * f1x - rx * f1z)
        h2z = f2z - k * (rx * f1y - ry * f1x)
        h3a = f3a - k * (c1x * f1x + c1y * f1y + c1z * f1z)
        h3b = f3b - k * (c2x * f1x + c2y * f1y + c2z * f1z)
        # eta_ddot = S^-1 (h3 - Y^T h2); omega_dot = A^-1 h2 - Y eta_ddot
        z1 = h3a - (Y00 * h2x + Y10 * h2y + Y20 * h2z)
        z2 = h3b - (Y01 * h2x + Y11 * h2y + Y21 * h2z)
        e1 = T00 * z1 + T01 * z2
        e2 = T01 * z1 + T11 * z2
        wdx = X00 * h2x + X01 * h2y + X02 * h2z - (Y00 * e1 + Y01 * e2)
        wdy = X01 * h2x + X11 * h2y + X12 * h2z - (Y10 * e1 + Y11 * e2)
        wdz = X02 * h2x + X12 * h2y + X22 * h2z - (Y20 * e1 + Y21 * e2)
        # a_bB = (f1B + ma r x wd - ma C eta_ddot) / m
        im = 1.0 / self.m
        ax = (f1x + ma * (ry * wdz - rz * wdy) - ma * (c1x * e1 + c2x * e2)) * im
        ay = (f1y + ma * (rz * wdx - rx * wdz) - ma * (c1y * e1 + c2y * e2)) * im
        az = (f1z + ma * (rx * wdy - ry * wdx) - ma * (c1z * e1 + c2z * e2)) * im
        return (ax, ay, az, wdx, wdy, wdz, e1, e2)

    def forward_dynamics(self, q, v, tau) -> np.ndarray:
        """v_dot for generalized force ``tau`` (force rows in world), via the fast path."""
        q = np.asarray(q, dtype=float)
        kin = self.kin(q)
        R = kin[0]
        b = self.bias_fast(kin, [float(x) for x in v])
        t = [float(x) for x in tau]
        f1x = R[0] * t[0] + R[3] * t[1] + R[6] * t[2]
        f1y = R[1] * t[0] + R[4] * t[1] + R[7] * t[2]
        f1z = R[2] * t[0] + R[5] * t[1] + R[8] * t[2]
        f = (
            f1x - b[0],
            f1y - b[1],
            f1z - b[2],
            t[3] - b[3],
            t[4] - b[4],
            t[5] - b[5],
            t[6] - b[6],
            t[7] - b[7],
        )
        a = self.solve(kin, self.factor(kin), f)
        out = np.empty(8)
        out[0] = R[0] * a[0] + R[1] * a[1] + R[2] * a[2]
        out[1] = R[3] * a[0] + R[4] * a[1] + R[5] * a[2]
        out[2] = R[6] * a[0] + R[7] * a[1] + R[8] * a[2]
        out[3:8] = a[3:8]
        return out


def _skew(x: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])
