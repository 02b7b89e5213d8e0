"""Two inputs of the core's failsafes that need memory: the share of real-time ticks that
missed their deadline over a sliding window (:class:`DeadlineWindow`, the sustained
deadline-miss failsafe) and the NMPC's plans (:class:`PlanMonitor`: how long the plans have
been failing in a row, the NMPC-failure failsafe; fallbacks reported, the solver's times kept).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

from .statemachine import Severity

NMPC_CALLS_KEPT = 1024  # PlanMonitor.calls_s: the newest plans' call times


class DeadlineWindow:
    """Ticks and deadline misses over the last ``window_s``: a ring of 16 time buckets with
    running sums (O(1) per record). The fraction is 0 until records span the whole window."""

    N = 16

    def __init__(self, window_s: float):
        self.width = window_s / self.N
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self.ticks = [0] * self.N
        self.misses = [0] * self.N
        self.n_ticks = self.n_misses = 0
        self.bucket: int | None = None
        self.t_first = math.nan

    def record(self, t_s: float, missed: bool) -> float:
        b = math.floor(t_s / self.width)
        if self.bucket is None or b < self.bucket:  # first record, or the clock went back
            self.reset()
            self.bucket = b
            self.t_first = t_s
        elif b > self.bucket:
            for k in range(self.bucket + 1, min(b, self.bucket + self.N) + 1):
                i = k % self.N
                self.n_ticks -= self.ticks[i]
                self.n_misses -= self.misses[i]
                self.ticks[i] = self.misses[i] = 0
            self.bucket = b
        i = b % self.N
        self.ticks[i] += 1
        self.n_ticks += 1
        if missed:
            self.misses[i] += 1
            self.n_misses += 1
        return self.fraction(t_s)

    def fraction(self, t_s: float) -> float:
        if self.bucket is None or not t_s - self.t_first >= self.window_s or self.n_ticks == 0:
            return 0.0
        return self.n_misses / self.n_ticks


class PlanMonitor:
    """Every new NMPC plan of the scheme (``check`` after each tick and deferred solve): the
    solver's wall time of the newest (``last_solve_s``), each plan's compiled-call wall and CPU
    time (``calls_s``, the newest ``NMPC_CALLS_KEPT``; the runtime takes them out), and the
    fallbacks: ``failing_s`` since the first of the plans failing in a row, and the fallbacks
    reported through ``report(t_s, severity, text)`` as one event a second at most per cause
    (the plan's fallback and status, e.g. "shifted (late)"; a cause not reported in the last
    second at once): a failing solver makes ~100 fallback plans a second, each a STATUSTEXT
    otherwise, and a solver that fails while a loaded machine's late plans are being reported
    is said at once, not a second later."""

    def __init__(self, report: Callable[[float, Severity, str], None]):
        self.report = report
        self._solves_seen = 0
        self.last_solve_s = math.nan
        self.calls_s: collections.deque[tuple[float, float]] = collections.deque(maxlen=NMPC_CALLS_KEPT)
        self.restart()

    def restart(self) -> None:
        """Forget the failing run and the fallbacks not reported yet (an FC reboot)."""
        self._bad_since: float | None = None  # first of the NMPC plans failing in a row
        self._fallbacks = 0  # fallback plans not reported yet
        self._fallback_text = ""
        self._next_report_s = -math.inf
        self._reported_s: dict[str, float] = {}  # each cause's last report

    def check(self, t_s: float, scheme) -> None:
        """Take a new plan of ``scheme`` (solved in the tick or after the command), if any."""
        n = scheme.n_nmpc_solves
        if n == self._solves_seen:
            return
        self._solves_seen = n
        plan = scheme.plan
        self.last_solve_s = float(getattr(plan, "solve_time_s", math.nan))
        nmpc = scheme.nmpc  # its compiled call: wall and CPU time (the worker's, started)
        self.calls_s.append(
            (
                getattr(nmpc, "last_compiled_call_s", math.nan),
                getattr(nmpc, "last_compiled_call_cpu_s", math.nan),
            )
        )
        if bool(getattr(plan, "ok", False)):
            if self._bad_since is not None:
                self._bad_since = None
                self._report(t_s, force=True)
            return
        if self._bad_since is None:
            self._bad_since = t_s
        self._fallbacks += 1
        cause = f"{getattr(plan, 'fallback_used', None)} ({getattr(plan, 'status_str', getattr(plan, 'status', None))})"
        new_cause = t_s >= self._reported_s.get(cause, -math.inf) + 1.0
        self._fallback_text = cause
        self._report(t_s, force=new_cause, ended=False)

    def failing_s(self, t_s: float) -> float:
        return 0.0 if self._bad_since is None else max(t_s - self._bad_since, 0.0)

    def _report(self, t_s: float, force: bool = False, ended: bool = True) -> None:
        if not self._fallbacks or (t_s < self._next_report_s and not force):
            return
        n, self._fallbacks = self._fallbacks, 0
        more = f", {n} fallback plans since the last report" if n > 1 else ""
        good = "; plans good again" if force and ended else ""
        self.report(t_s, Severity.WARNING, f"NMPC fallback: {self._fallback_text}{more}{good}")
        self._next_report_s = t_s + 1.0
        self._reported_s[self._fallback_text] = t_s
