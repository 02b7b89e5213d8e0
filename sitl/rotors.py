"""Rotors of the plant: first-order motor dynamics and the full body wrench of each rotor.

Rotor i (thesis 2-3/2-4, with the conventions of ``config/vehicle.py``): thrust axis in B
a_i = R_x(theta_i) e3 = [0, sin theta_i, cos theta_i] at hub position p_i;
thrust T_i = b_i w_i^2 a_i (its body-y part included), moment r_i x T_i about the base CoG,
drag reaction n_i d_i w_i^2 a_i and spin-up reaction n_i I_p,i w_dot_i a_i, and (optional)
the rotors' gyroscopic torque -omega x h with h = -sum n_i I_p,i w_i a_i (n_i = +1 means the
reaction torque points along +a_i, so the propeller spins about -n_i a_i).

Motor: w_dot = (w_cmd - w) / tau_i with w_cmd clipped to [speed_min, speed_max]; integrated
exactly over a step (exponential), so the mean spin-up rate over the step is (w+ - w) / h.
"""

from __future__ import annotations

import math

import numpy as np

from dsam_companion.config.vehicle import VehicleParams


class RotorSet:
    def __init__(self, vehicle: VehicleParams):
        r = vehicle.rotors
        self.vehicle = vehicle
        th = np.deg2rad(np.asarray(r.tilt_deg, dtype=float))
        self.axes = [(0.0, float(math.sin(t)), float(math.cos(t))) for t in th]
        self.pos = [tuple(float(x) for x in p) for p in r.position_body_m]
        self.b = [float(x) for x in r.thrust_coeff_n_per_rad2_s2]
        self.d = [float(x) for x in r.drag_coeff_nm_per_rad2_s2]
        self.n = [float(x) for x in r.spin_dir]
        self.Ip = [float(x) for x in r.inertia_kgm2]
        self.tau = [float(x) for x in r.time_constant_s]
        self.w_min = float(r.speed_min_rad_s)
        self.w_max = float(r.speed_max_rad_s)
        # per rotor: force per w^2 (3), torque per w^2 (3) = p x (b a) + n d a, spin-up per w_dot (3)
        self._Fk = []
        self._Tk = []
        self._Sk = []
        for i in range(4):
            ax, ay, az = self.axes[i]
            bi = self.b[i]
            fx, fy, fz = bi * ax, bi * ay, bi * az
            px, py, pz = self.pos[i]
            nd = self.n[i] * self.d[i]
            self._Fk.append((fx, fy, fz))
            self._Tk.append(
                (py * fz - pz * fy + nd * ax, pz * fx - px * fz + nd * ay, px * fy - py * fx + nd * az)
            )
            nI = self.n[i] * self.Ip[i]
            self._Sk.append((nI * ax, nI * ay, nI * az))
        self._decay_h = None
        self._decay = [0.0] * 4

    # ------------------------------------------------------------------------------------------
    def clip_command(self, w_cmd) -> list[float]:
        lo, hi = self.w_min, self.w_max
        out = []
        for x in w_cmd:
            x = float(x)
            if not math.isfinite(x):
                raise ValueError(f"rotor speed command must be finite, got {x}")
            out.append(lo if x < lo else hi if x > hi else x)
        return out

    def advance(self, w: list[float], w_cmd: list[float], h: float) -> list[float]:
        """Exact first-order response over h (w_cmd already clipped)."""
        if self._decay_h != h:
            self._decay = [math.exp(-h / t) for t in self.tau]
            self._decay_h = h
        k0, k1, k2, k3 = self._decay
        c0, c1, c2, c3 = w_cmd
        return [c0 + (w[0] - c0) * k0, c1 + (w[1] - c1) * k1, c2 + (w[2] - c2) * k2, c3 + (w[3] - c3) * k3]

    def wrench(self, w, w_dot, omega_body, gyroscopic: bool = True) -> tuple:
        """(force B (3), torque B (3)) for rotor speeds w, spin-up rates w_dot and body rate."""
        w0, w1, w2, w3 = w
        d0, d1, d2, d3 = w_dot
        q0 = w0 * w0
        q1 = w1 * w1
        q2 = w2 * w2
        q3 = w3 * w3
        F0, F1, F2, F3 = self._Fk
        T0, T1, T2, T3 = self._Tk
        S0, S1, S2, S3 = self._Sk
        Fx = F0[0] * q0 + F1[0] * q1 + F2[0] * q2 + F3[0] * q3
        Fy = F0[1] * q0 + F1[1] * q1 + F2[1] * q2 + F3[1] * q3
        Fz = F0[2] * q0 + F1[2] * q1 + F2[2] * q2 + F3[2] * q3
        Tx = (
            T0[0] * q0
            + T1[0] * q1
            + T2[0] * q2
            + T3[0] * q3
            + S0[0] * d0
            + S1[0] * d1
            + S2[0] * d2
            + S3[0] * d3
        )
        Ty = (
            T0[1] * q0
            + T1[1] * q1
            + T2[1] * q2
            + T3[1] * q3
            + S0[1] * d0
            + S1[1] * d1
            + S2[1] * d2
            + S3[1] * d3
        )
        Tz = (
            T0[2] * q0
            + T1[2] * q1
            + T2[2] * q2
            + T3[2] * q3
            + S0[2] * d0
            + S1[2] * d1
            + S2[2] * d2
            + S3[2] * d3
        )
        if gyroscopic:
            # -omega x h_rotors with h_rotors = -sum n_i I_p w_i a_i  ->  omega x sum n_i I_p w_i a_i
            hx = S0[0] * w0 + S1[0] * w1 + S2[0] * w2 + S3[0] * w3
            hy = S0[1] * w0 + S1[1] * w1 + S2[1] * w2 + S3[1] * w3
            hz = S0[2] * w0 + S1[2] * w1 + S2[2] * w2 + S3[2] * w3
            ox, oy, oz = omega_body
            Tx += oy * hz - oz * hy
            Ty += oz * hx - ox * hz
            Tz += ox * hy - oy * hx
        return (Fx, Fy, Fz), (Tx, Ty, Tz)

    # ------------------------------------------------------------------------------------------
    def wrench_map(self) -> np.ndarray:
        """6x4 map from w^2 to [torque B; force B] (the plant's own G1 incl. moment arms and body y)."""
        G = np.zeros((6, 4))
        for i in range(4):
            G[0:3, i] = self._Tk[i]
            G[3:6, i] = self._Fk[i]
        return G

    def spin_up_map(self) -> np.ndarray:
        """6x4 map from w_dot to [torque B; force B] (G2)."""
        G = np.zeros((6, 4))
        for i in range(4):
            G[0:3, i] = self._Sk[i]
        return G
