"""Error-state EKF: IMU as the prediction input, mocap pose as the measurement.

Nominal state x (16): p_b_world (m), v_b_world (m/s), q_IB (w, x, y, z), gyro bias b_g (rad/s,
body), accelerometer bias b_a (m/s^2, body). Error state dx (15): dp, dv (world), dtheta (rad,
body: q = q_hat ⊗ Exp(dtheta)), db_g, db_a. The error state is injected into the nominal state
after every update and reset to zero, so the quaternion only ever changes multiplicatively and
stays on the unit sphere.

filterpy and the specialised arithmetic: filterpy's ``KalmanFilter`` (``self.kf``) is the
filter's container: ``kf.P`` is the 15 x 15 error-state covariance (always the current one; it
is a view of a ring-buffer slot that is reused later, so copy it, or use ``covariance``, to keep
it), ``kf.H`` the measurement Jacobian, ``kf.R`` the mocap noise, ``kf.x`` the error-state mean
(zero between updates). The equations are filterpy's: prediction P = F P F^T + Q, update with the
Joseph form P = (I - K H) P (I - K H)^T + K R K^T. They are evaluated by specialised code
instead of ``kf.predict``/``kf.update``, which are generic and allocate: every predict also
multiplies the (zero) mean and copies x and P into x_prior/P_prior; every update builds the
dense I - K H, inverts S by a general LU, multiplies 15 x 15 matrices by the 0/1 H and copies x,
P and z (about 5 us and 20-30 us per call here, against 100 us for predict + update). The
specialised code writes F P F^T + Q into preallocated buffers (the ring-buffer slot of the
sample), and uses that H only selects the position and attitude errors (sel = 0, 1, 2, 6, 7, 8):
P H^T = P[:, sel], H P = P[sel, :], S = P[sel, sel] + R; one Cholesky factorisation S = U^T U
(LAPACK via scipy) gives K^T and S^-1 r in one solve; the Joseph form is evaluated as
P - [K, P H^T - K S] [H P; K^T], one 15 x 12 by 12 x 15 product. The tests pin both against
``KalmanFilter.predict``/``update`` on the same matrices.

Sensor models assumed (world z up, gravity g_world = [0, 0, -g]):
    gyro = omega_b_body + b_g + n_g,   specific force f = R_IB^T (a_world - g_world) + b_a + n_a,
    mocap: p_m = p + n_p,   q_m = q_IB ⊗ Exp(n_theta).
A fixed mocap calibration offset (q_m = q_IB ⊗ q_off, SITL ``physical_like``) is not estimated:
the filter then tracks the mocap's body frame and, in hover, absorbs g x offset into b_a.

Propagation between two IMU samples (t0, u0) -> (t1, u1), dt = t1 - t0: mean bias-corrected rate
w = (gyro0 + gyro1)/2 - b_g, q1 = q0 ⊗ Exp(w dt); world accelerations a_i = R_i (f_i - b_a) + g
at both ends; v1 = v0 + (a0 + a1) dt/2; p1 = p0 + v0 dt + (a0/3 + a1/6) dt^2 (exact for an
acceleration linear in time). :func:`propagate` is that map and :func:`transition_matrix` its
error-state Jacobian (the right Jacobian of SO(3) taken to first order; tested against finite
differences). Process noise: the densities of ``config/estimation.py``, Qd = density^2 dt.

Latency: every IMU sample is kept in a ring buffer (``buffer.samples``) with the state,
covariance and transition matrix after it. A pose captured at t_c (same time base as the IMU
sample times) is applied at t_c: the filter goes back to the newest buffered state not after
t_c, propagates to t_c (IMU interpolated linearly), gates and updates there, and carries the
result forward to the newest sample through the buffer. ``buffer.repropagation = "exact"``
re-runs the nonlinear propagation and covariance over every buffered sample after t_c;
``"linear"`` (default) carries the update's correction K r and covariance reduction K S K^T
forward through the stored transition matrices (first order in the correction; agrees with
"exact" to micrometres, see the tests) and costs one 15 x 7 product per buffered sample; the
older buffered states take the correction when a later pose starts from them, and the posterior
at t_c itself is only formed if a later pose starts there (two poses within one IMU interval).
A pose captured after the newest IMU sample waits (one slot, newest wins) until the IMU gets
there.

Dropouts: without poses the filter runs on the IMU alone, the covariance grows, and ``stale`` is
set once no pose captured within ``mocap.stale_after_s`` was accepted. Outliers: a pose whose
innovation's squared Mahalanobis distance exceeds the chi-square (6 dof) quantile
``gating.confidence`` is rejected and counted (as is one whose S is not positive definite);
``gating.max_consecutive_rejections`` rejections in a row re-anchor position and attitude on the
mocap (a lost filter must not ignore mocap forever). Bad inputs (non-finite, wrong shape,
non-unit quaternion, time going backwards) are counted and dropped, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import casadi as ca
import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg.lapack import dpotrf, dpotrs

from ..codegen import FastFunction
from ..config.estimation import EstimationParams
from ..model.so3 import quat_conj_np, quat_exp_np, quat_log_np, quat_mul_np

# Index slices of the nominal state (16) and the error state (15).
P_, V_, Q_, BG_, BA_ = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16)
DP, DV, DTH, DBG, DBA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
_MEAS_IDX = np.array([0, 1, 2, 6, 7, 8])  # the error-state entries the mocap measures (H selects)
_I3 = np.eye(3)


# ----------------------------------------------------------------------------------------------
# The discrete model (pure functions; the filter uses the fused version _step)
# ----------------------------------------------------------------------------------------------
def _phi_index() -> np.ndarray:
    """Flat indices (row-major 15 x 15) of the entries of Phi that _step writes, in its order."""
    idx = []
    for r0, c0 in ((0, 6), (0, 9), (0, 12), (3, 6), (3, 9), (3, 12), (6, 6), (6, 9)):
        for r in range(3):
            for c in range(3):
                idx.append((r0 + r) * 15 + c0 + c)
    idx += [0 * 15 + 3, 1 * 15 + 4, 2 * 15 + 5]
    return np.array(idx)


_PHI_IDX = _phi_index()


def _step(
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
    :func:`_step_terms` in Python floats (for 3-vectors several times faster than numpy); the
    filter's per-sample prediction runs the same terms compiled (:func:`prediction_function`).
    """
    xo, phi = _step_terms(x.tolist(), u0.tolist(), u1.tolist(), dt, g_world.tolist(), _FLOAT_OPS)
    x_out[:] = xo
    Phi.put(_PHI_IDX, phi)


class _FloatOps:
    """The two non-polynomial operations of :func:`_step_terms` in Python floats."""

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


def _step_terms(x, u0, u1, dt, g_world, ops) -> tuple[tuple, tuple]:
    """(x_out (16 values), the Phi entries at ``_PHI_IDX`` (75 values)) of :func:`_step`, for
    sequences of numbers or of CasADi scalars (``ops``: :class:`_FloatOps` / :class:`_CasadiOps`)."""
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
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = _rot(qw, qx, qy, qz)
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = _rot(rw, rx, ry, rz)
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
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = _rot(dw, dx_, dy, dz)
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


def _rot(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """Row-major rotation matrix of a unit quaternion."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
        2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
        2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy),
    )  # fmt: skip


def propagate(x: np.ndarray, u0: np.ndarray, u1: np.ndarray, dt: float, gravity_mps2: float) -> np.ndarray:
    """The nominal-state map x(t0) -> x(t0 + dt) for IMU samples ``u0``, ``u1``."""
    out = np.empty(16)
    _step(
        np.asarray(x, float),
        np.asarray(u0, float),
        np.asarray(u1, float),
        dt,
        _gvec(gravity_mps2),
        out,
        np.eye(15),
    )
    return out


def transition_matrix(
    x: np.ndarray, u0: np.ndarray, u1: np.ndarray, dt: float, gravity_mps2: float
) -> np.ndarray:
    """The error-state Jacobian of :func:`propagate` at ``x``."""
    Phi = np.eye(15)
    _step(
        np.asarray(x, float),
        np.asarray(u0, float),
        np.asarray(u1, float),
        dt,
        _gvec(gravity_mps2),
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
    return np.array(_residual(x, p_world_m, q_wxyz))


def _residual(x: np.ndarray, p_world_m: np.ndarray, q_wxyz: np.ndarray) -> tuple[float, ...]:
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


def _boxplus_into(x: np.ndarray, dx: np.ndarray) -> None:
    """In place x <- x ⊞ dx (float arithmetic; q <- q ⊗ Exp(dtheta), renormalised)."""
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


class _Correction(NamedTuple):
    """A 'linear' delayed update carried forward to the n slots first, first + 1, ... (mod N):
    with G[k] = Phi(t_slot, tc) K, E[k] = G[k] [U^T, r] = [W[k], D[k]] holds slot k's state
    correction D[k] and the factor of its covariance reduction G[k] S G[k]^T = W[k] W[k]^T
    (S = U^T U); the newest slot's time is t_last."""

    id: int
    first: int
    n: int
    E: np.ndarray
    t_last: float


MEASUREMENT_JACOBIAN = np.zeros((6, 15))
MEASUREMENT_JACOBIAN[0:3, DP] = _I3
MEASUREMENT_JACOBIAN[3:6, DTH] = _I3
MEASUREMENT_JACOBIAN.setflags(write=False)


def _gvec(gravity_mps2: float) -> np.ndarray:
    return np.array([0.0, 0.0, -float(gravity_mps2)])


# ----------------------------------------------------------------------------------------------
# Results, counters, outputs
# ----------------------------------------------------------------------------------------------
class MocapUpdate(StrEnum):
    """What :meth:`ErrorStateEkf.update_mocap` did with a pose."""

    ACCEPTED = "accepted"
    INITIALIZED = "initialized"
    REANCHORED = "reanchored"
    GATED = "gated"
    PENDING = "pending"
    TOO_OLD = "too_old"
    OUT_OF_ORDER = "out_of_order"
    INVALID = "invalid"
    OCCLUDED = "occluded"


@dataclass
class EkfCounters:
    imu_samples: int = 0
    imu_invalid: int = 0
    imu_out_of_order: int = 0
    imu_gaps: int = 0
    mocap: dict[str, int] = field(default_factory=lambda: {m.value: 0 for m in MocapUpdate})
    pending_replaced: int = 0
    repropagated_steps: int = 0


@dataclass(slots=True)
class EkfOutput:
    """The estimate for the controller at ``t_s`` (the newest IMU sample time).

    p_b_world (m), v_b_world (m/s), q_IB (w, x, y, z), omega_b_body (rad/s, bias-corrected gyro
    of the newest sample), specific_force_body (m/s^2, bias-corrected), accel_bias_body (m/s^2)
    and gyro_bias_body (rad/s), covariance (15 x 15 in the error-state order dp, dv, dtheta,
    db_g, db_a). Flags: initialized, stale (no recent pose), converged, healthy.
    """

    t_s: float
    p_b_world: np.ndarray
    v_b_world: np.ndarray
    q_IB: np.ndarray
    omega_b_body: np.ndarray
    specific_force_body: np.ndarray
    accel_bias_body: np.ndarray
    gyro_bias_body: np.ndarray
    covariance: np.ndarray
    initialized: bool
    stale: bool
    converged: bool
    healthy: bool
    t_last_mocap_s: float


def prediction_function(g_world: np.ndarray) -> ca.Function:
    """One prediction as a CasADi function: (x (16), u0 (6), u1 (6), dt, P (225), Qd (225)) ->
    (x (16), Phi (225), Phi P Phi^T + Qd (225)). The state is :func:`_step_terms`; the process
    noise Qd(dt) comes in (the filter's own, cached ``_qd``); matrices are flat in row-major
    order (numpy's C order)."""
    x, u0, u1 = ca.SX.sym("x", 16), ca.SX.sym("u0", 6), ca.SX.sym("u1", 6)
    dt, p, qd = ca.SX.sym("dt"), ca.SX.sym("P", 225), ca.SX.sym("Qd", 225)
    xo, phi = _step_terms(
        ca.vertsplit(x), ca.vertsplit(u0), ca.vertsplit(u1), dt, [float(v) for v in g_world], _CasadiOps
    )
    Phi = ca.SX(ca.DM.eye(15))  # identity, structurally zero elsewhere
    for k, v in zip(_PHI_IDX.tolist(), phi, strict=True):
        Phi[k // 15, k % 15] = v

    def matrix(flat):  # row-major flat -> matrix
        return ca.reshape(flat, 15, 15).T

    def flat(A):
        return ca.reshape(ca.densify(A).T, 225, 1)

    P_out = ca.mtimes(ca.mtimes(Phi, matrix(p)), Phi.T) + matrix(qd)
    return ca.Function(
        "ekf_prediction", [x, u0, u1, dt, p, qd], [ca.vertcat(*xo), flat(Phi), flat(P_out)], {"cse": True}
    )


# ----------------------------------------------------------------------------------------------
# The filter
# ----------------------------------------------------------------------------------------------
class ErrorStateEkf:
    """IMU/mocap error-state EKF with latency compensation (see the module docstring).

    ``predict(t_s, gyro, specific_force)`` at the IMU rate; ``update_mocap(t_capture_s, p, q)``
    whenever a pose arrives (capture time in the IMU's time base); ``output()`` for the controller.
    The filter initializes itself from the first valid pose (velocity and biases zero).
    """

    def __init__(self, params: EstimationParams, gravity_mps2: float):
        if isinstance(gravity_mps2, bool) or not isinstance(gravity_mps2, (int, float)):
            raise ValueError(f"gravity_mps2 must be a number, got {gravity_mps2!r}")
        if not (math.isfinite(gravity_mps2) and gravity_mps2 > 0):
            raise ValueError(f"gravity_mps2 must be finite and > 0, got {gravity_mps2!r}")
        self.params = params
        self._g = _gvec(gravity_mps2)
        self._chi2 = params.gating.chi2_threshold
        self._max_rejections = params.gating.max_consecutive_rejections
        self._stale_after = params.mocap.stale_after_s
        self._max_dt = params.imu.max_dt_s
        self._linear = params.buffer.repropagation == "linear"
        m = params.mocap
        kf = KalmanFilter(dim_x=15, dim_z=6)
        kf.H = MEASUREMENT_JACOBIAN.copy()
        kf.R = np.diag([m.position_std_m**2] * 3 + [m.attitude_std_rad**2] * 3)
        self._R = kf.R.copy()
        self.kf = kf
        # Discrete process noise Qd(dt) = dt Q1 + dt^2 Q2 + dt^3 Q3 (the white accelerometer noise
        # also integrated into position); cached for the last dt.
        dens = params.process_noise_density
        self._Q1 = np.diag(np.concatenate([np.zeros(3), dens]))
        self._Q2 = np.zeros((15, 15))
        self._Q3 = np.zeros((15, 15))
        sa2 = dens[0]
        for k in range(3):
            self._Q2[k, 3 + k] = self._Q2[3 + k, k] = 0.5 * sa2
            self._Q3[k, k] = sa2 / 3.0
        # The three have no entry in common, so [dt, dt^2, dt^3] @ Q123 is exactly the sum above.
        self._Q123 = np.stack([self._Q1.ravel(), self._Q2.ravel(), self._Q3.ravel()])
        # the per-sample prediction (state, transition matrix, covariance) compiled
        self._predict_fast = FastFunction(prediction_function(self._g))
        # Two cached Qd(dt): the regular IMU period stays cached while the odd partial steps to
        # capture times use the other entry (most recently used first). Entries [dt, Qd, Qd flat].
        self._qcache = []
        for _ in range(2):
            Q = np.zeros((15, 15))
            self._qcache.append([-1.0, Q, Q.reshape(225)])
        i0 = params.initial
        self._P0_diag = (
            np.array(
                [i0.position_std_m] * 3
                + [i0.velocity_std_mps] * 3
                + [i0.attitude_std_rad] * 3
                + [i0.gyro_bias_std_rad_s] * 3
                + [i0.accel_bias_std_mps2] * 3
            )
            ** 2
        )
        # Ring buffer, one slot per IMU sample: time, raw IMU, then (once initialized) the state,
        # covariance and transition matrix after that sample. _step writes only the non-trivial
        # entries of a transition matrix, so every slot starts as the identity.
        n = params.buffer.samples
        self._N = n
        self._rt = [-math.inf] * n  # a list: read one float at a time
        self._ru = np.zeros((n, 6))
        self._rx = np.zeros((n, 16))
        self._rP = np.zeros((n, 15, 15))
        self._rPhi = np.tile(np.eye(15), (n, 1, 1))
        self._rvalid = [False] * n
        # The slots as lists of views (indexing a list is several times cheaper than an array).
        self._ruv, self._rxv, self._rPv, self._rPhiv = (
            list(a) for a in (self._ru, self._rx, self._rP, self._rPhi)
        )
        # 'linear' corrections: slot i already contains every correction with id <= _rcorr[i];
        # newer ones that cover it are folded in when it is next used (see _transport).
        self._rcorr = [0] * n
        self._corr_id = 0
        self._corrs: list[_Correction] = []
        self._head = -1
        self._count = 0
        # Current state, at time self._t with the IMU sample self._u there. self._x and self._P
        # (which is also kf.P) refer to the newest buffer slot once a sample has been propagated,
        # else to the own buffers _xo, _Po; self._u is never written in place either (it is
        # rebound to a buffer slot or a fresh array).
        self._xo = np.zeros(16)
        self._xo[6] = 1.0
        self._Po = kf.P
        self._x = self._xo
        self._P = self._Po
        self._t = math.nan
        self._u = np.zeros(6)
        self._t_imu_last: float | None = None
        self._u_last = np.zeros(6)
        self._uin = np.empty(6)
        self.initialized = False
        # The node of the newest accepted pose: time, IMU there, posterior state and covariance
        # (own buffers, swapped with the scratch _xc, _Pc).
        self._n_t = -math.inf
        self._n_u = np.zeros(6)
        self._n_x = np.zeros(16)
        self._n_P = np.zeros((15, 15))
        # 'linear': the node may hold the prior at its time and (K, r), the update not yet applied
        # (only a later pose that starts from the node needs the posterior there; _node_posterior).
        self._n_gain: tuple[np.ndarray, np.ndarray] | None = None
        self._t_last_mocap = -math.inf
        self._pending: tuple[float, np.ndarray, np.ndarray] | None = None
        self._consecutive_rejections = 0
        self.last_mahalanobis2 = math.nan
        self.counters = EkfCounters()
        # Scratch for the delayed update: state and covariance at the capture time, the partial
        # step's transition matrix, [P H^T; r] (16 x 6, so that its transpose is the
        # Fortran-order right-hand side of the Cholesky solve), S (for the gain; _posterior has
        # its own), the Joseph form's factors M1 = [K, P H^T - K S] (15 x 12) and
        # M2 = [H P; K^T] (12 x 15), the attitude reset Jacobian (identity outside its dtheta
        # block), K [U^T, r] for _transport, and products.
        self._xc = np.zeros(16)
        self._Pc = np.zeros((15, 15))
        self._Phic = np.eye(15)
        self._Bt = np.zeros((16, 6))
        self._Sr = np.zeros((6, 6))
        self._S = np.zeros((6, 6))
        self._M1 = np.zeros((15, 12))
        self._M2 = np.zeros((12, 15))
        self._Gr = np.eye(15)
        self._T = np.zeros((15, 15))
        self._C = np.zeros((15, 6))
        self._KE = np.zeros((15, 7))

    # -- inputs ---------------------------------------------------------------------------------
    def predict(self, t_s: float, gyro_rad_s_body, specific_force_mps2_body) -> bool:
        """Add one IMU sample (raw gyro rad/s and specific force m/s^2, body axes) at ``t_s`` and
        propagate to it. False (and counted) if the sample is invalid or not after the last."""
        u = self._uin
        try:
            t = float(t_s)
            if np.shape(gyro_rad_s_body) != (3,) or np.shape(specific_force_mps2_body) != (3,):
                raise ValueError("shape")
            u[0:3] = gyro_rad_s_body
            u[3:6] = specific_force_mps2_body
        except (TypeError, ValueError):
            self.counters.imu_invalid += 1
            return False
        a, b, c, d, e, f = u.tolist()
        if not (math.isfinite(t) and math.isfinite(a + b + c + d + e + f)):
            self.counters.imu_invalid += 1
            return False
        t_last = self._t_imu_last
        if t_last is not None:
            if t <= t_last:
                self.counters.imu_out_of_order += 1
                return False
            if t - t_last > self._max_dt:
                self.counters.imu_gaps += 1
        self.counters.imu_samples += 1
        i = self._head + 1
        if i == self._N:
            i = 0
        self._rt[i] = t
        ui = self._ruv[i]
        ui[:] = u
        self._rcorr[i] = self._corr_id
        if self.initialized:
            f = self._predict_fast  # _step and _cov_step in one compiled call
            a = f.inputs
            a[0][:] = self._x
            a[1][:] = self._u
            a[2][:] = ui
            dt = t - self._t
            a[3][0] = dt
            a[4][:] = self._P.reshape(225)
            a[5][:] = self._qd(dt).reshape(225)
            f()
            x = self._rxv[i]
            x[:] = f.outputs[0]
            self._rPhiv[i].reshape(225)[:] = f.outputs[1]
            P = self._rPv[i]
            P.reshape(225)[:] = f.outputs[2]
            self._x = x
            self._P = self.kf.P = P
            self._t = t
            self._u = ui
            self._rvalid[i] = True
        else:
            self._rvalid[i] = False
        self._head = i
        if self._count < self._N:
            self._count += 1
        self._t_imu_last = t
        self._u_last = ui
        if self._pending is not None and self._pending[0] <= t:
            tc, p, q = self._pending
            self._pending = None
            self._count_mocap(
                self._apply_delayed(tc, p, q) if self.initialized else self._initialize(tc, p, q)
            )
        return True

    def predict_imu(self, sample) -> bool:
        """:meth:`predict` for any object with ``t_s, gyro_rad_s_body, specific_force_mps2_body``."""
        return self.predict(sample.t_s, sample.gyro_rad_s_body, sample.specific_force_mps2_body)

    def update_mocap(self, t_capture_s: float, p_world_m, q_wxyz) -> MocapUpdate:
        """Fuse one pose (q_IB, w x y z) captured at ``t_capture_s`` (IMU time base)."""
        res = self._update_mocap(t_capture_s, p_world_m, q_wxyz)
        self._count_mocap(res)
        return res

    def update_mocap_sample(self, sample) -> MocapUpdate:
        """:meth:`update_mocap` for an object with ``t_capture_s, occluded, p_world_m, q_wxyz``
        (a :class:`dsam_companion.io.mocap.MocapReading` or the SITL's ``MocapSample``)."""
        if bool(getattr(sample, "occluded", False)):
            self._count_mocap(MocapUpdate.OCCLUDED)
            return MocapUpdate.OCCLUDED
        return self.update_mocap(sample.t_capture_s, sample.p_world_m, sample.q_wxyz)

    # -- outputs --------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Time of the current estimate (the newest IMU sample once initialized; NaN before)."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """A copy of the nominal state [p, v, q_wxyz, b_g, b_a]."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the 15 x 15 error-state covariance (order dp, dv, dtheta, db_g, db_a)."""
        return self._P.copy()

    @property
    def stale(self) -> bool:
        """No pose captured within ``mocap.stale_after_s`` of the current time was accepted."""
        if not self.initialized:
            return True
        return self._t - self._t_last_mocap > self._stale_after

    @property
    def healthy(self) -> bool:
        """Initialized, everything finite, variances non-negative and the position std within
        ``health.max_position_std_m``."""
        return self._flags()[1]

    @property
    def converged(self) -> bool:
        """Attitude and accelerometer-bias stds below their ``health.converged_*`` limits."""
        return self._flags()[2]

    def _flags(self) -> tuple[bool, bool, bool]:
        """(stale, healthy, converged)."""
        if not self.initialized:
            return True, False, False
        stale = self._t - self._t_last_mocap > self._stale_after
        P = self._P
        d = P.diagonal().tolist()
        h = self.params.health
        healthy = (
            math.isfinite(float(self._x.sum()))
            and math.isfinite(float(P.sum()))
            and min(d) >= 0.0
            and max(d[0:3]) <= h.max_position_std_m**2
        )
        converged = (
            healthy
            and max(d[6:9]) < h.converged_attitude_std_rad**2
            and max(d[12:15]) < h.converged_accel_bias_std_mps2**2
        )
        return stale, healthy, converged

    def output(self) -> EkfOutput:
        """The estimate for the controller (copies; see :class:`EkfOutput`)."""
        x = self._x.copy()
        u = self._u_last
        stale, healthy, converged = self._flags()
        return EkfOutput(
            t_s=self._t,
            p_b_world=x[0:3],
            v_b_world=x[3:6],
            q_IB=x[6:10],
            omega_b_body=u[0:3] - x[10:13],
            specific_force_body=u[3:6] - x[13:16],
            accel_bias_body=x[13:16],
            gyro_bias_body=x[10:13],
            covariance=self._P.copy(),
            initialized=self.initialized,
            stale=stale,
            converged=converged,
            healthy=healthy,
            t_last_mocap_s=self._t_last_mocap,
        )

    def process_noise(self, dt: float) -> np.ndarray:
        """The discrete process noise Qd(dt) added per propagation step (a copy)."""
        return self._qd(float(dt)).copy()

    # -- internals ------------------------------------------------------------------------------
    def _count_mocap(self, res: MocapUpdate) -> None:
        self.counters.mocap[res] += 1  # a StrEnum member is its value as a key

    def _qd(self, dt: float) -> np.ndarray:
        c = self._qcache
        tol = 1e-12 * dt
        if abs(dt - c[0][0]) <= tol:
            return c[0][1]
        c.reverse()
        e = c[0]
        if abs(dt - e[0]) > tol:
            np.matmul(np.array((dt, dt * dt, dt * dt * dt)), self._Q123, out=e[2])
            e[0] = dt
        return e[1]

    def _cov_step(self, P: np.ndarray, Phi: np.ndarray, dt: float, out: np.ndarray) -> None:
        """out <- Phi P Phi^T + Qd(dt) (filterpy's predict of the covariance; out may be P)."""
        T = self._T
        np.matmul(Phi, P, out=T)
        np.matmul(T, Phi.T, out=out)
        out += self._qd(dt)

    def _update_mocap(self, t_capture_s, p_world_m, q_wxyz) -> MocapUpdate:
        try:
            tc = float(t_capture_s)
            p = np.array(p_world_m, dtype=float)
            q = np.array(q_wxyz, dtype=float)
        except (TypeError, ValueError):
            return MocapUpdate.INVALID
        if p.shape != (3,) or q.shape != (4,):
            return MocapUpdate.INVALID
        p0, p1, p2 = p.tolist()
        qw, qx, qy, qz = q.tolist()
        if not (math.isfinite(tc) and math.isfinite(p0 + p1 + p2 + qw + qx + qy + qz)):
            return MocapUpdate.INVALID
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if abs(n - 1.0) > 1e-3:
            return MocapUpdate.INVALID
        q = np.array((qw / n, qx / n, qy / n, qz / n))
        if tc <= self._t_last_mocap:
            return MocapUpdate.OUT_OF_ORDER
        t_imu = self._t_imu_last
        if t_imu is None or tc > t_imu:
            # Captured after the newest IMU sample: wait until the IMU gets there.
            if self._pending is not None:
                self.counters.pending_replaced += 1
            self._pending = (tc, p, q)
            return MocapUpdate.PENDING
        if not self.initialized:
            return self._initialize(tc, p, q)
        return self._apply_delayed(tc, p, q)

    def _initialize(self, tc: float, p: np.ndarray, q: np.ndarray) -> MocapUpdate:
        """Start at the pose captured at tc (some IMU sample is at or after tc): velocity and
        biases zero, initial covariance; then propagate through the newer IMU samples."""
        base, nxt = self._scan(tc)
        if base is not None and nxt is not None:
            u_c = self._interp(base, nxt, tc)
        elif nxt is not None:  # every buffered sample is newer: hold the oldest back to tc
            u_c = self._ru[nxt].copy()
        else:  # tc is exactly the newest sample's time
            u_c = self._ru[base].copy()
        x, P = self._xc, self._Pc
        x[:] = 0.0
        x[P_] = p
        x[Q_] = q
        P[:] = np.diag(self._P0_diag)
        self.initialized = True
        self._consecutive_rejections = 0
        self.kf.x[:] = 0.0
        self._t = tc
        self._u = u_c
        self._accept_node(tc, u_c, None)
        self._set_current(tc, u_c, nxt)
        return MocapUpdate.INITIALIZED

    def _scan(self, tc: float) -> tuple[int | None, int | None]:
        """(newest buffered slot with time <= tc, oldest buffered slot with time > tc)."""
        rt = self._rt
        N = self._N
        i = self._head
        nxt = None
        for _ in range(self._count):
            if rt[i] <= tc:
                return i, nxt
            nxt = i
            i = i - 1 if i > 0 else N - 1
        return None, nxt

    def _interp(self, a: int, b: int, tc: float) -> np.ndarray:
        ta, tb = self._rt[a], self._rt[b]
        return self._ru[a] + ((tc - ta) / (tb - ta)) * (self._ru[b] - self._ru[a])

    def _fold(self, i: int) -> None:
        """Fold every 'linear' correction that covers slot i and is not yet in it into its stored
        state and covariance."""
        have = self._rcorr[i]
        if have < self._corr_id:
            N = self._N
            T = self._T
            for c in self._corrs:
                if c.id <= have:
                    continue
                k = (i - c.first) % N
                if k < c.n:
                    Ek = c.E[k]
                    _boxplus_into(self._rxv[i], Ek[:, 6])
                    W = Ek[:, 0:6]
                    np.matmul(W, W.T, out=T)
                    self._rPv[i] -= T
            self._rcorr[i] = self._corr_id

    def _accept_node(self, tc: float, u_c: np.ndarray, gain) -> None:
        """The state and covariance at tc in the scratch _xc, _Pc become the node's (the old
        node's buffers become the scratch)."""
        self._n_t = tc
        self._n_u[:] = u_c
        self._n_x, self._xc = self._xc, self._n_x
        self._n_P, self._Pc = self._Pc, self._n_P
        self._n_gain = gain
        self._t_last_mocap = tc

    def _set_current(self, tc: float, u_c: np.ndarray, nxt: int | None) -> None:
        """After an update at tc: the node's posterior is the current estimate if no buffered
        sample is newer; else re-propagate it exactly through slots nxt..head."""
        if nxt is not None:
            self._repropagate(nxt, self._n_x, self._n_P, u_c, tc)
        else:
            self._xo[:] = self._n_x
            self._Po[:] = self._n_P
            self._x = self._xo
            self._P = self.kf.P = self._Po

    def _node_posterior(self) -> None:
        """Apply the node's deferred update (the same arithmetic, just later)."""
        K, r = self._n_gain
        self._n_gain = None
        self._posterior(self._n_x, self._n_P, K, r)

    def _repropagate(self, j: int, x: np.ndarray, P: np.ndarray, u: np.ndarray, t: float) -> None:
        """'exact': propagate state x and covariance P (at time t, IMU u) through slots j..head,
        overwriting their stored states, covariances and transition matrices; the result is the
        current estimate."""
        N = self._N
        rt, ru, rx, rP, rPhi = self._rt, self._ruv, self._rxv, self._rPv, self._rPhiv
        g = self._g
        while True:
            tj = rt[j]
            uj = ru[j]
            xj, Pj, Phij = rx[j], rP[j], rPhi[j]
            dt = tj - t
            _step(x, u, uj, dt, g, xj, Phij)
            self._cov_step(P, Phij, dt, Pj)
            x, P, u, t = xj, Pj, uj, tj
            self._rcorr[j] = self._corr_id
            self._rvalid[j] = True
            self.counters.repropagated_steps += 1
            if j == self._head:
                break
            j = j + 1 if j + 1 < N else 0
        self._x = x
        self._P = self.kf.P = P
        self._t = t
        self._u = u

    def _transport(
        self, j: int, tc: float, t_prev: float, K: np.ndarray, U: np.ndarray, r: np.ndarray
    ) -> None:
        """'linear': carry the update made at tc (gain K, innovation covariance S = U^T U,
        innovation r) forward to slots j..head through their stored transition matrices. With
        G_i = Phi(t_i, tc) K, slot i's state gets dx_i = G_i r and its covariance loses
        G_i S G_i^T = W_i W_i^T, W_i = G_i U^T (P+ = P- - K S K^T, propagated). G_i itself is not
        needed: the chain runs on E_i = G_i [U^T, r] = [W_i, dx_i] (15 x 7), one product per
        buffered sample. The newest slot (the current estimate) is corrected now; the others
        when they are next used (as the start of a later delayed update). Phi(t_j, tc) of the
        first slot is its stored transition from t_prev, shortened to start at tc by linear
        interpolation (error O(|A|^2 dt^2 / 8), far below the noise)."""
        N = self._N
        n = (self._head - j) % N + 1
        E = np.empty((n, 15, 7))
        KE = self._KE
        np.matmul(K, U.T, out=KE[:, 0:6])
        np.matmul(K, r, out=KE[:, 6])
        t_j = self._rt[j]
        frac = (t_j - tc) / (t_j - t_prev)
        # E[0] = (I + frac (Phi_j - I)) KE = KE + frac (Phi_j KE - KE)
        Ek = E[0]
        rPhi = self._rPhiv
        np.matmul(rPhi[j], KE, out=Ek)
        Ek -= KE
        Ek *= frac
        Ek += KE
        slot = j
        for k in range(1, n):
            slot = slot + 1 if slot + 1 < N else 0
            Eprev, Ek = Ek, E[k]
            np.matmul(rPhi[slot], Eprev, out=Ek)
        self._corr_id += 1
        self._corrs.append(_Correction(self._corr_id, j, n, E, self._rt[slot]))
        self.counters.repropagated_steps += n
        # The current estimate is the newest slot: correct it now (it has every older correction).
        h = self._head
        x = self._rxv[h]
        _boxplus_into(x, Ek[:, 6])
        P = self._rPv[h]
        T = self._T
        Wh = Ek[:, 0:6]
        np.matmul(Wh, Wh.T, out=T)
        P -= T
        np.add(P, P.T, out=T)
        np.multiply(T, 0.5, out=P)
        self._rcorr[h] = self._corr_id
        self._x = x
        self._P = self.kf.P = P
        self._t = self._rt[h]
        self._u = self._ruv[h]

    def _apply_delayed(self, tc: float, p: np.ndarray, q: np.ndarray) -> MocapUpdate:
        base, nxt = self._scan(tc)
        if base is None and self._count == self._N:
            return MocapUpdate.TOO_OLD  # the buffer no longer reaches back to tc
        # Start from the newest state not after tc: the last update node (always before tc), or
        # a buffered state after it (those already contain that update).
        from_node = base is None or not self._rvalid[base] or self._n_t >= self._rt[base]
        if from_node:
            if self._n_gain is not None:
                self._node_posterior()
            t0, u0, x0, P0 = self._n_t, self._n_u, self._n_x, self._n_P
        else:
            self._fold(base)
            t0, u0, x0, P0 = self._rt[base], self._ruv[base], self._rxv[base], self._rPv[base]
        corrs = self._corrs
        while corrs and corrs[0].t_last < t0:
            # A correction that ends before this start can never be needed again (they are in
            # the order of their t_last).
            del corrs[0]
        if nxt is None:
            u_c = u0.copy()
        else:  # the IMU sample interpolated to tc
            u_c = u0 + ((tc - t0) / (self._rt[nxt] - t0)) * (self._ruv[nxt] - u0)
        # The prior at tc, in scratch: the current estimate stays as it is if the pose is gated.
        x, P = self._xc, self._Pc
        if tc > t0:
            _step(x0, u0, u_c, tc - t0, self._g, x, self._Phic)
            self._cov_step(P0, self._Phic, tc - t0, P)
        else:
            x[:] = x0
            P[:] = P0
        # H selects (dp, dtheta): P H^T = P[:, sel], S = P[sel, sel] + R (dpotrf reads its
        # upper triangle).
        Bt = self._Bt
        PHT = Bt[0:15]
        P.take(_MEAS_IDX, axis=1, out=PHT)
        Bt[15] = _residual(x, p, q)
        S = self._S
        PHT.take(_MEAS_IDX, axis=0, out=S)
        S += self._R
        # Cholesky of S, then S X = [P H^T; r]^T: X = [K^T, S^-1 r]. The gate on r^T S^-1 r.
        U, info = dpotrf(S)
        if info == 0:
            X, info = dpotrs(U, Bt.T)
        if info == 0:
            Xt = X.T
            K = Xt[0:15]
            r0, r1, r2, r3, r4, r5 = Bt[15].tolist()
            s0, s1, s2, s3, s4, s5 = Xt[15].tolist()
            d2 = r0 * s0 + r1 * s1 + r2 * s2 + r3 * s3 + r4 * s4 + r5 * s5
        else:
            d2 = math.inf  # S not positive definite: the filter is broken; treat as an outlier
        self.last_mahalanobis2 = d2
        if d2 <= self._chi2:
            self._consecutive_rejections = 0
            r = Bt[15].copy()
            self._t = tc
            self._u = u_c
            if self._linear and not from_node and nxt is not None:
                # The posterior at tc is needed only if a later pose starts from this node:
                # keep the prior and (K, r) there, and carry the update forward.
                self._accept_node(tc, u_c, (K, r))
                self._transport(nxt, tc, t0, K, U, r)
                return MocapUpdate.ACCEPTED
            self._posterior(x, P, K, r)
            result = MocapUpdate.ACCEPTED
        else:
            self._consecutive_rejections += 1
            if self._consecutive_rejections < self._max_rejections:
                return MocapUpdate.GATED
            self._reanchor(x, P, p, q)
            result = MocapUpdate.REANCHORED  # a large correction: re-propagate exactly
            self._t = tc
            self._u = u_c
        self._accept_node(tc, u_c, None)
        self._set_current(tc, u_c, nxt)
        return result

    def _posterior(self, x: np.ndarray, P: np.ndarray, K: np.ndarray, r: np.ndarray) -> None:
        """In place: P <- (I - K H) P (I - K H)^T + K R K^T (filterpy's Joseph form), x <- x ⊞ K r,
        then the attitude reset. With H selecting sel, the Joseph form is
        P - K (H P) - (P H^T - K S) K^T, S = H P H^T + R: one 15 x 12 by 12 x 15 product,
        M1 M2 with M1 = [K, P H^T - K S], M2 = [H P; K^T]. (Taking H P as (P H^T)^T instead
        would, for a P symmetric only to rounding, amplify its antisymmetric part by I + K H at
        every update instead of damping it by I - K H.)"""
        M1, M2, Sr, T = self._M1, self._M2, self._Sr, self._T
        M2[0:3] = P[0:3]
        M2[3:6] = P[6:9]
        M2[6:12] = K.T
        M1[:, 0:6] = K
        C = M1[:, 6:12]
        P.take(_MEAS_IDX, axis=1, out=C)
        Sr[0:3] = C[0:3]
        Sr[3:6] = C[6:9]
        Sr += self._R
        np.matmul(K, Sr, out=self._C)
        C -= self._C
        np.matmul(M1, M2, out=T)
        P -= T
        self._inject(x, P, K @ r)

    def _inject(self, x: np.ndarray, P: np.ndarray, dx: np.ndarray) -> None:
        """x <- x ⊞ dx, and the attitude-reset Jacobian G = I - [dtheta/2]x applied to P."""
        _boxplus_into(x, dx)
        a, b, c = (0.5 * dx[6:9]).tolist()
        G, T = self._Gr, self._T
        G[6:9, 6:9] = ((1.0, c, -b), (-c, 1.0, a), (b, -a, 1.0))
        np.matmul(G, P, out=T)
        np.matmul(T, G.T, out=P)

    def _reanchor(self, x: np.ndarray, P: np.ndarray, p: np.ndarray, q: np.ndarray) -> None:
        """Put position and attitude on the measurement; forget their correlations; velocity
        uncertainty back to its initial value (biases are kept)."""
        x[P_] = p
        x[Q_] = q
        self._consecutive_rejections = 0
        P[0:9, :] = 0.0
        P[:, 0:9] = 0.0
        d = np.arange(9)
        P[d, d] = self._P0_diag[:9]
