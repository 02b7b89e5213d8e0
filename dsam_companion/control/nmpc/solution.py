"""What one NMPC step returns (:class:`NmpcSolution`) and the status codes it carries."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATUS_NAMES = {
    -1: "call_failed",
    0: "success",
    1: "max_iterations",
    2: "min_step",
    3: "nan",
    4: "inconsistent_equality",
    99: "injected",
}
INJECTED_FAILURE_STATUS = 99  # NmpcFF.inject_failure: a failure put there on purpose (tests)


@dataclass
class NmpcSolution:
    """Result of one :meth:`NmpcFF.solve`.

    u0 (6,) input to apply now (= u_traj[0]); x_traj (N+1, 17) planned states (x_traj[0] is the
    measured x0; for a "shifted" fallback it is the old plan's state at this time); u_traj (N, 6)
    planned inputs; status: HPIPM status code (0 success, 1..4 see ``STATUS_NAMES``, -1 a
    non-finite result or a failed call); status_str: "success", an HPIPM failure name, "late"
    (solved, but after ``deadline_s``), "non_finite" or "call_failed"; ok: this step's own
    solution is used; solve_time_s: wall time of the whole ``solve`` call;
    iterations: interior-point iterations of the last QP; fallback_used: None, "shifted" or
    "hover"; cost: the Gauss–Newton objective at the linearisation point; max_gap: the largest
    multiple-shooting gap |x_{k+1} - f_d(x_k, u_k)| at the linearisation point.
    """

    u0: np.ndarray
    x_traj: np.ndarray
    u_traj: np.ndarray
    status: int
    status_str: str
    ok: bool
    solve_time_s: float
    iterations: int
    fallback_used: str | None = None
    cost: float = float("nan")
    max_gap: float = float("nan")


def finite_iterate(X: np.ndarray, U: np.ndarray, cost: float) -> bool:
    """Whether every number of an iterate and its cost is finite."""
    return bool(np.all(np.isfinite(X)) and np.all(np.isfinite(U)) and np.isfinite(cost))


def usable(out) -> bool:
    """Whether a call's ``(X, U, cost, max_gap, status, iters)`` is an iterate to go on from."""
    X, U, cost, _, status, _ = out
    return status == 0 and X is not None and finite_iterate(X, U, cost)
