"""The project's one home for rotations (the SITL keeps its own on purpose).

Two families with the same formulas:

* CasADi operations (``skew``, ``quat_mul``, ``quat_conj``, ``quat_to_rot``, ``quat_exp``,
  ``rot_to_quat``, ...), valid for CasADi SX/MX symbols and numeric DM/ndarray inputs alike; the
  compiled controllers and models are built from these.
* Plain-float numpy twins with the suffix ``_np`` for hot numeric paths (a few microseconds for
  3- and 4-vectors, where CasADi's call overhead would dominate), plus ``quat_log_np``,
  ``so3_exp_np`` and ``right_jacobian_np``. :func:`quat_to_rot_terms` is the rotation matrix as
  nine scalars for unrolled code over floats or CasADi scalars.

Quaternions are [w, x, y, z] (Hamilton product). ``quat_to_rot(q)`` is R_IB for q = q_IB: it
maps body-frame vectors to the world frame. The formulas assume a unit quaternion. ``quat_exp``
maps a rotation vector (rad) to a unit quaternion, ``quat_log_np`` back (the shortest rotation,
treating q and -q as the same rotation).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np


def skew(x):
    """[x]_x of eq. A-3: skew(x) @ y == cross(x, y)."""
    return ca.vertcat(
        ca.horzcat(0, -x[2], x[1]),
        ca.horzcat(x[2], 0, -x[0]),
        ca.horzcat(-x[1], x[0], 0),
    )


def rot_x(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def rot_y(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rot_z(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def quat_to_rot(q):
    """Rotation matrix of the unit quaternion q = [w, x, y, z]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_mul(a, b):
    """Hamilton product a (x) b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q):
    return ca.vertcat(q[0], -q[1], -q[2], -q[3])


def rot_to_quat(R):
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix (Shepperd's method: the
    branch of the largest of trace and diagonal, so the square root is of a number >= 1)."""
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    tr = m00 + m11 + m22
    # each branch's root argument clamped at 1 (its value where that branch is taken): the other
    # branches stay finite, so no NaN can leak through if_else
    s0 = 2 * ca.sqrt(ca.fmax(1 + tr, 1.0))
    s1 = 2 * ca.sqrt(ca.fmax(1 + m00 - m11 - m22, 1.0))
    s2 = 2 * ca.sqrt(ca.fmax(1 + m11 - m00 - m22, 1.0))
    s3 = 2 * ca.sqrt(ca.fmax(1 + m22 - m00 - m11, 1.0))
    q0 = ca.vertcat(0.25 * s0, (m21 - m12) / s0, (m02 - m20) / s0, (m10 - m01) / s0)
    q1 = ca.vertcat((m21 - m12) / s1, 0.25 * s1, (m01 + m10) / s1, (m02 + m20) / s1)
    q2 = ca.vertcat((m02 - m20) / s2, (m01 + m10) / s2, 0.25 * s2, (m12 + m21) / s2)
    q3 = ca.vertcat((m10 - m01) / s3, (m02 + m20) / s3, (m12 + m21) / s3, 0.25 * s3)
    q = ca.if_else(
        tr > 0,
        q0,
        ca.if_else(ca.logic_and(m00 > m11, m00 > m22), q1, ca.if_else(m11 > m22, q2, q3)),
    )
    n = ca.sqrt(ca.dot(q, q))
    return q / ca.if_else(q[0] < 0, -n, n)


def quat_rate_matrix(q):
    """Lambda(q) (4x3) of eq. 2-3: q_dot = 1/2 Lambda(q) omega_body, i.e. q (x) [0, omega] / 2."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(-x, -y, -z),
        ca.horzcat(w, -z, y),
        ca.horzcat(z, w, -x),
        ca.horzcat(-y, x, w),
    )


def quat_exp(phi):
    """Unit quaternion of the rotation vector ``phi`` (rad), CasADi twin of :func:`quat_exp_np`
    (its small-angle branch chosen by ``if_else``; the other branch stays finite)."""
    a = ca.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    small = a < 1e-12
    an = ca.fmax(a, 1e-12)
    s = ca.sin(0.5 * an) / an
    q_big = ca.vertcat(ca.cos(0.5 * an), phi[0] * s, phi[1] * s, phi[2] * s)
    q_small = ca.vertcat(1.0, 0.5 * phi[0], 0.5 * phi[1], 0.5 * phi[2]) / ca.sqrt(1.0 + 0.25 * a * a)
    return ca.if_else(small, q_small, q_big)


# ------------------------------------------------------------------------------------------------
# numpy twins in plain floats (hot numeric paths)
# ------------------------------------------------------------------------------------------------
def skew_np(v) -> np.ndarray:
    """numpy twin of :func:`skew`: skew_np(v) @ u == cross(v, u)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def quat_mul_np(a, b) -> np.ndarray:
    """numpy twin of :func:`quat_mul`: the Hamilton product a (x) b."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj_np(q) -> np.ndarray:
    """numpy twin of :func:`quat_conj` (the inverse of a unit quaternion)."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_to_rot_terms(w, x, y, z) -> tuple:
    """The nine entries (row-major) of :func:`quat_to_rot` as scalars, for unrolled code over
    Python floats or CasADi scalars alike."""
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def quat_to_rot_np(q) -> np.ndarray:
    """numpy twin of :func:`quat_to_rot` (same formula, unit quaternion)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array(quat_to_rot_terms(w, x, y, z)).reshape(3, 3)


def quat_exp_np(phi) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of the rotation vector ``phi`` (rad)."""
    px, py, pz = float(phi[0]), float(phi[1]), float(phi[2])
    a = math.sqrt(px * px + py * py + pz * pz)
    if a < 1e-12:
        return np.array([1.0, 0.5 * px, 0.5 * py, 0.5 * pz]) / math.sqrt(1.0 + 0.25 * a * a)
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), px * s, py * s, pz * s])


def quat_log_np(q) -> np.ndarray:
    """Rotation vector (rad, norm <= pi) of the unit quaternion ``q`` (sign-insensitive)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-9:
        k = 2.0 / w if w > 0.0 else 2.0
        return np.array((k * x, k * y, k * z))
    k = 2.0 * math.atan2(n, w) / n
    return np.array((k * x, k * y, k * z))


def so3_exp_np(phi) -> np.ndarray:
    """Rotation matrix Exp(phi) of the rotation vector ``phi`` (rad)."""
    return quat_to_rot_np(quat_exp_np(phi))


def right_jacobian_np(phi) -> np.ndarray:
    """Right Jacobian of SO(3): Exp(phi + d) ~ Exp(phi) Exp(J_r(phi) d) to first order in d."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    K = skew_np(phi)
    if a2 < 1e-8:
        # Series: I - K/2 + K^2/6 (error O(|phi|^3) < 1e-12).
        return np.eye(3) - 0.5 * K + (K @ K) / 6.0
    a = math.sqrt(a2)
    c1 = (1.0 - math.cos(a)) / a2
    c2 = (a - math.sin(a)) / (a2 * a)
    return np.eye(3) - c1 * K + c2 * (K @ K)


_ROT_TO_QUAT: list[ca.Function] = []


def rot_to_quat_np(R: np.ndarray) -> np.ndarray:
    """:func:`rot_to_quat` of one rotation matrix (3, 3) -> (4,), or of a stack (K, 3, 3) -> (K, 4),
    as numpy (the same expression, evaluated by CasADi)."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3) or R.ndim not in (2, 3):
        raise ValueError(f"rot_to_quat_np needs a (3, 3) or (K, 3, 3) array, got shape {R.shape}")
    if not _ROT_TO_QUAT:
        m = ca.SX.sym("R", 3, 3)
        _ROT_TO_QUAT.append(ca.Function("rot_to_quat", [m], [rot_to_quat(m)]))
    f = _ROT_TO_QUAT[0]
    if R.ndim == 2:
        return np.asarray(f(R)).ravel()
    if R.shape[0] == 0:
        return np.zeros((0, 4))
    return np.asarray(f.map(R.shape[0])(np.hstack(list(R)))).T
