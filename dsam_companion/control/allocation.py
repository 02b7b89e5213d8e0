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
within ``max_iterations`` (10) steps; otherwise (or if a step is not finite, or the Jacobian is
singular) fall back to w = sqrt(max(G~1^-1 mu, 0)) (the thesis's fallback).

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

Implementation: the whole allocation (yaw scale, every Newton step, fallback, clipping) is one
CasADi expression, :meth:`NewtonAllocator.expression`. The ``max_iterations`` steps are unrolled; a
step after convergence (or after a non-finite one) leaves w unchanged, so the result is the loop's.
:meth:`NewtonAllocator.allocate` evaluates it compiled (:class:`~dsam_companion.codegen.FastFunction`); the
scheme's inner step (:mod:`.inner`) embeds the same expression.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..codegen import FastFunction
from ..config.controller import AllocationParams
from ..config.vehicle import VehicleParams
from ..model.rotors import rotor_maps

SATURATION_TOLERANCE_RAD_S = 1e-9  # a speed this far outside a bound counts as saturated


@dataclass(slots=True)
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


@dataclass(frozen=True)
class AllocationExpression:
    """The allocation as CasADi expressions of (mu, w_f): every field of :class:`AllocationResult`
    (booleans as 0/1); ``packed`` stacks them in the order of :meth:`NewtonAllocator.unpack`."""

    rotor_speeds_rad_s: ca.SX
    iterations: ca.SX
    converged: ca.SX
    saturated: ca.SX
    yaw_scale: ca.SX
    residual: ca.SX

    @property
    def packed(self) -> ca.SX:
        return ca.vertcat(
            self.rotor_speeds_rad_s,
            self.iterations,
            self.converged,
            self.saturated,
            self.yaw_scale,
            self.residual,
        )


PACKED_SIZE = 4 + 1 + 1 + 4 + 1 + 4


def solve_pivoted(A: ca.SX, b: ca.SX) -> tuple[ca.SX, ca.SX]:
    """x = A^-1 b for a small dense symbolic A by Gaussian elimination with partial pivoting (what
    LAPACK's dgesv does), and a flag that is 1 where a pivot is exactly zero (dgesv's info > 0:
    the step is not taken). CasADi's own symbolic ``solve`` does not pivot and loses accuracy
    (or returns NaN) on Jacobians that pivoting solves."""
    n = A.shape[0]
    rows = [[A[i, j] for j in range(n)] + [b[i]] for i in range(n)]
    singular = ca.SX(0.0)
    for k in range(n):
        for i in range(k + 1, n):  # bring the largest |a_ik| (i >= k) to row k
            swap = ca.fabs(rows[i][k]) > ca.fabs(rows[k][k])
            rk, ri = rows[k], rows[i]
            rows[k] = [ca.if_else(swap, x, y) for x, y in zip(ri, rk, strict=True)]
            rows[i] = [ca.if_else(swap, y, x) for x, y in zip(ri, rk, strict=True)]
        pivot = rows[k][k]
        singular = ca.logic_or(singular, pivot == 0.0)
        for i in range(k + 1, n):
            f = rows[i][k] / pivot
            rows[i] = [rows[i][j] - f * rows[k][j] if j > k else ca.SX(0.0) for j in range(n + 1)]
    x = [None] * n
    for k in reversed(range(n)):
        acc = rows[k][n]
        for j in range(k + 1, n):
            acc = acc - rows[k][j] * x[j]
        x[k] = acc / rows[k][k]
    return ca.vertcat(*x), singular


def _all(conds) -> ca.SX:
    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_and(out, c)
    return out


def _any(conds) -> ca.SX:
    out = conds[0]
    for c in conds[1:]:
        out = ca.logic_or(out, c)
    return out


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
        self.tolerance = float(tolerance_rad_s)
        self.max_iterations = int(max_iterations)
        mu = ca.SX.sym("mu", 4)
        w_f = ca.SX.sym("omega_f_allo", 4)
        self.function = ca.Function(
            "newton_allocation",
            [mu, w_f],
            [self.expression(mu, w_f).packed],
            ["mu", "omega_f_allo"],
            ["packed"],
        )
        self._fast = FastFunction(self.function)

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

    def _yaw_scale(self, mu: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Largest s in [0, 1] keeping the static solution of the yaw-scaled mu inside the bounds,
        and that static solution (w^2)."""
        lo, hi = self.speed_min**2, self.speed_max**2
        w2 = ca.mtimes(ca.DM(self.G1_inv), mu)
        c = ca.DM(self.G1_inv[:, 2]) * mu[2]
        a = w2 - c  # static solution without yaw torque
        inside = _all([ca.logic_and(lo <= w2[i], w2[i] <= hi) for i in range(4)])
        a_outside = _any([ca.logic_or(a[i] < lo, a[i] > hi) for i in range(4)])
        s = ca.SX(1.0)
        for i in range(4):
            s_i = ca.if_else(c[i] > 0.0, (hi - a[i]) / c[i], ca.if_else(c[i] < 0.0, (lo - a[i]) / c[i], 1.0))
            s = ca.fmin(s, s_i)
        s = ca.if_else(inside, 1.0, ca.if_else(a_outside, 0.0, ca.fmax(0.0, s)))
        return s, ca.if_else(inside, w2, a + s * c)

    def expression(self, mu: ca.SX, omega_f_allo: ca.SX) -> AllocationExpression:
        """The allocation of ``mu`` (4,) given the f_allo-filtered speeds (4,), as CasADi
        expressions (module doc)."""
        G1, P = ca.DM(self.G1), ca.DM(self.P)
        lo, hi = self.speed_min, self.speed_max
        s, w2_static = self._yaw_scale(mu)
        mu_a = ca.vertcat(mu[0], mu[1], s * mu[2], mu[3])
        w_init = ca.sqrt(ca.fmax(w2_static, 0.0))
        c = ca.mtimes(P, omega_f_allo) + mu_a  # F(w) = G~1 w^2 + P w - c
        tol2 = self.tolerance * self.tolerance
        w = w_init
        active = ca.SX(1.0)  # still iterating
        converged = ca.SX(0.0)
        iterations = ca.SX(0.0)
        for _ in range(self.max_iterations):
            F = ca.mtimes(G1, w * w) + ca.mtimes(P, w) - c
            J = G1 * ca.repmat(2.0 * w.T, 4, 1) + P  # 2 G~1 diag(w) + G~2 K_m^-1
            step, singular = solve_pivoted(J, F)
            active = ca.logic_and(active, ca.logic_not(singular))  # dgesv's info > 0: stop here
            n2 = ca.dot(step, step)
            finite = n2 < math.inf  # False for inf and NaN
            small = ca.logic_and(finite, n2 < tol2)
            w = ca.if_else(active, w - step, w)
            iterations = iterations + active
            converged = ca.logic_or(converged, ca.logic_and(active, small))
            active = ca.logic_and(active, ca.logic_and(finite, ca.logic_not(small)))
        # signed root: a negative w^2 (clipped to 0 above) counts as a saturation at the lower bound
        w_check = ca.if_else(converged, w, ca.sign(w2_static) * ca.sqrt(ca.fabs(w2_static)))
        w = ca.if_else(converged, w, w_init)
        w_out = ca.fmin(ca.fmax(w, lo), hi)
        tol = SATURATION_TOLERANCE_RAD_S
        saturated = ca.vertcat(*[ca.logic_or(w_check[i] < lo - tol, w_check[i] > hi + tol) for i in range(4)])
        residual = ca.mtimes(G1, w_out * w_out) + ca.mtimes(P, w_out - omega_f_allo) - mu
        return AllocationExpression(w_out, iterations, converged, saturated, s, residual)

    @staticmethod
    def unpack(packed: np.ndarray) -> AllocationResult:
        """An :class:`AllocationResult` of the values of :attr:`AllocationExpression.packed`."""
        p = packed
        converged = bool(p[5] > 0.5)
        return AllocationResult(
            rotor_speeds_rad_s=p[0:4].copy(),
            iterations=int(round(p[4])),
            converged=converged,
            used_fallback=not converged,
            saturated=p[6:10] > 0.5,
            yaw_scale=float(p[10]),
            residual=p[11:15].copy(),
        )

    def allocate(self, mu: np.ndarray, omega_f_allo_rad_s: np.ndarray) -> AllocationResult:
        mu_in = np.asarray(mu, dtype=float)
        w_f = np.asarray(omega_f_allo_rad_s, dtype=float)
        if mu_in.shape != (4,) or w_f.shape != (4,):
            raise ValueError(f"mu and omega_f_allo must have shape (4,), got {mu_in.shape} and {w_f.shape}")
        if not math.isfinite(float(mu_in @ mu_in) + float(w_f @ w_f)):
            raise ValueError(f"allocation inputs must be finite, got mu={mu_in}, omega_f={w_f}")
        fast = self._fast
        fast.inputs[0][:] = mu_in
        fast.inputs[1][:] = w_f
        fast()
        return self.unpack(fast.outputs[0])
