"""Operating-system scheduling of the calling thread (Linux): a real-time policy and a CPU set.

On Linux ``sched_setscheduler(0, ...)`` and ``sched_setaffinity(0, ...)`` act on the calling
THREAD, not the whole process, which is what the companion needs: its control thread runs
SCHED_FIFO pinned to one CPU, the NMPC's worker thread time-shared on the others. Elsewhere the
calls are missing and every request is reported as not applied.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable


def set_thread_policy(rt_priority: int = 0, cpus: Iterable[int] | None = None) -> list[str]:
    """SCHED_FIFO at ``rt_priority`` (> 0; 0 leaves the policy alone) and/or run only on ``cpus``
    (None leaves the affinity alone), for the calling thread. Returns what could not be applied,
    one line each (the caller reports it; a flight is not refused for it)."""
    problems = []
    if cpus is not None:
        cpus = set(cpus)
        try:
            os.sched_setaffinity(0, cpus)
        except (AttributeError, OSError, ValueError) as exc:
            problems.append(f"not pinned to CPU {sorted(cpus)} ({exc})")
    if rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        except (AttributeError, OSError) as exc:
            problems.append(f"no real-time priority ({exc}); running SCHED_OTHER")
    return problems


HELPER_NICE = -10
"""The nice value of a helper thread started from a real-time thread (the NMPC's worker of the
companion's SCHED_FIFO control thread): still time-shared, so the control thread always preempts
it, but with a larger share than ordinary processes (the log flusher, a ground-station tool, a
second test worker): it is part of the control loop, whose plans go stale if it is starved."""


def time_sharing_thread(cpus: Iterable[int] | None = None) -> None:
    """Put the calling thread under SCHED_OTHER (whatever policy it inherited) and, if given, on
    ``cpus``; silently best effort (a helper thread, never the control path). A thread that
    inherited a real-time policy gets nice ``HELPER_NICE`` (where the process may raise it)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), HELPER_NICE)  # this thread
    except (AttributeError, OSError):
        pass
    if cpus is not None:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (AttributeError, OSError, ValueError):
            pass


def other_cpus(cpus: Iterable[int]) -> set[int] | None:
    """The CPUs this process may use minus ``cpus``; None if that leaves none (or is unknown)."""
    try:
        allowed = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    rest = allowed - set(cpus)
    return rest or None
