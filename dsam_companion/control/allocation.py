"""Control allocation by Newton's method with the rotor spin-up term (thesis 4-4, eqs. 4-63 ... 4-70).

Asked: mu = [tau_b,des (B, N m); T_des (body-z thrust, N)] (4-64). Solved for the rotor speeds
w (rad/s) of

    F(w) = G~1 (w o w) + G~2 K_m^-1 (w - w_f,allo) - mu = 0                    (4-65 ... 4-67)
    J(w) = 2 G~1 diag(w) + G~2 K_m^-1                                          (4-68)
    w <- w - J^-1 F                                                            (4-69)

G~1 already contains the thrust/drag coefficients (erratum 6: no extra c_t). The printed
"K_m^-1 G~2" is written here in the dimensionally consistent order G~2 K_m^-1 (K_m^-1 acts on
rotor speeds, G~2 maps rotor accelerations to torques); with diagonal K_m^-1 and a 4x4 G~2 the
printed order would mix rotor and wrench indices. w_f,allo are the measured rotor speeds through
the f_allo low-pass; K_m = diag(motor time constants).

Start: w_0 = sqrt(max(G~1^-1 mu, 0)). Stop when |w_k+1 - w_k|_2 < tolerance (4-70, 1e-3 rad/s)
within ``max_iterations`` (10) steps; otherwise (or if a step is not finite) fall back to
w = sqrt(max(G~1^-1 mu, 0)) (the thesis's fallback).

Saturation policy (documented; the thesis does not define one):

1. Yaw gives way first. If the static solution G~1^-1 mu needs some w_i^2 outside
   [speed_min^2, speed_max^2], the yaw torque is scaled by the largest s in [0, 1] for which the
   static solution of [tau_x, tau_y, s tau_z, T] is inside the bounds (thrust, roll and pitch keep
   priority). If even s = 0 is outside, s = 0 and step 3 clips what remains.
2. Newton (or its fallback) solves the (possibly yaw-reduced) mu.
3. The speeds are clipped to [speed_min, speed_max]; every clipped rotor is flagged ``saturated``.

The result reports the speeds, iterations, convergence, whether the fallback was used, the
saturation flags, the yaw scale and the residual F(w) of the returned speeds against the ORIGINAL
mu (what the rotors are predicted to deliver minus what was asked).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv

from ..config.controller import AllocationParams
from ..config.vehicle import VehicleParams
from ..model.rotors import rotor_maps


@dataclass(frozen=True)
class AllocationResult:
    rotor_speeds_rad_s: np.ndarray  # (4,) within [speed_min, speed_max]
    iterations: int  # Newton steps taken
    converged: bool
    used_fallback: bool  # True: G~1^-1 speeds (Newton did not converge)
    saturated: np.ndarray  # (4,) bool: rotor clipped at a speed bound
    yaw_scale: float  # 1.0 = the full yaw torque was allocated
    residual: np.ndarray  # (4,) G~1 w^2 + G~2 K_m^-1 (w - w_f) - mu, for the returned w and the asked mu

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class NewtonAllocator:
    """Eqs. 4-63 ... 4-70 for one vehicle."""

    def __init__(
        self,
        G1_tilde: np.ndarray,
        G2_tilde: np.ndarray,
        time_constant_s: np.ndarray,
        speed_min_rad_s: float,
        speed_max_rad_s: float,
        tolerance_rad_s: float = 1e-3,
        max_iterations: int = 10,
    ):
        G1 = np.array(G1_tilde, dtype=float)
        G2 = np.array(G2_tilde, dtype=float)
        tc = np.array(time_constant_s, dtype=float)
        if G1.shape != (4, 4) or G2.shape != (4, 4):
            raise ValueError(f"G1_tilde and G2_tilde must be 4x4, got {G1.shape} and {G2.shape}")
        if tc.shape != (4,) or not np.all(tc > 0.0):
            raise ValueError(f"time_constant_s must be 4 positive values, got {tc}")
        if not 0.0 <= speed_min_rad_s < speed_max_rad_s:
            raise ValueError(f"need 0 <= speed_min < speed_max, got {speed_min_rad_s}, {speed_max_rad_s}")
        if not tolerance_rad_s > 0.0 or int(max_iterations) < 1:
            raise ValueError("tolerance_rad_s must be > 0 and max_iterations >= 1")
        if np.linalg.cond(G1) > 1e12:
            raise ValueError(
                "G1_tilde is singular: the rotor layout cannot produce independent torques and thrust"
            )
        self.G1 = G1
        self.G2 = G2
        self.G1_inv = np.linalg.inv(G1)
        self.P = G2 / tc  # G~2 K_m^-1 (column i scaled by 1 / k_m,i)
        self.speed_min = float(speed_min_rad_s)
        self.speed_max = float(speed_max_rad_s)
        self._w2_lo = self.speed_min**2
        self._w2_hi = self.speed_max**2
        self.tolerance = float(tolerance_rad_s)
        self.max_iterations = int(max_iterations)

    @classmethod
    def from_params(cls, vehicle: VehicleParams, params: AllocationParams) -> NewtonAllocator:
        maps = rotor_maps(vehicle)
        r = vehicle.rotors
        return cls(
            maps.G1_tilde,
            maps.G2_tilde,
            r.time_constant_s,
            r.speed_min_rad_s,
            r.speed_max_rad_s,
            params.tolerance_rad_s,
            params.max_iterations,
        )

    # ------------------------------------------------------------------------------------------
    def delivered(self, omega_rad_s: np.ndarray, omega_f_allo_rad_s: np.ndarray) -> np.ndarray:
        """[tau_b; T] the model predicts for speeds w: G~1 w^2 + G~2 K_m^-1 (w - w_f)."""
        w = np.asarray(omega_rad_s, dtype=float)
        return self.G1 @ (w * w) + self.P @ (w - np.asarray(omega_f_allo_rad_s, dtype=float))

    def _yaw_scale(self, mu: np.ndarray) -> tuple[float, np.ndarray]:
        """Largest s in [0, 1] keeping the static solution of the yaw-scaled mu inside the bounds."""
        w2 = self.G1_inv @ mu
        lo, hi = self._w2_lo, self._w2_hi
        w2l = w2.tolist()
        if lo <= min(w2l) and max(w2l) <= hi:
            return 1.0, w2
        c = self.G1_inv[:, 2] * mu[2]
        a = w2 - c  # static solution without yaw torque
        al = a.tolist()
        if min(al) < lo or max(al) > hi:
            return 0.0, a
        s = 1.0
        for ai, ci in zip(al, c.tolist(), strict=True):
            if ci > 0.0:
                s = min(s, (hi - ai) / ci)
            elif ci < 0.0:
                s = min(s, (lo - ai) / ci)
        s = max(0.0, s)
        return s, a + s * c

    def allocate(self, mu: np.ndarray, omega_f_allo_rad_s: np.ndarray) -> AllocationResult:
        mu_in = np.asarray(mu, dtype=float)
        w_f = np.asarray(omega_f_allo_rad_s, dtype=float)
        if mu_in.shape != (4,) or w_f.shape != (4,):
            raise ValueError(f"mu and omega_f_allo must have shape (4,), got {mu_in.shape} and {w_f.shape}")
        if not math.isfinite(float(mu_in @ mu_in) + float(w_f @ w_f)):
            raise ValueError(f"allocation inputs must be finite, got mu={mu_in}, omega_f={w_f}")
        s, w2_static = self._yaw_scale(mu_in)
        mu_a = mu_in if s == 1.0 else np.array([mu_in[0], mu_in[1], s * mu_in[2], mu_in[3]])
        w_init = np.sqrt(np.maximum(w2_static, 0.0))
        G1, P, tol2 = self.G1, self.P, self.tolerance * self.tolerance
        c = P @ w_f + mu_a  # F(w) = G~1 w^2 + P w - c
        w = w_init
        converged = False
        it = 0
        while it < self.max_iterations:
            F = G1 @ (w * w) + P @ w - c
            J = G1 * (2.0 * w) + P  # 2 G~1 diag(w) + G~2 K_m^-1
            step, info = dgesv(J, F)[2:4]  # LAPACK directly: ~1 us, np.linalg.solve ~5 us for 4x4
            if info != 0:  # singular Jacobian (e.g. rotors at 0 rad/s)
                break
            it += 1
            w = w - step
            n2 = float(step @ step)
            if not math.isfinite(n2):
                break
            if n2 < tol2:
                converged = True
                break
        if converged:
            w_check = w
        else:
            w = w_init
            # signed root: a negative w^2 (clipped to 0 above) counts as a saturation at the lower bound
            w_check = np.sign(w2_static) * np.sqrt(np.abs(w2_static))
        wl = w_check.tolist()
        lo, hi = self.speed_min, self.speed_max
        if min(wl) >= lo and max(wl) <= hi:
            w_out = w
            saturated = np.zeros(4, dtype=bool)
        else:
            w_out = np.minimum(np.maximum(w, lo), hi)
            saturated = (w_check < lo - 1e-9) | (w_check > hi + 1e-9)
        residual = G1 @ (w_out * w_out) + P @ (w_out - w_f) - mu_in
        return AllocationResult(
            rotor_speeds_rad_s=w_out,
            iterations=it,
            converged=converged,
            used_fallback=not converged,
            saturated=saturated,
            yaw_scale=s,
            residual=residual,
        )
