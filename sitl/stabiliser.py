"""A minimal stabiliser that holds the plant for tests and benchmarks -- NOT a thesis controller.

It reads the plant's ground truth and inverts the plant's *own* reduced rotor map, so it has no
model of its own: PD on the base position (per world axis gains) plus an optional feed-forward
world force, a geometric tilt/yaw PD on the attitude, the plant's own gravity torque of the arm
as feed-forward. The rotors' body-y force and the arm dynamics are left to the feedback.
"""

from __future__ import annotations

import math

import numpy as np

from .plant import Plant


class HoldStabiliser:
    def __init__(
        self,
        plant: Plant,
        p_ref_world_m,
        yaw_ref_rad: float = 0.0,
        kp_per_s2=(4.0, 4.0, 6.0),
        kd_per_s=(3.0, 3.0, 4.0),
        k_att_per_s2: float = 150.0,
        k_rate_per_s: float = 25.0,
        force_ff_world_n=(0.0, 0.0, 0.0),
    ):
        self.plant = plant
        self.p_ref = np.array(p_ref_world_m, dtype=float)
        self.yaw = float(yaw_ref_rad)
        self.kp = np.array(kp_per_s2, dtype=float)
        self.kd = np.array(kd_per_s, dtype=float)
        self.k_att = float(k_att_per_s2)
        self.k_rate = float(k_rate_per_s)
        self.f_ff = np.array(force_ff_world_n, dtype=float)
        G = plant.rotor_wrench_map()
        self._Ginv = np.linalg.inv(np.vstack([G[0:3], G[5:6]]))
        self._m = plant.dyn.m
        self._g = plant.dyn.g
        self._J = plant.dyn.mass_matrix(plant.state.q)[3:6, 3:6]  # inertia seen by the base at start

    def command(self) -> np.ndarray:
        """Rotor speed command (4,) from the plant's current true state."""
        pl = self.plant
        q = np.array(pl._q)
        v = np.array(pl._v)
        R = np.array(_rot(q[3:7])).reshape(3, 3)
        F = (
            self._m * (np.array([0.0, 0.0, self._g]) + self.kp * (self.p_ref - q[0:3]) - self.kd * v[0:3])
            + self.f_ff
        )
        zd = F / np.linalg.norm(F)
        xc = np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])
        yd = np.cross(zd, xc)
        yd /= np.linalg.norm(yd)
        Rd = np.column_stack([np.cross(yd, zd), yd, zd])
        E = Rd.T @ R - R.T @ Rd
        e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        tau = self._J @ (-self.k_att * e_R - self.k_rate * v[3:6]) + pl.dyn.gravity(q)[3:6]
        thrust = float(F @ R[:, 2])
        w2 = self._Ginv @ np.r_[tau, thrust]
        return np.sqrt(np.clip(w2, 0.0, None))


def _rot(qv):
    w, x, y, z = qv
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
