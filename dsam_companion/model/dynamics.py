"""DSAM dynamics by the projected Newton–Euler method (thesis 2-2, Appendix A-2), in CasADi.

    M(q) v_dot + C(q, v) v + g(q) = tau + tau_ext                                  (2-11)

M follows 2-12. C(q, v) v follows 2-13 with erratum 1 (docs/thesis-deviations.md): the arm's
rotational Newton–Euler equation, written in the rotating base frame B, contains the transport
term B_I_a (B_omega_b x B_Omega_a) that the printed equation omits. Derivation: the arm's
angular momentum rate in the world, expressed in B, is
    I_a,B (Omega_a_dot + omega_b x Omega_a) + Omega_a x I_a,B Omega_a,
because d/dt(R_IB Omega_a) = R_IB (Omega_a_dot + omega_b x Omega_a). J_dot v terms are exact
CasADi directional derivatives of J(q) v along q_dot = E(q) v.

The generalized actuation (2-15) is tau = [R_IB F_B; tau_B; tau_eta]; an end-effector force F
(world) adds J_P,E^T F (4-10).
"""

from __future__ import annotations

import casadi as ca

from ..config.vehicle import VehicleParams
from .kinematics import Kinematics, dm, kinematics, q_dot, split_v


def _jdot_v(J_v, q, v):
    """d/dt (J(q) v) at constant v: (d(J v)/dq) q_dot."""
    return ca.jtimes(J_v, q, q_dot(q, v))


def mass_matrix(q, vehicle: VehicleParams, k: Kinematics | None = None):
    """M(q), 8x8 (2-12 / A-21)."""
    k = k or kinematics(q, vehicle)
    m_b, m_a = vehicle.base.mass_kg, vehicle.arm.mass_kg
    I_b = dm(vehicle.base.inertia_body_kgm2)
    I_a_B = k.R_BA @ dm(vehicle.arm.inertia_arm_kgm2) @ k.R_BA.T
    return (
        m_b * (k.J_P_B.T @ k.J_P_B)
        + k.J_R_B.T @ I_b @ k.J_R_B
        + m_a * (k.J_P_A.T @ k.J_P_A)
        + k.J_R_A.T @ I_a_B @ k.J_R_A
    )


def gravity(q, vehicle: VehicleParams, k: Kinematics | None = None):
    """g(q) (2-14, with m the body's own mass): minus the projected weights."""
    k = k or kinematics(q, vehicle)
    g_I = ca.DM([0.0, 0.0, -vehicle.gravity_mps2])
    return -(k.J_P_B.T @ (vehicle.base.mass_kg * g_I) + k.J_P_A.T @ (vehicle.arm.mass_kg * g_I))


def coriolis_times_v(q, v, vehicle: VehicleParams, k: Kinematics | None = None):
    """C(q, v) v (2-13 with the transport term of erratum 1)."""
    k = k or kinematics(q, vehicle)
    _, w_b, _ = split_v(v)
    I_b = dm(vehicle.base.inertia_body_kgm2)
    I_a_B = k.R_BA @ dm(vehicle.arm.inertia_arm_kgm2) @ k.R_BA.T
    m_a = vehicle.arm.mass_kg
    # base: J_P,B is constant; rotational: omega_b x I_b omega_b
    c_base = k.J_R_B.T @ ca.cross(w_b, I_b @ w_b)
    # arm translational
    c_arm_t = m_a * (k.J_P_A.T @ _jdot_v(k.J_P_A @ v, q, v))
    # arm rotational, in B
    Om_a = k.J_R_A @ v
    rate = I_a_B @ (_jdot_v(Om_a, q, v) + ca.cross(w_b, Om_a)) + ca.cross(Om_a, I_a_B @ Om_a)
    c_arm_r = k.J_R_A.T @ rate
    return c_base + c_arm_t + c_arm_r


def bias(q, v, vehicle: VehicleParams, k: Kinematics | None = None):
    """C(q, v) v + g(q)."""
    k = k or kinematics(q, vehicle)
    return coriolis_times_v(q, v, vehicle, k) + gravity(q, vehicle, k)


def generalized_actuation(
    q, force_body, torque_body, tau_eta, vehicle: VehicleParams, k: Kinematics | None = None
):
    """tau of 2-15 from a body force/torque (B frame, at the base CoG) and joint torques."""
    k = k or kinematics(q, vehicle)
    return ca.vertcat(k.R_IB @ force_body, torque_body, tau_eta)


def kinetic_energy(q, v, vehicle: VehicleParams):
    return 0.5 * ca.dot(v, mass_matrix(q, vehicle) @ v)


def potential_energy(q, vehicle: VehicleParams):
    k = kinematics(q, vehicle)
    g = vehicle.gravity_mps2
    return g * (vehicle.base.mass_kg * q[2] + vehicle.arm.mass_kg * k.p_a_world[2])
