"""Rotor wrench maps of the tilted-rotor DSAM (thesis 2-3, 2-4: eqs. 2-16 ... 2-29).

Rotor i's thrust axis in B is a_i = R_x(theta_i) e3 (2-18). Thrust b_i w_i^2 acts along a_i at the
hub position r_i; the drag reaction torque on the base is n_i d_i w_i^2 a_i (2-19) and the spin-up
reaction n_i I_p,i w_i_dot a_i (2-25). Wrench rows are ordered [torque_B (3); force_B (3)] as in
2-20. Unlike the printed 2-21, the torque rows include the thrust moment arms r_i x (b_i a_i); the
thesis gives no rotor positions and its G1 omits them.

G2 carries the spin direction n_i like 2-26; the printed reduced G~2 (2-28) drops n_i, which is a
typo (the reaction torque of a spinning-up rotor changes sign with its spin direction).
Eqs. 4-67/4-68: G~1 already contains the thrust and drag coefficients (no extra c_t; erratum 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config.vehicle import VehicleParams


def thrust_axes_body(vehicle: VehicleParams) -> np.ndarray:
    """(4, 3) unit thrust axes a_i = R_x(theta_i) e3 = [0, sin theta_i, cos theta_i] in B."""
    th = vehicle.rotors.tilt_rad
    return np.stack([np.zeros(4), np.sin(th), np.cos(th)], axis=1)


@dataclass(frozen=True)
class RotorMaps:
    """G1 (6x4), G2 (6x4) and the reduced G1_tilde (4x4), G2_tilde (4x4) of one vehicle."""

    G1: np.ndarray
    G2: np.ndarray
    G1_tilde: np.ndarray
    G2_tilde: np.ndarray

    def body_wrench(self, omega_rad_s: np.ndarray, omega_dot_rad_s2: np.ndarray | None = None):
        """(torque_body_nm (3,), force_body_n (3,)) from rotor speeds and accelerations (2-27)."""
        w = np.asarray(omega_rad_s, dtype=float)
        wrench = self.G1 @ (w * w)
        if omega_dot_rad_s2 is not None:
            wrench = wrench + self.G2 @ np.asarray(omega_dot_rad_s2, dtype=float)
        return wrench[:3], wrench[3:]

    def reduced_wrench(
        self, omega_rad_s: np.ndarray, omega_dot_rad_s2: np.ndarray | None = None
    ) -> np.ndarray:
        """[torque_body (3); thrust along body z] of 2-29."""
        w = np.asarray(omega_rad_s, dtype=float)
        mu = self.G1_tilde @ (w * w)
        if omega_dot_rad_s2 is not None:
            mu = mu + self.G2_tilde @ np.asarray(omega_dot_rad_s2, dtype=float)
        return mu

    def speeds_squared_for(self, torque_body_nm: np.ndarray, thrust_z_n: float) -> np.ndarray:
        """w o w = G~1^-1 [torque; thrust] (2-23), unclipped (may be negative if infeasible)."""
        return np.linalg.solve(self.G1_tilde, np.r_[np.asarray(torque_body_nm, dtype=float), thrust_z_n])


def rotor_maps(vehicle: VehicleParams) -> RotorMaps:
    r = vehicle.rotors
    a = thrust_axes_body(vehicle)
    n = r.spin_dir
    G1 = np.zeros((6, 4))
    G2 = np.zeros((6, 4))
    for i in range(4):
        thrust = r.thrust_coeff_n_per_rad2_s2[i] * a[i]
        G1[:3, i] = np.cross(r.position_body_m[i], thrust) + n[i] * r.drag_coeff_nm_per_rad2_s2[i] * a[i]
        G1[3:, i] = thrust
        G2[:3, i] = n[i] * r.inertia_kgm2[i] * a[i]
    G1_tilde = np.vstack([G1[:3], G1[5:6]])
    G2_tilde = np.vstack([G2[:3], np.zeros((1, 4))])
    for m in (G1, G2, G1_tilde, G2_tilde):
        m.setflags(write=False)
    return RotorMaps(G1, G2, G1_tilde, G2_tilde)
