"""The outcome of one NMPC step: its own solution, or a fallback when it failed.

A step fails if HPIPM reports a status other than success, if any number of the new iterate is
not finite, or if it took longer than the deadline. A failure is answered by the last good plan
shifted forward by the time elapsed since it was computed (``"shifted"``), for up to
``max_shifted_fallbacks`` consecutive failures, then by a hover command for the measured joint
angles held where the failure began, at rest (``"hover"``), until a step succeeds again. A
valid iterate, even a late one, is the next warm start; after a hover fallback for a failed
iterate the next step starts afresh.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...model.state import X_ETA, X_ETA_DOT, X_OMEGA, X_VEL
from .solution import INJECTED_FAILURE_STATUS, STATUS_NAMES, NmpcSolution, finite_iterate
from .warm_start import WarmStart, state_at


class Outcome:
    """The failure history of an N-stage NMPC and the solution each step returns.

    ``warm`` is the solver's warm start (updated here); ``hover_input(eta)`` the hover command
    of the hover fallback."""

    def __init__(
        self, N: int, step_s: float, warm: WarmStart, hover_input: Callable[[np.ndarray], np.ndarray]
    ):
        self.N, self.step_s = N, step_s
        self.warm = warm
        self.hover_input = hover_input
        self.reset()

    def reset(self) -> None:
        """Forget the failure history."""
        self.hold_x = None  # the hover fallback's state, while steps fail
        self.last_good: NmpcSolution | None = None
        self.since_good_s = 0.0
        self.fails = 0

    def conclude(
        self,
        x0: np.ndarray,
        shift: float,
        out,
        elapsed_s: float,
        *,
        inject_failure: bool,
        deadline_s: float,
        max_shifted_fallbacks: int,
    ) -> NmpcSolution:
        """The solution (or fallback) of a step from ``x0``, ``shift`` s after the previous one,
        whose last call returned ``out`` = (X, U, cost, max_gap, status, iters) after
        ``elapsed_s`` of work; updates the warm start and the failure history."""
        X, U, cost, gap, status, iters = out
        if inject_failure:
            status = INJECTED_FAILURE_STATUS
        finite = X is not None and finite_iterate(X, U, cost)
        qp_ok = status == 0 and finite
        late = elapsed_s > deadline_s
        if qp_ok:  # a valid iterate, even if late, is the next warm start
            self.warm.accept(X, U, x0)
        else:  # keep the last valid iterate, remember it is older now
            self.warm.age(shift)
        if qp_ok and not late:
            self.fails = 0
            self.since_good_s = 0.0
            self.hold_x = None
            sol = NmpcSolution(
                u0=U[0].copy(),
                x_traj=np.vstack([x0, X]),
                u_traj=U,
                status=status,
                status_str=STATUS_NAMES.get(status, f"hpipm_{status}"),
                ok=True,
                solve_time_s=elapsed_s,
                iterations=iters,
                cost=cost,
                max_gap=gap,
            )
            self.last_good = sol
            return sol
        return self._fallback(x0, shift, qp_ok, status, iters, cost, gap, elapsed_s, max_shifted_fallbacks)

    def _fallback(self, x0, shift, qp_ok, status, iters, cost, gap, elapsed_s, max_shifted) -> NmpcSolution:
        if qp_ok:
            reason = "late"
        elif status == 0:
            reason, status = "non_finite", -1
        else:
            reason = STATUS_NAMES.get(status, f"hpipm_{status}")
        self.fails += 1
        self.since_good_s += shift
        lg = self.last_good
        if lg is not None and self.fails <= max_shifted:
            stages = self.since_good_s / self.step_s
            Xs, _ = self.warm.shift(lg.x_traj[1:], lg.u_traj, lg.x_traj[0], stages)
            # inputs as the last good plan holds them (zero-order hold over its stages) at the
            # times of the new stages; the first is the one to apply now
            held = np.minimum(np.floor(np.arange(self.N) + stages + 1e-9).astype(int), self.N - 1)
            Us = lg.u_traj[held]
            return NmpcSolution(
                u0=Us[0].copy(),
                x_traj=np.vstack([state_at(lg.x_traj, self.N, stages), Xs]),
                u_traj=Us,
                status=status,
                status_str=reason,
                ok=False,
                solve_time_s=elapsed_s,
                iterations=iters,
                fallback_used="shifted",
                cost=cost,
                max_gap=gap,
            )
        return self._hover(x0, qp_ok, status, reason, iters, cost, gap, elapsed_s)

    def _hover(self, x0, qp_ok, status, reason, iters, cost, gap, elapsed_s) -> NmpcSolution:
        u_h = self.hover_input(x0[X_ETA])
        if not qp_ok:  # too old to be a useful warm start: restart from x0 once a step works
            self.warm.forget()
        if self.hold_x is None:  # hold where the failure began, at rest: a reference that followed
            # the vehicle (x0 at every step) let it sink or drift without the inner loops noticing
            self.hold_x = np.array(x0, dtype=float)
            self.hold_x[X_VEL] = 0.0
            self.hold_x[X_OMEGA] = 0.0
            self.hold_x[X_ETA_DOT] = 0.0
        return NmpcSolution(
            u0=u_h.copy(),
            x_traj=np.tile(self.hold_x, (self.N + 1, 1)),
            u_traj=np.tile(u_h, (self.N, 1)),
            status=status,
            status_str=reason,
            ok=False,
            solve_time_s=elapsed_s,
            iterations=iters,
            fallback_used="hover",
            cost=cost,
            max_gap=gap,
        )
