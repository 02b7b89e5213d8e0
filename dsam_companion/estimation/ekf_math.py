"""The error-state EKF's mathematics as pure functions: the discrete IMU model, its error-state
Jacobian, the process noise, the state retraction and the mocap measurement model.
:mod:`.ekf` is the filter built on them.

Nominal state x (16): p_b_world (m), v_b_world (m/s), q_IB (w, x, y, z), gyro bias b_g (rad/s,
body), accelerometer bias b_a (m/s^2, body). Error state dx (15): dp, dv (world), dtheta (rad,
body: q = q_hat ⊗ Exp(dtheta)), db_g, db_a.

Sensor models assumed (world z up, gravity g_world = [0, 0, -g]):
    gyro = omega_b_body + b_g + n_g,   specific force f = R_IB^T (a_world - g_world) + b_a + n_a,
    mocap: p_m = p + n_p,   q_m = q_IB ⊗ Exp(n_theta).

Propagation between two IMU samples (t0, u0) -> (t1, u1), dt = t1 - t0: mean bias-corrected rate
w = (gyro0 + gyro1)/2 - b_g, q1 = q0 ⊗ Exp(w dt); world accelerations a_i = R_i (f_i - b_a) + g
at both ends; v1 = v0 + (a0 + a1) dt/2; p1 = p0 + v0 dt + (a0/3 + a1/6) dt^2 (exact for an
acceleration linear in time). :func:`propagate` is that map and :func:`transition_matrix` its
error-state Jacobian (the right Jacobian of SO(3) taken to first order; tested against finite
differences). Process noise: the densities of ``config/estimation.py``, Qd = density^2 dt
(:func:`process_noise_basis`).

Measurement: the innovation is [p_m - p; Log(q^-1 ⊗ q_m)] (:func:`measurement_residual`); its
Jacobian H (``MEASUREMENT_JACOBIAN``) selects the error-state entries dp and dtheta
(``MEAS_IDX``), so P H^T, H P and S = H P H^T + R are column and row selections of P
(:func:`innovation_gain`).

The hot paths (:func:`step_terms`, :func:`residual_terms`, :func:`boxplus_into`) are unrolled
scalar code for speed; the tests check them against the shared rotation helpers of
:mod:`dsam_companion.model.so3` and against finite differences.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from ..config.estimation import EkfInitialParams
from ..model.so3 import quat_conj_np, quat_exp_np, quat_log_np, quat_mul_np, quat_to_rot_terms

# Index slices of the nominal state (16) and the error state (15).
P_, V_, Q_, BG_, BA_ = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)
DP, DV, DTH, DBG, DBA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
MEAS_IDX = np.array([0, 1, 2, 6, 7, 8])  # the error-state entries the mocap measures (H selects)
_I3 = np.eye(3)


# ----------------------------------------------------------------------------------------------
# The discrete model
# ----------------------------------------------------------------------------------------------
def _phi_index() -> np.ndarray:
    """Flat indices (row-major 15 x 15) of the entries of Phi that :func:`step` writes, in its order."""
    idx = []
    for r0, c0 in ((0, 6), (0, 9), (0, 12), (3, 6), (3, 9), (3, 12), (6, 6), (6, 9)):
        for r in range(3):
            for c in range(3):
                idx.append((r0 + r) * 15 + c0 + c)
    idx += [0 * 15 + 3, 1 * 15 + 4, 2 * 15 + 5]
    return np.array(idx)


PHI_IDX = _phi_index()


def step(
    x: np.ndarray,
    u0: np.ndarray,
    u1: np.ndarray,
    dt: float,
    g_world: np.ndarray,
    x_out: np.ndarray,
    Phi: np.ndarray,
) -> None:
    """Propagate nominal state ``x`` over ``dt`` with IMU samples ``u0`` -> ``u1`` (each
    [gyro(3), specific force(3)], raw) into ``x_out``, and write the error-state transition
    matrix into ``Phi`` (which must hold the identity and zeros outside the written blocks).

    Phi is the Jacobian of this map except that the right Jacobian of SO(3) is taken to first
    order, J_r(phi) ~ I - [phi]x / 2 (|phi| = |omega| dt is a few mrad). The arithmetic is
    :func:`step_terms` in Python floats (for 3-vectors several times faster than numpy); the
    filter's per-sample prediction runs the same terms compiled (:func:`prediction_function`).
    """
    xo, phi = step_terms(x.tolist(), u0.tolist(), u1.tolist(), dt, g_world.tolist(), _FLOAT_OPS)
    x_out[:] = xo
    Phi.put(PHI_IDX, phi)


class _FloatOps:
    """The two non-polynomial operations of :func:`step_terms` in Python floats."""

    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def half_angle(a2):
        """(sin(a/2)/a, cos(a/2)) of a = sqrt(a2), by its series below 1e-12."""
        if a2 < 1e-12:
            return 0.5 - a2 / 48.0, 1.0 - a2 / 8.0
        an = math.sqrt(a2)
        return math.sin(0.5 * an) / an, math.cos(0.5 * an)


class _CasadiOps:
    """The same operations as CasADi expressions (the series branch chosen by ``if_else``)."""

    sqrt = staticmethod(ca.sqrt)

    @staticmethod
    def half_angle(a2):
        an = ca.sqrt(ca.fmax(a2, 1e-12))
        small = a2 < 1e-12
        return (
            ca.if_else(small, 0.5 - a2 / 48.0, ca.sin(0.5 * an) / an),
            ca.if_else(small, 1.0 - a2 / 8.0, ca.cos(0.5 * an)),
        )


_FLOAT_OPS = _FloatOps()


def step_terms(x, u0, u1, dt, g_world, ops) -> tuple[tuple, tuple]:
    """Unrolled scalar code on purpose (one expression list for floats and CasADi, no array calls).

    (x_out (16 values), the Phi entries at ``PHI_IDX`` (75 values)) of :func:`step`, for
    sequences of numbers or of CasADi scalars (``ops``: :class:`_FloatOps` / :class:`_CasadiOps`).
    Its quaternion product and rotation matrices are those of :mod:`dsam_companion.model.so3`
    written out (the rotation matrices by :func:`~dsam_companion.model.so3.quat_to_rot_terms`)."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, bgx, bgy, bgz, bax, bay, baz = x
    w0x, w0y, w0z, f0x, f0y, f0z = u0
    w1x, w1y, w1z, f1x, f1y, f1z = u1
    gx, gy, gz = g_world
    # Mean bias-corrected rate and the rotation over dt.
    ox = (0.5 * (w0x + w1x) - bgx) * dt
    oy = (0.5 * (w0y + w1y) - bgy) * dt
    oz = (0.5 * (w0z + w1z) - bgz) * dt
    a2 = ox * ox + oy * oy + oz * oz
    s, c = ops.half_angle(a2)
    dw, dx_, dy, dz = c, s * ox, s * oy, s * oz
    # q1 = q0 ⊗ dq, renormalised.
    rw = qw * dw - qx * dx_ - qy * dy - qz * dz
    rx = qw * dx_ + qx * dw + qy * dz - qz * dy
    ry = qw * dy - qx * dz + qy * dw + qz * dx_
    rz = qw * dz + qx * dy - qy * dx_ + qz * dw
    n = 1.0 / ops.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    rw *= n
    rx *= n
    ry *= n
    rz *= n
    # R0 = R(q0), R1 = R(q1).
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = quat_to_rot_terms(qw, qx, qy, qz)
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = quat_to_rot_terms(rw, rx, ry, rz)
    # Bias-corrected specific forces, rotated to the world.
    f0x -= bax
    f0y -= bay
    f0z -= baz
    f1x -= bax
    f1y -= bay
    f1z -= baz
    s0x = a00 * f0x + a01 * f0y + a02 * f0z
    s0y = a10 * f0x + a11 * f0y + a12 * f0z
    s0z = a20 * f0x + a21 * f0y + a22 * f0z
    s1x = b00 * f1x + b01 * f1y + b02 * f1z
    s1y = b10 * f1x + b11 * f1y + b12 * f1z
    s1z = b20 * f1x + b21 * f1y + b22 * f1z
    h = 0.5 * dt
    dt2 = dt * dt
    a0x, a0y, a0z = s0x + gx, s0y + gy, s0z + gz
    a1x, a1y, a1z = s1x + gx, s1y + gy, s1z + gz
    x_out = (
        px + vx * dt + dt2 * (a0x / 3.0 + a1x / 6.0),
        py + vy * dt + dt2 * (a0y / 3.0 + a1y / 6.0),
        pz + vz * dt + dt2 * (a0z / 3.0 + a1z / 6.0),
        vx + h * (a0x + a1x),
        vy + h * (a0y + a1y),
        vz + h * (a0z + a1z),
        rw,
        rx,
        ry,
        rz,
        bgx,
        bgy,
        bgz,
        bax,
        bay,
        baz,
    )
    # Error-state Jacobian. With dtheta1 = dR^T dtheta0 - J_r dt dbg and [R f]x R = R [f]x:
    #   d a0/d dtheta0 = -[R0 f0]x R0,  d a1/d dtheta0 = -[R1 f1]x R0,
    #   d a1/d dbg = [R1 f1]x R1 J_r dt,  d a_i/d dba = -R_i.
    # dv: h (d a0 + d a1);  dp: dt^2 (d a0 / 3 + d a1 / 6).
    vvx, vvy, vvz = -h * (s0x + s1x), -h * (s0y + s1y), -h * (s0z + s1z)  # Phi[dv,dth] = [vv]x R0
    ppx = -dt2 * (s0x / 3.0 + s1x / 6.0)
    ppy = -dt2 * (s0y / 3.0 + s1y / 6.0)
    ppz = -dt2 * (s0z / 3.0 + s1z / 6.0)  # Phi[dp,dth] = [pp]x R0
    # J_r dt ~ (I - [o]x / 2) dt, o = omega dt;  M = R1 J_r dt.
    hx, hy, hz = 0.5 * ox, 0.5 * oy, 0.5 * oz
    # (I - [hv]x) = [[1, hz, -hy], [-hz, 1, hx], [hy, -hx, 1]]
    m00 = (b00 - b01 * hz + b02 * hy) * dt
    m01 = (b00 * hz + b01 - b02 * hx) * dt
    m02 = (-b00 * hy + b01 * hx + b02) * dt
    m10 = (b10 - b11 * hz + b12 * hy) * dt
    m11 = (b10 * hz + b11 - b12 * hx) * dt
    m12 = (-b10 * hy + b11 * hx + b12) * dt
    m20 = (b20 - b21 * hz + b22 * hy) * dt
    m21 = (b20 * hz + b21 - b22 * hx) * dt
    m22 = (-b20 * hy + b21 * hx + b22) * dt
    # N = [s1]x M  (d a1 / d dbg)
    n00 = s1y * m20 - s1z * m10
    n01 = s1y * m21 - s1z * m11
    n02 = s1y * m22 - s1z * m12
    n10 = s1z * m00 - s1x * m20
    n11 = s1z * m01 - s1x * m21
    n12 = s1z * m02 - s1x * m22
    n20 = s1x * m10 - s1y * m00
    n21 = s1x * m11 - s1y * m01
    n22 = s1x * m12 - s1y * m02
    k6 = dt2 / 6.0
    c3 = dt2 / 3.0
    # dR^T from dq.
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = quat_to_rot_terms(dw, dx_, dy, dz)
    phi = (
            # Phi[dp, dth] = [pp]x R0
            ppy * a20 - ppz * a10, ppy * a21 - ppz * a11, ppy * a22 - ppz * a12,
            ppz * a00 - ppx * a20, ppz * a01 - ppx * a21, ppz * a02 - ppx * a22,
            ppx * a10 - ppy * a00, ppx * a11 - ppy * a01, ppx * a12 - ppy * a02,
            # Phi[dp, dbg] = dt^2/6 N
            k6 * n00, k6 * n01, k6 * n02, k6 * n10, k6 * n11, k6 * n12, k6 * n20, k6 * n21, k6 * n22,
            # Phi[dp, dba] = -dt^2 (R0/3 + R1/6)
            -(c3 * a00 + k6 * b00), -(c3 * a01 + k6 * b01), -(c3 * a02 + k6 * b02),
            -(c3 * a10 + k6 * b10), -(c3 * a11 + k6 * b11), -(c3 * a12 + k6 * b12),
            -(c3 * a20 + k6 * b20), -(c3 * a21 + k6 * b21), -(c3 * a22 + k6 * b22),
            # Phi[dv, dth] = [vv]x R0
            vvy * a20 - vvz * a10, vvy * a21 - vvz * a11, vvy * a22 - vvz * a12,
            vvz * a00 - vvx * a20, vvz * a01 - vvx * a21, vvz * a02 - vvx * a22,
            vvx * a10 - vvy * a00, vvx * a11 - vvy * a01, vvx * a12 - vvy * a02,
            # Phi[dv, dbg] = h N
            h * n00, h * n01, h * n02, h * n10, h * n11, h * n12, h * n20, h * n21, h * n22,
            # Phi[dv, dba] = -h (R0 + R1)
            -h * (a00 + b00), -h * (a01 + b01), -h * (a02 + b02),
            -h * (a10 + b10), -h * (a11 + b11), -h * (a12 + b12),
            -h * (a20 + b20), -h * (a21 + b21), -h * (a22 + b22),
            # Phi[dth, dth] = dR^T
            e00, e10, e20, e01, e11, e21, e02, e12, e22,
            # Phi[dth, dbg] = -J_r dt ~ -(I - [o/2]x) dt
            -dt, -hz * dt, hy * dt, hz * dt, -dt, -hx * dt, -hy * dt, hx * dt, -dt,
            # Phi[dp, dv] = dt I
            dt, dt, dt,
    )  # fmt: skip
    return x_out, phi


def propagate(x: np.ndarray, u0: np.ndarray, u1: np.ndarray, dt: float, gravity_mps2: float) -> np.ndarray:
    """The nominal-state map x(t0) -> x(t0 + dt) for IMU samples ``u0``, ``u1``."""
    out = np.empty(16)
    step(
        np.asarray(x, float),
        np.asarray(u0, float),
        np.asarray(u1, float),
        dt,
        gravity_vector(gravity_mps2),
        out,
        np.eye(15),
    )
    return out


def transition_matrix(
    x: np.ndarray, u0: np.ndarray, u1: np.ndarray, dt: float, gravity_mps2: float
) -> np.ndarray:
    """The error-state Jacobian of :func:`propagate` at ``x``."""
    Phi = np.eye(15)
    step(
        np.asarray(x, float),
        np.asarray(u0, float),
        np.asarray(u1, float),
        dt,
        gravity_vector(gravity_mps2),
        np.empty(16),
        Phi,
    )
    return Phi


def boxplus(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x ⊞ dx: additive for p, v, biases; q ⊗ Exp(dtheta) for the attitude."""
    out = np.array(x, dtype=float)
    out[P_] += dx[DP]
    out[V_] += dx[DV]
    out[Q_] = quat_mul_np(x[Q_], quat_exp_np(dx[DTH]))
    out[BG_] += dx[DBG]
    out[BA_] += dx[DBA]
    return out


def boxminus(x1: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """x1 ⊟ x0, the error state with x0 ⊞ (x1 ⊟ x0) = x1."""
    d = np.empty(15)
    d[DP] = x1[P_] - x0[P_]
    d[DV] = x1[V_] - x0[V_]
    d[DTH] = quat_log_np(quat_mul_np(quat_conj_np(x0[Q_]), x1[Q_]))
    d[DBG] = x1[BG_] - x0[BG_]
    d[DBA] = x1[BA_] - x0[BA_]
    return d


def measurement_residual(x: np.ndarray, p_world_m: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Mocap innovation [p_m - p; Log(q^-1 ⊗ q_m)] (body-frame attitude residual)."""
    return np.array(residual_terms(x, p_world_m, q_wxyz))


def residual_terms(x: np.ndarray, p_world_m: np.ndarray, q_wxyz: np.ndarray) -> tuple[float, ...]:
    """Unrolled scalar code on purpose: :func:`measurement_residual` as a tuple of floats (the
    conjugate product and the logarithm of :mod:`dsam_companion.model.so3` written out)."""
    px, py, pz, _, _, _, aw, ax, ay, az = x[0:10].tolist()
    mx, my, mz = p_world_m.tolist()
    bw, bx, by, bz = q_wxyz.tolist()
    # e = conj(q) ⊗ q_m
    ew = aw * bw + ax * bx + ay * by + az * bz
    ex = aw * bx - ax * bw - ay * bz + az * by
    ey = aw * by + ax * bz - ay * bw - az * bx
    ez = aw * bz - ax * by + ay * bx - az * bw
    if ew < 0.0:
        ew, ex, ey, ez = -ew, -ex, -ey, -ez
    n = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = 2.0 / ew if n < 1e-9 else 2.0 * math.atan2(n, ew) / n
    return (mx - px, my - py, mz - pz, k * ex, k * ey, k * ez)


def boxplus_into(x: np.ndarray, dx: np.ndarray) -> None:
    """Unrolled scalar code on purpose: in place x <- x ⊞ dx (float arithmetic; q <- q ⊗
    Exp(dtheta), renormalised), :func:`boxplus` without its array calls."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, gx, gy, gz, ax, ay, az = x.tolist()
    d0, d1, d2, d3, d4, d5, ox, oy, oz, d9, d10, d11, d12, d13, d14 = dx.tolist()
    a2 = ox * ox + oy * oy + oz * oz
    if a2 < 1e-12:
        s, c = 0.5 - a2 / 48.0, 1.0 - a2 / 8.0
    else:
        an = math.sqrt(a2)
        s, c = math.sin(0.5 * an) / an, math.cos(0.5 * an)
    dw, ex, ey, ez = c, s * ox, s * oy, s * oz
    rw = qw * dw - qx * ex - qy * ey - qz * ez
    rx = qw * ex + qx * dw + qy * ez - qz * ey
    ry = qw * ey - qx * ez + qy * dw + qz * ex
    rz = qw * ez + qx * ey - qy * ex + qz * dw
    n = 1.0 / math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    x[:] = (
        px + d0, py + d1, pz + d2, vx + d3, vy + d4, vz + d5,
        rw * n, rx * n, ry * n, rz * n,
        gx + d9, gy + d10, gz + d11, ax + d12, ay + d13, az + d14,
    )  # fmt: skip


MEASUREMENT_JACOBIAN = np.zeros((6, 15))
MEASUREMENT_JACOBIAN[0:3, DP] = _I3
MEASUREMENT_JACOBIAN[3:6, DTH] = _I3
MEASUREMENT_JACOBIAN.setflags(write=False)


def gravity_vector(gravity_mps2: float) -> np.ndarray:
    return np.array([0.0, 0.0, -float(gravity_mps2)])


def prediction_function(g_world: np.ndarray) -> ca.Function:
    """One prediction as a CasADi function: (x (16), u0 (6), u1 (6), dt, P (225), Qd (225)) ->
    (x (16), Phi (225), Phi P Phi^T + Qd (225)). The state is :func:`step_terms`; the process
    noise Qd(dt) comes in (the filter's own, cached ``_qd``); matrices are flat in row-major
    order (numpy's C order)."""
    x, u0, u1 = ca.SX.sym("x", 16), ca.SX.sym("u0", 6), ca.SX.sym("u1", 6)
    dt, p, qd = ca.SX.sym("dt"), ca.SX.sym("P", 225), ca.SX.sym("Qd", 225)
    xo, phi = step_terms(
        ca.vertsplit(x), ca.vertsplit(u0), ca.vertsplit(u1), dt, [float(v) for v in g_world], _CasadiOps
    )
    Phi = ca.SX(ca.DM.eye(15))  # identity, structurally zero elsewhere
    for k, v in zip(PHI_IDX.tolist(), phi, strict=True):
        Phi[k // 15, k % 15] = v

    def matrix(flat):  # row-major flat -> matrix
        return ca.reshape(flat, 15, 15).T

    def flat(A):
        return ca.reshape(ca.densify(A).T, 225, 1)

    P_out = ca.mtimes(ca.mtimes(Phi, matrix(p)), Phi.T) + matrix(qd)
    return ca.Function(
        "ekf_prediction", [x, u0, u1, dt, p, qd], [ca.vertcat(*xo), flat(Phi), flat(P_out)], {"cse": True}
    )


def process_noise_basis(density: np.ndarray) -> np.ndarray:
    """(3, 225): Qd(dt) = [dt, dt^2, dt^3] @ basis, flat row-major, for the squared densities
    ``density`` (15,) of :attr:`EstimationParams.process_noise_density`. Qd = dt Q1 + dt^2 Q2 +
    dt^3 Q3: the white accelerometer noise also integrated into position. The three have no entry
    in common, so the product is exactly that sum."""
    Q1 = np.diag(np.concatenate([np.zeros(3), density]))
    Q2 = np.zeros((15, 15))
    Q3 = np.zeros((15, 15))
    sa2 = density[0]
    for k in range(3):
        Q2[k, 3 + k] = Q2[3 + k, k] = 0.5 * sa2
        Q3[k, k] = sa2 / 3.0
    return np.stack([Q1.ravel(), Q2.ravel(), Q3.ravel()])


def initial_covariance_diagonal(initial: EkfInitialParams) -> np.ndarray:
    """The diagonal (15,) of the covariance the filter starts with (error-state order)."""
    i0 = initial
    return (
        np.array(
            [i0.position_std_m] * 3
            + [i0.velocity_std_mps] * 3
            + [i0.attitude_std_rad] * 3
            + [i0.gyro_bias_std_rad_s] * 3
            + [i0.accel_bias_std_mps2] * 3
        )
        ** 2
    )


def innovation_gain(x, P, p_world_m, q_wxyz, R, Bt, S):
    """(K (15 x 6), U, d2) of the pose (p, q) at the prior (x, P): the Kalman gain, the Cholesky
    factor U of S = H P H^T + R = U^T U and the squared Mahalanobis distance r^T S^-1 r of the
    innovation r, which is left in ``Bt[15]``. ``Bt`` (16 x 6) and ``S`` (6 x 6) are scratch:
    Bt = [P H^T; r], so that one triangular solve S X = Bt^T gives X = [K^T, S^-1 r]. (None, None,
    inf) if S is not positive definite (a broken filter: the pose is treated as an outlier)."""
    PHT = Bt[0:15]
    P.take(MEAS_IDX, axis=1, out=PHT)
    Bt[15] = residual_terms(x, p_world_m, q_wxyz)
    PHT.take(MEAS_IDX, axis=0, out=S)  # dpotrf reads its upper triangle
    S += R
    U, info = dpotrf(S)
    if info == 0:
        X, info = dpotrs(U, Bt.T)
    if info != 0:
        return None, None, math.inf
    Xt = X.T
    r0, r1, r2, r3, r4, r5 = Bt[15].tolist()
    s0, s1, s2, s3, s4, s5 = Xt[15].tolist()
    return Xt[0:15], U, r0 * s0 + r1 * s1 + r2 * s2 + r3 * s3 + r4 * s4 + r5 * s5
