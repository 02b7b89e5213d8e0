"""Contact model of the controller (thesis 4-1-1): penetration, contact indicator, the force in
the dynamics (4-9, 4-10) and the force of the cost (4-6).

Conventions (docs/thesis-deviations.md): e_n points out of the surface, towards the vehicle (a vertical wall
at y = 0.95 has e_n = [0, -1, 0]); d_pen = (p_c - p_e)^T e_n is positive behind the surface.
All functions accept CasADi symbols or numbers (numbers give CasADi DM/float results; wrap with
``float()`` / ``np.asarray``).
"""

from __future__ import annotations

import casadi as ca


def penetration_depth(p_c_world, p_e_world, e_n_world):
    """d_pen = (p_c - p_e)^T e_n (4-1), in m; positive when the end effector is behind the surface."""
    return ca.dot(p_c_world - p_e_world, e_n_world)


def contact_indicator(d_pen_ref_m, transition_width_m: float):
    """i_c of 4-8 from the reference penetration depth: 0 below -w/2, 1 above w/2, a raised-cosine
    blend between (C1-smooth)."""
    w = transition_width_m
    blend = 0.5 * (1.0 - ca.cos(ca.pi * (d_pen_ref_m + 0.5 * w) / w))
    return ca.if_else(d_pen_ref_m <= -0.5 * w, 0.0, ca.if_else(d_pen_ref_m >= 0.5 * w, 1.0, blend))


def force_in_dynamics(indicator, f_ref_world):
    """F_c,dyn = i_c F_c^r (4-9): the reference contact force (on the vehicle, world frame)."""
    return indicator * f_ref_world


def force_in_cost(indicator, f_est_world, e_n_world, d_pen_m, k_p_contact_n_per_m: float):
    """F_c,cost = max(0, i_c F_hat^T e_n + k_p,contact d_pen) e_n (4-6), world frame."""
    magnitude = ca.fmax(0.0, indicator * ca.dot(f_est_world, e_n_world) + k_p_contact_n_per_m * d_pen_m)
    return magnitude * e_n_world


def ee_force_generalized(J_E, f_world):
    """J_E^T [F; 0]: the generalized force of a pure force F (world) at the end effector (4-10)."""
    return J_E[0:3, :].T @ f_world
