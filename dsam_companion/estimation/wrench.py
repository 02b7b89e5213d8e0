"""External wrench estimate from filtered IMU and rotor-speed signals (thesis 4-1-1, eqs. 4-4, 4-5).

Frames and signals:

* ``specific_force_body_f`` -- the filtered accelerometer reading at the base CoG, in B. An
  accelerometer measures specific force f = R_IB^T (a_b - g_I), g_I = [0, 0, -g]: it does NOT see
  gravity as an acceleration. That is why 4-4 contains no gravity term: with the vehicle treated as
  one rigid body (arm quasi-static, the thesis's assumption) Newton gives
  m_total a_b = R_IB F_rotor,B + F_ext + m_total g_I, hence
  F_ext = R_IB (m_total f - F_rotor,B)                                        (4-4)
  with ``a_f`` of the thesis being this filtered specific force.
* ``rotor_force_body_f`` -- F_b,f, the rotor force in B computed from the filtered rotor speeds
  with the full 6x4 map (``G1[3:6] @ w_f**2``): the tilted rotors' body-y force is included, so it
  is not mistaken for an external force.
* The result F_ext is in the world frame (rotated with the current R_IB, as 4-4 prints it).

The moment estimate 4-5 is computed in B:
  M_ext = I_total w_dot_f + w_f x (I_total w_f) - tau_b,f                     (4-5)
with I_total = M22(q) (4-47). As printed it neglects the arm's static moment about the base CoG:
in a level hover with the arm out, the rotors hold the arm's weight and 4-5 reports that torque as
"external". Pass ``arm_coupling_body = M12^T (R_IB f)`` (the linear-acceleration coupling of 4-46
with gravity folded in: M12^T v_dot_b + g_2(q) = M12^T R_IB f, because M12^T = m_a [p_ba]x R_IB^T
and g_2 = -m_a [p_ba]x R_IB^T g_I) to remove it. The thesis uses neither in its controllers; the
schemes compute and log it.

The functions take numpy arrays or CasADi symbols (the scheme's compiled inner step evaluates
them every tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..model.operands import is_symbolic, operand


def rotor_force_body(G1: np.ndarray, omega_p_f_rad_s: np.ndarray) -> np.ndarray:
    """F_b,f (3,) in B: the force rows of the full rotor map G1 (6x4) at the filtered speeds."""
    w = np.asarray(omega_p_f_rad_s, dtype=float)
    return G1[3:6] @ (w * w)


def external_force_world(
    R_IB: np.ndarray,
    total_mass_kg: float,
    specific_force_body_f: np.ndarray,
    rotor_force_body_f: np.ndarray,
) -> np.ndarray:
    """Eq. 4-4: F_ext (world, N) = R_IB (m_total f_f - F_b,f); f_f is the filtered specific force."""
    return R_IB @ (total_mass_kg * operand(specific_force_body_f) - operand(rotor_force_body_f))


def external_moment_body(
    I_total_body: np.ndarray,
    omega_dot_body_f: np.ndarray,
    omega_body_f: np.ndarray,
    torque_body_f: np.ndarray,
    arm_coupling_body: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 4-5: M_ext (B, N m) = I w_dot_f + w_f x (I w_f) - tau_b,f (+ ``arm_coupling_body``)."""
    w = operand(omega_body_f)
    h = I_total_body @ w
    if is_symbolic(w):
        gyro = ca.cross(w, h)
    else:
        gyro = np.array([w[1] * h[2] - w[2] * h[1], w[2] * h[0] - w[0] * h[2], w[0] * h[1] - w[1] * h[0]])
    m = I_total_body @ operand(omega_dot_body_f) + gyro - operand(torque_body_f)
    if arm_coupling_body is not None:
        m = m + operand(arm_coupling_body)
    return m


@dataclass(frozen=True)
class WrenchEstimate:
    """F_ext in the world frame (N) and M_ext in B (N m), with the time they were computed."""

    t_s: float
    force_world_n: np.ndarray
    moment_body_nm: np.ndarray
