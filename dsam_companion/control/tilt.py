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

The laws are written once as CasADi expressions (``*_expr`` and
:meth:`TiltPrioritizedAttitude.expression`, valid for SX symbols): the scheme's compiled inner
step (:mod:`.inner`) embeds them, and the numeric functions here (``desired_attitude``,
``attitude_error``, ``TiltPrioritizedAttitude.command``, ``tilt_offset_body``) evaluate the same
expressions (for tests and analysis; they are not on the hot path). Degenerate cases are
``if_else`` selections whose other branches stay finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config.controller import AttitudeParams
from ..model import so3
from ..model.operands import is_symbolic

# The plain-float quaternion helpers of this module's API are the shared ones of model/so3.py.
quat_mul = so3.quat_mul_np
quat_conj = so3.quat_conj_np
quat_to_rot = so3.quat_to_rot_np
quat_from_rotvec = so3.quat_exp_np
rot_to_quat = so3.rot_to_quat_np

_TINY = 1e-300  # a divisor floor for branches that are not taken


# ------------------------------------------------------------------------------------------------
# The laws as CasADi expressions
# ------------------------------------------------------------------------------------------------
def _norm(v):
    return ca.sqrt(ca.dot(v, v))


def desired_attitude_expr(T_cmd_world, q_ref_wxyz, min_thrust_n: float = 1e-6):
    """q_d (4-57 ... 4-60) of the commanded thrust (world) and the NMPC's q_b^r."""
    nT = _norm(T_cmd_world)
    q_r = q_ref_wxyz / _norm(q_ref_wxyz)
    R_r = so3.quat_to_rot(q_r)
    z = T_cmd_world / ca.fmax(nT, _TINY)  # z_d (4-59)
    y = ca.cross(z, R_r[:, 0])  # z_d x x_c^r (4-59), x_c^r = R(q_r) e1 (4-58)
    ny = _norm(y)
    # thrust along the predicted yaw axis: complete the frame with the NMPC's y axis
    x_alt = ca.cross(R_r[:, 1], z)
    x_alt = x_alt / ca.fmax(_norm(x_alt), _TINY)
    y = ca.if_else(ny < 1e-9, ca.cross(z, x_alt), y / ca.fmax(ny, _TINY))
    x = ca.cross(y, z)  # y_d x z_d (4-60)
    q_d = so3.rot_to_quat(ca.horzcat(x, y, z))  # R_d = [x_d y_d z_d]
    return ca.if_else(nT >= min_thrust_n, q_d, q_r)


def attitude_error_expr(q_wxyz, q_d_wxyz):
    """(q_e, e_red (3), e_yaw (3)) of eqs. 25-27 with the body-frame q_e = q^-1 (x) q_d."""
    qe = so3.quat_mul(so3.quat_conj(q_wxyz), q_d_wxyz)
    rx, ry, yz = _errors_expr(qe)
    return qe, ca.vertcat(rx, ry, 0.0), ca.vertcat(0.0, 0.0, yz)


def _errors_expr(qe):
    """(e_red,x, e_red,y, e_yaw,z) of eqs. 26, 27."""
    w, x, y, z = qe[0], qe[1], qe[2], qe[3]
    n = ca.sqrt(w * w + z * z)
    flip = n < 1e-12  # a 180 deg tilt about the horizontal axis [x, y, 0]: 26 is 0/0, take that axis
    d = ca.fmax(n, _TINY)
    return (
        ca.if_else(flip, x, (w * x - y * z) / d),
        ca.if_else(flip, y, (w * y + x * z) / d),
        ca.if_else(flip, 0.0, z / d),
    )


def tilt_offset_body_expr(thrust_plan_world, thrust_cmd_world, R_plan):
    """The rotation vector (B_plan, rad) of :func:`tilt_offset_body`."""
    na, nb = _norm(thrust_plan_world), _norm(thrust_cmd_world)
    a = thrust_plan_world / ca.fmax(na, _TINY)
    b = thrust_cmd_world / ca.fmax(nb, _TINY)
    c = ca.cross(a, b)  # sin(angle) axis
    s = _norm(c)
    k = ca.atan2(s, ca.dot(a, b)) / ca.fmax(s, _TINY)
    zero = ca.logic_or(ca.logic_or(na < 1e-9, nb < 1e-9), s < 1e-12)
    return ca.if_else(zero, ca.DM.zeros(3), ca.mtimes(R_plan.T, c * k))


def eta1_correction(eta_r_mpc, omega_dot_cmd_body, omega_dot_mpc_body, kp_arm_per_s2: float):
    """Eq. 4-62: the NMPC joint references with joint 1 corrected for the tilt layer's extra pitch
    acceleration; joint 2 unchanged (numpy in, numpy out; CasADi in, CasADi out)."""
    if not kp_arm_per_s2 > 0.0:
        raise ValueError(f"kp_arm_per_s2 must be > 0, got {kp_arm_per_s2}")
    d = (omega_dot_cmd_body[1] - omega_dot_mpc_body[1]) / kp_arm_per_s2
    if is_symbolic(eta_r_mpc):
        return ca.vertcat(eta_r_mpc[0] - d, eta_r_mpc[1])
    out = np.array(eta_r_mpc, dtype=float)
    out[0] -= float(d)
    return out


# ------------------------------------------------------------------------------------------------
# Numeric API (evaluates the expressions above)
# ------------------------------------------------------------------------------------------------
def _num(x) -> np.ndarray:
    return np.asarray(ca.DM(x), dtype=float).ravel()


def _function(name: str, build, *shapes) -> ca.Function:
    f = _FUNCTIONS.get(name)
    if f is None:
        args = [ca.SX.sym(f"a{i}", *shp) for i, shp in enumerate(shapes)]
        f = _FUNCTIONS[name] = ca.Function(name, args, list(build(*args)))
    return f


_FUNCTIONS: dict[str, ca.Function] = {}


def desired_attitude(
    T_cmd_world: np.ndarray, q_ref_wxyz: np.ndarray, min_thrust_n: float = 1e-6
) -> np.ndarray:
    """q_d (4,) from the commanded thrust (world) and the NMPC's predicted attitude q_b^r (4-57 ... 4-60)."""
    f = _function(
        "tilt_desired_attitude", lambda T, q, m: [desired_attitude_expr(T, q, m)], (3, 1), (4, 1), (1, 1)
    )
    return _num(f(np.asarray(T_cmd_world, float), np.asarray(q_ref_wxyz, float), float(min_thrust_n)))


@dataclass(frozen=True)
class AttitudeError:
    q_e: np.ndarray  # (4,) body-frame error rotation q^-1 (x) q_d
    reduced: np.ndarray  # (3,) eq. 26
    yaw: np.ndarray  # (3,) eq. 27 (before the sgn of 4-61)


def attitude_error(q_wxyz: np.ndarray, q_d_wxyz: np.ndarray) -> AttitudeError:
    """Reduced-attitude (tilt) and yaw errors of eqs. 25-27 with the body-frame q_e = q^-1 (x) q_d."""
    f = _function("tilt_attitude_error", attitude_error_expr, (4, 1), (4, 1))
    qe, red, yaw = (_num(o) for o in f(np.asarray(q_wxyz, float), np.asarray(q_d_wxyz, float)))
    return AttitudeError(qe, red, yaw)


def attitude_error_from_qe(qe: np.ndarray) -> AttitudeError:
    f = _function("tilt_errors", lambda q: [ca.vertcat(*_errors_expr(q))], (4, 1))
    rx, ry, yz = _num(f(np.asarray(qe, float)))
    return AttitudeError(np.asarray(qe, dtype=float), np.array([rx, ry, 0.0]), np.array([0.0, 0.0, yz]))


def tilt_offset_body(thrust_plan_world, thrust_cmd_world, R_plan: np.ndarray) -> np.ndarray:
    """The tilt the position INDI adds on top of the NMPC's plan, as a rotation vector in the
    plan's body frame (rad, no yaw part): the smallest rotation turning the direction of the plan's
    own rotor force ``thrust_plan_world`` onto the direction of ``T_cmd``, expressed in B_plan
    (phi_B = R_plan^T phi_world, so that R_cmd = R_plan exp([phi_B]x)). Zero when either force is
    (near) zero."""
    f = _function(
        "tilt_offset_body", lambda a, b, R: [tilt_offset_body_expr(a, b, R)], (3, 1), (3, 1), (3, 3)
    )
    return _num(
        f(
            np.asarray(thrust_plan_world, float),
            np.asarray(thrust_cmd_world, float),
            np.asarray(R_plan, float),
        )
    )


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
        self._function: ca.Function | None = None

    def expression(self, q_wxyz, omega_body, T_cmd_world, q_ref_wxyz, omega_ref_body, omega_dot_mpc_body):
        """(w_dot_cmd (3), q_d (4), q_e (4), e_red (3), e_yaw (3)) of 4-61 as CasADi expressions."""
        q_d = desired_attitude_expr(T_cmd_world, q_ref_wxyz, self.min_thrust_n)
        qe, red, yaw = attitude_error_expr(q_wxyz, q_d)
        k_yaw = ca.if_else(qe[0] >= 0.0, self.k_q_yaw, -self.k_q_yaw)
        cmd = ca.vertcat(self.k_q_red * red[0], self.k_q_red * red[1], k_yaw * yaw[2])
        if np.any(self.K_rate != 0.0):
            cmd = cmd + ca.DM(self.K_rate) * (omega_ref_body - omega_body)
        if self.use_mpc_feedforward:
            cmd = cmd + omega_dot_mpc_body
        return cmd, q_d, qe, red, yaw

    def command(
        self,
        q_wxyz: np.ndarray,
        omega_body: np.ndarray,
        T_cmd_world: np.ndarray,
        q_ref_wxyz: np.ndarray,
        omega_ref_body: np.ndarray,
        omega_dot_mpc_body: np.ndarray,
    ) -> TiltCommand:
        if self._function is None:
            args = [
                ca.SX.sym(n, k) for n, k in (("q", 4), ("w", 3), ("T", 3), ("q_r", 4), ("w_r", 3), ("wd", 3))
            ]
            self._function = ca.Function("tilt_command", args, list(self.expression(*args)))
        ins = (q_wxyz, omega_body, T_cmd_world, q_ref_wxyz, omega_ref_body, omega_dot_mpc_body)
        cmd, q_d, qe, red, yaw = (_num(o) for o in self._function(*(np.asarray(a, float) for a in ins)))
        return TiltCommand(cmd, q_d, AttitudeError(qe, red, yaw))
