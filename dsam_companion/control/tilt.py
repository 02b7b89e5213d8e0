"""Tilt-prioritised geometric attitude control of NMPC-FF-CINDI (thesis 4-3-3, eqs. 4-57 ... 4-62).

Desired attitude (4-57 ... 4-60): body z along the commanded thrust T_cmd (world), body x in the
plane spanned by z_d and the NMPC's predicted yaw axis x_c^r = R(q_b^r) e1 (q_b^r = the plan's
second state)::

    z_d = T_cmd / |T_cmd|,   y_d = (z_d x x_c^r) / |z_d x x_c^r|,   x_d = y_d x z_d

The printed 4-59 does not normalise y_d; it must be, or R_d is not a rotation when x_c^r is not
perpendicular to z_d. Degenerate cases (documented policy): |T_cmd| < ``min_thrust_n`` -> q_d is
the NMPC's q_b^r; z_d parallel to x_c^r -> the NMPC's y axis is used to complete the frame.

Attitude errors (eqs. 25-27 of [55] as printed in 4-3-3)::

    q_e = [w, x, y, z],  e_red = [w x - y z, w y + x z, 0] / sqrt(w^2 + z^2),
    e_yaw = [0, 0, z] / sqrt(w^2 + z^2)

**Quaternion order.** 4-3-3 prints q_e = q_d (x) q^-1. With this project's convention (Hamilton,
q = q_IB maps body to world) that product is the error rotation expressed in the WORLD frame,
whose reduced/yaw split is about world axes; an angular-acceleration command in B needs the
body-frame error q_e = q^-1 (x) q_d (= q_B,Bd). The split of 26/27 is exactly
q_e = q_red (x) q_yaw with q_red a rotation about an axis in the body x-y plane that turns the
current body z onto z_d -- true only for the body-frame error. We use q^-1 (x) q_d; the tests
show that the printed order turns the body the wrong way at a yawed, tilted state (the two
coincide when the base is level with zero yaw, which is why the difference is easy to miss).

Command (4-61)::

    w_dot_cmd = k_q,red e_red + k_q,yaw sgn(q_e,w) e_yaw + K_rate (w^r - w) [+ w_dot_mpc]

with w^r the plan's second-state body rate (used as printed, not rotated into B) and the NMPC
feed-forward included when ``AttitudeParams.use_mpc_feedforward``.

Arm correction (4-62, erratum 9: k_p,arm of the NMPC's arm model)::

    eta_1,r = eta_1,r,MPC - e2^T (w_dot_cmd - w_dot_mpc) / k_p,arm

so that the PD arm model's joint-1 acceleration cancels the extra body pitch acceleration the tilt
layer asks (the arm's pitch in the world keeps the NMPC's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config.controller import AttitudeParams


# ------------------------------------------------------------------------------------------------
# Small quaternion helpers in plain floats (hot path: a few microseconds each)
# ------------------------------------------------------------------------------------------------
def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a (x) b, [w, x, y, z]."""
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


def quat_conj(q) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_to_rot(q) -> np.ndarray:
    """R of a unit quaternion [w, x, y, z] (R_IB for q_IB)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _rot_to_quat9(m00, m01, m02, m10, m11, m12, m20, m21, m22) -> tuple[float, float, float, float]:
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix (Shepperd's method)."""
    return np.array(_rot_to_quat9(*(float(c) for c in np.asarray(R, dtype=float).reshape(9))))


def _desired_attitude_tuple(T, q_ref, min_thrust_n: float) -> tuple[float, float, float, float]:
    tx, ty, tz = float(T[0]), float(T[1]), float(T[2])
    nT = math.sqrt(tx * tx + ty * ty + tz * tz)
    w, x, y, z = float(q_ref[0]), float(q_ref[1]), float(q_ref[2]), float(q_ref[3])
    nq = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / nq, x / nq, y / nq, z / nq
    if not nT >= min_thrust_n:
        return (w, x, y, z)
    zx, zy, zz = tx / nT, ty / nT, tz / nT  # z_d (4-59)
    # x_c^r = R(q_r) e1 (4-58)
    cx, cy, cz = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
    yx, yy, yz = zy * cz - zz * cy, zz * cx - zx * cz, zx * cy - zy * cx  # z_d x x_c (4-59)
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ny < 1e-9:  # thrust along the predicted yaw axis: complete the frame with the NMPC's y axis
        bx, by, bz = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)  # R(q_r) e2
        xx, xy, xz = by * zz - bz * zy, bz * zx - bx * zz, bx * zy - by * zx
        nx = math.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx / nx, xy / nx, xz / nx
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    else:
        yx, yy, yz = yx / ny, yy / ny, yz / ny
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # y_d x z_d (4-60)
    return _rot_to_quat9(xx, yx, zx, xy, yy, zy, xz, yz, zz)  # R_d = [x_d y_d z_d]


def desired_attitude(
    T_cmd_world: np.ndarray, q_ref_wxyz: np.ndarray, min_thrust_n: float = 1e-6
) -> np.ndarray:
    """q_d (4,) from the commanded thrust (world) and the NMPC's predicted attitude q_b^r (4-57 ... 4-60)."""
    return np.array(_desired_attitude_tuple(T_cmd_world, q_ref_wxyz, min_thrust_n))


@dataclass(frozen=True)
class AttitudeError:
    q_e: np.ndarray  # (4,) body-frame error rotation q^-1 (x) q_d
    reduced: np.ndarray  # (3,) eq. 26
    yaw: np.ndarray  # (3,) eq. 27 (before the sgn of 4-61)


def _qe_tuple(q, qd) -> tuple[float, float, float, float]:
    """q^-1 (x) q_d in plain floats."""
    aw, ax, ay, az = float(q[0]), -float(q[1]), -float(q[2]), -float(q[3])
    bw, bx, by, bz = float(qd[0]), float(qd[1]), float(qd[2]), float(qd[3])
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _errors(w, x, y, z) -> tuple[float, float, float]:
    """(e_red,x, e_red,y, e_yaw,z) of eqs. 26, 27."""
    n = math.sqrt(w * w + z * z)
    if n < 1e-12:  # a 180 deg tilt about the horizontal axis [x, y, 0]: 26 is 0/0 there, take that axis
        return x, y, 0.0
    return (w * x - y * z) / n, (w * y + x * z) / n, z / n


def attitude_error(q_wxyz: np.ndarray, q_d_wxyz: np.ndarray) -> AttitudeError:
    """Reduced-attitude (tilt) and yaw errors of eqs. 25-27 with the body-frame q_e = q^-1 (x) q_d."""
    return attitude_error_from_qe(np.array(_qe_tuple(q_wxyz, q_d_wxyz)))


def attitude_error_from_qe(qe: np.ndarray) -> AttitudeError:
    rx, ry, yz = _errors(float(qe[0]), float(qe[1]), float(qe[2]), float(qe[3]))
    return AttitudeError(np.asarray(qe, dtype=float), np.array([rx, ry, 0.0]), np.array([0.0, 0.0, yz]))


@dataclass(frozen=True)
class TiltCommand:
    omega_dot_cmd_body: np.ndarray  # (3,) rad/s^2, eq. 4-61
    q_d: np.ndarray  # (4,) desired attitude
    error: AttitudeError


class TiltPrioritizedAttitude:
    """Eq. 4-61 with the gains of :class:`~dsam_companion.config.controller.AttitudeParams`."""

    def __init__(self, params: AttitudeParams, min_thrust_n: float = 1e-6):
        self.k_q_red = float(params.k_q_red)
        self.k_q_yaw = float(params.k_q_yaw)
        self.K_rate = np.asarray(params.K_rate, dtype=float).copy()
        self.use_mpc_feedforward = bool(params.use_mpc_feedforward)
        self.min_thrust_n = float(min_thrust_n)
        self._has_rate = bool(np.any(self.K_rate != 0.0))

    def command(
        self,
        q_wxyz: np.ndarray,
        omega_body: np.ndarray,
        T_cmd_world: np.ndarray,
        q_ref_wxyz: np.ndarray,
        omega_ref_body: np.ndarray,
        omega_dot_mpc_body: np.ndarray,
    ) -> TiltCommand:
        qd = _desired_attitude_tuple(T_cmd_world, q_ref_wxyz, self.min_thrust_n)
        qe = _qe_tuple(q_wxyz, qd)
        rx, ry, yz = _errors(*qe)
        ky = self.k_q_yaw if qe[0] >= 0.0 else -self.k_q_yaw
        kr = self.k_q_red
        cmd = np.array([kr * rx, kr * ry, ky * yz])
        if self._has_rate:
            cmd += self.K_rate * (np.asarray(omega_ref_body) - np.asarray(omega_body))
        if self.use_mpc_feedforward:
            cmd += np.asarray(omega_dot_mpc_body)
        err = AttitudeError(np.array(qe), np.array([rx, ry, 0.0]), np.array([0.0, 0.0, yz]))
        return TiltCommand(cmd, np.array(qd), err)


def eta1_correction(
    eta_r_mpc: np.ndarray,
    omega_dot_cmd_body: np.ndarray,
    omega_dot_mpc_body: np.ndarray,
    kp_arm_per_s2: float,
) -> np.ndarray:
    """Eq. 4-62: the NMPC joint references with joint 1 corrected for the tilt layer's extra pitch
    acceleration; joint 2 unchanged."""
    if not kp_arm_per_s2 > 0.0:
        raise ValueError(f"kp_arm_per_s2 must be > 0, got {kp_arm_per_s2}")
    out = np.array(eta_r_mpc, dtype=float)
    out[0] -= (float(omega_dot_cmd_body[1]) - float(omega_dot_mpc_body[1])) / kp_arm_per_s2
    return out


def tilt_offset_body(thrust_plan_world, thrust_cmd_world, R_plan: np.ndarray) -> np.ndarray:
    """The tilt the position INDI adds on top of the NMPC's plan, as a rotation vector in the
    plan's body frame (rad, no yaw part): the smallest rotation turning the direction of the plan's
    own rotor force ``thrust_plan_world`` onto the direction of ``T_cmd``, expressed in B_plan
    (phi_B = R_plan^T phi_world, so that R_cmd = R_plan exp([phi_B]x)). Zero when either force is
    (near) zero."""
    ax, ay, az = float(thrust_plan_world[0]), float(thrust_plan_world[1]), float(thrust_plan_world[2])
    bx, by, bz = float(thrust_cmd_world[0]), float(thrust_cmd_world[1]), float(thrust_cmd_world[2])
    na = math.sqrt(ax * ax + ay * ay + az * az)
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    if na < 1e-9 or nb < 1e-9:
        return np.zeros(3)
    ax, ay, az, bx, by, bz = ax / na, ay / na, az / na, bx / nb, by / nb, bz / nb
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx  # a x b = sin(angle) axis
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    c = ax * bx + ay * by + az * bz
    if s < 1e-12:
        return np.zeros(3)
    k = math.atan2(s, c) / s
    phi_w = np.array([cx * k, cy * k, cz * k])
    return np.asarray(R_plan).T @ phi_w


def quat_from_rotvec(phi) -> np.ndarray:
    """[w, x, y, z] of the rotation vector phi (rad)."""
    px, py, pz = float(phi[0]), float(phi[1]), float(phi[2])
    a = math.sqrt(px * px + py * py + pz * pz)
    if a < 1e-12:
        return np.array([1.0, 0.5 * px, 0.5 * py, 0.5 * pz]) / math.sqrt(1.0 + 0.25 * a * a)
    s = math.sin(0.5 * a) / a
    return np.array([math.cos(0.5 * a), px * s, py * s, pz * s])
