"""Small SO(3)/quaternion helpers for the estimator, in plain float arithmetic (fast for 3- and
4-vectors). Quaternions are [w, x, y, z], Hamilton product; q_IB maps body vectors to world.
``exp``/``log`` map rotation vectors (rad) to unit quaternions and back; ``log`` returns the
shortest rotation (it treats q and -q as the same rotation).
"""

from __future__ import annotations

import math

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x such that [v]x u = v x u."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        )
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array((q[0], -q[1], -q[2], -q[3]), dtype=float)


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``phi`` (rad)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        # 2nd-order series; |error| < 1e-19.
        s = 0.5 - a2 / 48.0
        w = 1.0 - a2 / 8.0
    else:
        a = math.sqrt(a2)
        s = math.sin(0.5 * a) / a
        w = math.cos(0.5 * a)
    q = np.array((w, s * x, s * y, s * z))
    return q / math.sqrt(float(q @ q))


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, |.| <= pi) of the unit quaternion ``q`` (sign-insensitive)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-9:
        k = 2.0 / w if w > 0.0 else 2.0
        return np.array((k * x, k * y, k * z))
    k = 2.0 * math.atan2(n, w) / n
    return np.array((k * x, k * y, k * z))


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit quaternion ``q`` (R_IB for q_IB)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.array(
        (
            (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
            (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
            (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
        )
    )


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix Exp(phi) (Rodrigues)."""
    return quat_to_rotmat(quat_exp(phi))


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3): Exp(phi + d) ≈ Exp(phi) Exp(J_r(phi) d)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    a2 = x * x + y * y + z * z
    K = skew(phi)
    if a2 < 1e-8:
        # Series: I - K/2 + K^2/6 (error O(|phi|^3) < 1e-12).
        return np.eye(3) - 0.5 * K + (K @ K) / 6.0
    a = math.sqrt(a2)
    c1 = (1.0 - math.cos(a)) / a2
    c2 = (a - math.sin(a)) / (a2 * a)
    return np.eye(3) - c1 * K + c2 * (K @ K)
