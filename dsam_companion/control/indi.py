"""Incremental nonlinear dynamic inversion on the partitioned DSAM dynamics (thesis 4-2, 4-3-2).

The generalized dynamics (4-35), with v = [v_b (world), omega_b (B), eta_dot]::

    [T    ]   [M11   M12   M13] [v_b_dot    ]   [C1]
    [tau_b] = [M12^T M22   M23] [omega_b_dot] + [C2]
    [tau_e]   [M13^T M23^T M33] [eta_ddot   ]   [C3]

Blocks are slices of the model's 8x8 M(q): M11 = M[0:3,0:3], M12 = M[0:3,3:6], M13 = M[0:3,6:8],
M22 = M[3:6,3:6], M23 = M[3:6,6:8], M33 = M[6:8,6:8]. T is the world-frame force on the base.

Laws (every "f" quantity is filtered with the same filter as the others of its layer):

* whole-body attitude INDI (4-41, 4-43)::

      [tau_b; tau_eta] = [tau_b,f; tau_eta,f] + [[M22, M23], [M23^T, M33]] (nu - [w_dot_f; eta_ddot_f])
                         + [M12^T; M13^T] (v_dot_cmd - v_dot_f)

  i.e. rows 3:8 of M times the stacked acceleration increment. The joint torques are returned for
  inspection but not used: the servos are position controlled (the thesis neglects them), so
  tau_eta,f is taken as zero.
* decoupled attitude INDI (4-48): tau_b = tau_b,f + M22 (w_dot_cmd - w_dot_f).
* whole-body position INDI (4-50): T_cmd = T_f,outer + M[0:3, :] @ (a_mpc - a_f,outer).
* decoupled position INDI (4-54): T_cmd = T_f,outer + M11 (v_dot_mpc - v_dot_f,outer).

Virtual inputs come from numerical differentiation of the NMPC's optimal state sequence
(4-2-3, 4-3-2): the first interval of the plan, (x_1 - x_0) / step_s.

The laws take numpy arrays (and return numpy) or CasADi symbols (and return expressions): the
scheme's compiled inner step (:mod:`.inner`) builds its expression from these same functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config.vehicle import VehicleParams
from ..model import dynamics as dyn
from ..model.kinematics import NQ, kinematics
from ..model.operands import operand, vcat
from ..model.state import NX, X_ETA_DOT, X_OMEGA, X_POS, X_QUAT, X_VEL

# Short names of the NMPC state's rows (4-11; the layout is :mod:`dsam_companion.model.state`'s).
X_P, X_V, X_Q, X_W = X_POS, X_VEL, X_QUAT, X_OMEGA


class _Buffered:
    """A CasADi function of q (NQ,) with one dense output, evaluated through the zero-copy
    ``Function.buffer()`` interface: about 1-2 us per call (an ordinary ``Function`` call costs
    20-30 us of marshalling, too much for the 500 Hz loop)."""

    def __init__(self, function: ca.Function):
        if not function.sparsity_out(0).is_dense():
            raise RuntimeError(f"{function.name()}: output expression is not dense")
        self.function = function
        self._q = np.zeros(NQ)
        self._out = np.zeros(function.nnz_out(0))
        self._buf, self._eval = function.buffer()
        self._buf.set_arg(0, memoryview(self._q))
        self._buf.set_res(0, memoryview(self._out))

    def _evaluate(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (NQ,):
            raise ValueError(f"q must have shape ({NQ},), got {q.shape}")
        self._q[:] = q
        self._eval()
        return self._out


class MassMatrix(_Buffered):
    """M(q) (8x8) of the model as numpy, about 1-2 us per call.

    Built from :func:`dsam_companion.model.dynamics.mass_matrix`, the expression the model and the
    NMPC use.
    """

    def __init__(self, vehicle: VehicleParams):
        q = ca.SX.sym("q", NQ)
        super().__init__(ca.Function("indi_mass_matrix", [q], [dyn.mass_matrix(q, vehicle)], {"cse": True}))
        self.total_mass_kg = vehicle.total_mass_kg

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return self._evaluate(q).reshape(8, 8, order="F").copy()


class EndEffectorOffsetBody(_Buffered):
    """p_be (3,): base CoG -> end effector in the body frame (m) of the model's kinematics, as
    numpy; it depends on the joint angles only."""

    def __init__(self, vehicle: VehicleParams):
        q = ca.SX.sym("q", NQ)
        p_be = kinematics(q, vehicle).p_be_body
        super().__init__(ca.Function("indi_ee_offset_body", [q], [p_be], {"cse": True}))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return self._evaluate(q).copy()


@dataclass(frozen=True)
class VirtualInputs:
    """Accelerations of the NMPC plan's first interval (world v_b, body omega_b, joints)."""

    v_dot_world: np.ndarray  # (3,) m/s^2
    omega_dot_body: np.ndarray  # (3,) rad/s^2
    eta_ddot: np.ndarray  # (2,) rad/s^2

    @property
    def stacked(self) -> np.ndarray:
        """(8,) [v_dot; omega_dot; eta_ddot]: the generalized acceleration of the plan."""
        return np.concatenate([self.v_dot_world, self.omega_dot_body, self.eta_ddot])


def virtual_inputs_from_plan(x_traj: np.ndarray, step_s: float) -> VirtualInputs:
    """(x_1 - x_0) / step_s of the velocity rows of an NMPC state sequence (N+1, 17)."""
    x = np.asarray(x_traj, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] != NX:
        raise ValueError(f"x_traj must have shape (N+1 >= 2, {NX}), got {x.shape}")
    if not step_s > 0.0:
        raise ValueError(f"step_s must be > 0, got {step_s}")
    d = (x[1] - x[0]) / step_s
    return VirtualInputs(d[X_V].copy(), d[X_W].copy(), d[X_ETA_DOT].copy())


def arm_pd_acceleration(
    eta_r: np.ndarray,
    eta: np.ndarray,
    eta_dot: np.ndarray,
    kp_arm_per_s2: float,
    kd_arm_per_s: float,
    eta_dot_r: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 4-37: eta_ddot_cmd = k_p (eta_r - eta) + k_d (eta_dot_r - eta_dot); eta_dot_r = 0 by
    default, which is the NMPC's arm model 4-13."""
    e_dot = -operand(eta_dot) if eta_dot_r is None else operand(eta_dot_r) - operand(eta_dot)
    return kp_arm_per_s2 * (operand(eta_r) - operand(eta)) + kd_arm_per_s * e_dot


def filtered_rotor_wrench(G1_tilde: np.ndarray, omega_p_f_rad_s: np.ndarray) -> np.ndarray:
    """Eqs. 4-42 / 4-51: [tau_b,f (3); T_f (1)] = G~1 (w_f o w_f)."""
    w = np.asarray(omega_p_f_rad_s, dtype=float)
    return G1_tilde @ (w * w)


@dataclass(frozen=True)
class AttitudeIndiResult:
    torque_body_nm: np.ndarray  # (3,) tau_b
    joint_torque_nm: np.ndarray  # (2,) tau_eta (whole-body only; not applied: position-controlled servos)
    delta_lin: np.ndarray  # (5,) eq. 4-43 (zeros in the decoupled law)


def attitude_indi_whole_body(
    M: np.ndarray,
    torque_body_f: np.ndarray,
    omega_dot_cmd: np.ndarray,
    eta_ddot_cmd: np.ndarray,
    v_dot_cmd: np.ndarray,
    omega_dot_f: np.ndarray,
    eta_ddot_f: np.ndarray,
    v_dot_f: np.ndarray,
    joint_torque_f: np.ndarray | None = None,
) -> AttitudeIndiResult:
    """Eq. 4-41 with the linear-acceleration coupling delta_lin of 4-43.

    ``v_dot_cmd`` / ``v_dot_f`` are world-frame base accelerations; ``omega_dot_*`` in B.
    ``joint_torque_f`` defaults to zero (joint torques are neglected, as in the thesis).
    """
    d_lin = operand(v_dot_cmd) - operand(v_dot_f)
    d_ang = vcat(operand(omega_dot_cmd) - operand(omega_dot_f), operand(eta_ddot_cmd) - operand(eta_ddot_f))
    delta_lin = M[3:8, 0:3] @ d_lin
    incr = M[3:8, 3:8] @ d_ang + delta_lin
    tau_eta_f = 0.0 * incr[3:5] if joint_torque_f is None else operand(joint_torque_f)
    return AttitudeIndiResult(
        torque_body_nm=operand(torque_body_f) + incr[0:3],
        joint_torque_nm=tau_eta_f + incr[3:5],
        delta_lin=delta_lin,
    )


def attitude_indi_decoupled(
    M22: np.ndarray, torque_body_f: np.ndarray, omega_dot_cmd: np.ndarray, omega_dot_f: np.ndarray
) -> AttitudeIndiResult:
    """Eq. 4-48: tau_b = tau_b,f + M22 (w_dot_cmd - w_dot_f) (M22 = total inertia in B, 4-47)."""
    tau = operand(torque_body_f) + M22 @ (operand(omega_dot_cmd) - operand(omega_dot_f))
    return AttitudeIndiResult(torque_body_nm=tau, joint_torque_nm=np.zeros(2), delta_lin=np.zeros(5))


def position_indi_whole_body(
    M: np.ndarray,
    thrust_world_f: np.ndarray,
    v_dot_mpc: np.ndarray,
    omega_dot_mpc: np.ndarray,
    eta_ddot_mpc: np.ndarray,
    v_dot_f: np.ndarray,
    omega_dot_f: np.ndarray,
    eta_ddot_f: np.ndarray,
) -> np.ndarray:
    """Eq. 4-50: T_cmd (world, N) = T_f,outer + M11 dv + M12 dw + M13 d_eta (outer-layer filters)."""
    d = vcat(
        operand(v_dot_mpc) - operand(v_dot_f),
        operand(omega_dot_mpc) - operand(omega_dot_f),
        operand(eta_ddot_mpc) - operand(eta_ddot_f),
    )
    return operand(thrust_world_f) + M[0:3, :] @ d


def position_indi_decoupled(M11: np.ndarray, thrust_world_f: np.ndarray, v_dot_mpc: np.ndarray, v_dot_f):
    """Eq. 4-54: T_cmd (world, N) = T_f,outer + M11 (v_dot_mpc - v_dot_f,outer)."""
    return operand(thrust_world_f) + M11 @ (operand(v_dot_mpc) - operand(v_dot_f))
