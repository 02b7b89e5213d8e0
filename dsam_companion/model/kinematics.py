"""DSAM kinematics in CasADi symbols (thesis 2-1, Appendix A-1).

All functions take CasADi expressions (SX/MX or numbers) for the coordinates and a
:class:`~dsam_companion.config.vehicle.VehicleParams` whose numbers become constants.

q = [p_b (world, m), q_b = q_IB ([w,x,y,z]), eta (rad)], v = [v_b (world), omega_b (body), eta_dot].
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config.vehicle import VehicleParams
from .so3 import quat_rate_matrix, quat_to_rot, rot_x, rot_y, skew

NQ = 9
NV = 8
E1 = ca.DM([1.0, 0.0, 0.0])
E2 = ca.DM([0.0, 1.0, 0.0])
E3 = ca.DM([0.0, 0.0, 1.0])


def split_q(q):
    return q[0:3], q[3:7], q[7:9]


def split_v(v):
    return v[0:3], v[3:6], v[6:8]


def dm(a: np.ndarray) -> ca.DM:
    return ca.DM(np.asarray(a, dtype=float))


def arm_rotation(eta):
    """R_BA(eta) = R_y(eta1) R_x(eta2) (eq. A-10)."""
    return rot_y(eta[0]) @ rot_x(eta[1])


def q_dot(q, v):
    """Eq. 2-3: q_dot = blkdiag(I3, 1/2 Lambda(q_b), I2) v."""
    _, qb, _ = split_q(q)
    vb, wb, etad = split_v(v)
    return ca.vertcat(vb, 0.5 * quat_rate_matrix(qb) @ wb, etad)


@dataclass
class Kinematics:
    """Every kinematic quantity the dynamics and the controllers need, as CasADi expressions."""

    R_IB: ca.SX
    R_BA: ca.SX
    p_ba_body: ca.SX  # base CoG -> arm CoG, in B
    p_be_body: ca.SX  # base CoG -> end effector, in B
    J_P_man: ca.SX  # 3x2: d(p_ba_body)/dt = J_P_man eta_dot
    J_R_man: ca.SX  # 3x2: arm angular velocity relative to B, in B
    J_P_man_ee: ca.SX  # 3x2: d(p_be_body)/dt = J_P_man_ee eta_dot
    J_P_A: ca.SX  # 3x8, world linear velocity of the arm CoG
    J_R_A: ca.SX  # 3x8, arm angular velocity expressed in B
    J_P_B: ca.SX  # 3x8
    J_R_B: ca.SX  # 3x8
    p_a_world: ca.SX
    p_e_world: ca.SX
    R_IE: ca.SX
    J_E: ca.SX  # 6x8: [world EE linear velocity; world arm angular velocity]


def kinematics(q, vehicle: VehicleParams) -> Kinematics:
    arm = vehicle.arm
    p_b, q_b, eta = split_q(q)
    R_IB = quat_to_rot(q_b)
    R_BA = arm_rotation(eta)
    p_br = dm(arm.p_br_body_m)
    r_ra = R_BA @ dm(arm.p_ra_arm_m)
    r_re = R_BA @ dm(arm.p_re_arm_m)
    p_ba = p_br + r_ra
    p_be = p_br + r_re
    # in closed form: d(R_BA r)/dt = [e2 x (R_BA r), R_BA (e1 x r)] eta_dot.
    J_P_man = ca.horzcat(ca.cross(E2, r_ra), R_BA @ ca.cross(E1, dm(arm.p_ra_arm_m)))
    J_P_man_ee = ca.horzcat(ca.cross(E2, r_re), R_BA @ ca.cross(E1, dm(arm.p_re_arm_m)))
    J_R_man = ca.horzcat(E2, R_BA @ E1)  # A-19 (erratum: "b s e_2" is e_2)
    Z32 = ca.DM.zeros(3, 2)
    Z33 = ca.DM.zeros(3, 3)
    I3 = ca.DM.eye(3)
    J_P_A = ca.horzcat(I3, -R_IB @ skew(p_ba), R_IB @ J_P_man)
    J_R_A = ca.horzcat(Z33, I3, J_R_man)
    J_P_B = ca.horzcat(I3, Z33, Z32)
    J_R_B = ca.horzcat(Z33, I3, Z32)
    J_P_E = ca.horzcat(I3, -R_IB @ skew(p_be), R_IB @ J_P_man_ee)
    J_R_E_world = R_IB @ J_R_A
    return Kinematics(
        R_IB=R_IB,
        R_BA=R_BA,
        p_ba_body=p_ba,
        p_be_body=p_be,
        J_P_man=J_P_man,
        J_R_man=J_R_man,
        J_P_man_ee=J_P_man_ee,
        J_P_A=J_P_A,
        J_R_A=J_R_A,
        J_P_B=J_P_B,
        J_R_B=J_R_B,
        p_a_world=p_b + R_IB @ p_ba,
        p_e_world=p_b + R_IB @ p_be,
        R_IE=R_IB @ R_BA,
        J_E=ca.vertcat(J_P_E, J_R_E_world),
    )


def ee_direction_world(q, vehicle: VehicleParams):
    """I e_x^E: the end-effector pointing direction (x axis of E) in the world (used in 4-26)."""
    k = kinematics(q, vehicle)
    return k.R_IE @ E1
