"""Rotation helpers written once in CasADi operations, valid for CasADi SX/MX symbols and for
numeric DM/ndarray inputs alike.

Quaternions are [w, x, y, z] (Hamilton product). ``quat_to_rot(q)`` is R_IB for q = q_IB: it
maps body-frame vectors to the world frame. The formula assumes a unit quaternion.
"""

from __future__ import annotations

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


def quat_to_rot_np(q: np.ndarray) -> np.ndarray:
    """numpy twin of :func:`quat_to_rot` for hot numeric paths (same formula, unit quaternion)."""
    w, x, y, z = (float(c) for c in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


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
