"""Operating-system scheduling for the real-time loops (Linux): one home for

- a thread's real-time policy and CPU set (``set_thread_policy``): ``sched_setscheduler(0, ...)``
  and ``sched_setaffinity(0, ...)`` act on the calling THREAD, not the whole process, which is
  what the companion needs: its control thread runs SCHED_FIFO pinned to one CPU, the NMPC's
  worker thread time-shared on the others (``time_sharing_thread``);
- a CPU to itself (``isolate_thread``: every other thread of the process moved off it) and a
  whole process on a CPU set (``pin_process``: the SITL, the loopback driver);
- the GIL hand-over interval of a paced loop (``short_gil_switch``);
- the CPUs' wake-up latency (``CpuWakeupLatency``: a PM QoS request).

Elsewhere the calls are missing and every request is reported as not applied.
"""

from __future__ import annotations

import os
import struct
import sys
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


GIL_SWITCH_INTERVAL_S = 2e-4
"""How long a thread holding the GIL keeps it once another thread asks (Python's default: 5 ms).
A loop paced to 1-2 ms that releases the GIL (a sleep, a socket call, a Zenoh put) must get it
back within a fraction of its period, whatever another thread (the log flusher) is doing."""


def short_gil_switch() -> None:
    """Process-wide: the GIL is handed over after ``GIL_SWITCH_INTERVAL_S`` (the companion's
    control loop, the SITL's emulator loop)."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)


HELPER_NICE = -10
"""The nice value of a helper thread started from a real-time thread (the NMPC's worker of the
companion's SCHED_FIFO control thread): still time-shared, so the control thread always preempts
it, but with a larger share than ordinary processes (the log flusher, a ground-station tool, a
second test worker): it is part of the control loop, whose plans go stale if it is starved."""


def time_sharing_thread(cpus: Iterable[int] | None = None, tid: int = 0) -> None:
    """Put a helper thread under SCHED_OTHER and, if given, on ``cpus``; silently best effort (a
    helper thread, never the control path). ``tid`` 0: the calling thread, which gets nice
    ``HELPER_NICE`` if it inherited a real-time policy; else the OS id of a thread the caller
    created (the compiled NMPC's worker), which gets it if the caller is real-time (where the
    process may raise it)."""
    try:
        realtime = os.sched_getscheduler(0) != os.SCHED_OTHER  # the caller's (or own) policy
        if os.sched_getscheduler(tid) != os.SCHED_OTHER:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        if realtime:
            os.setpriority(os.PRIO_PROCESS, tid or threading.get_native_id(), HELPER_NICE)  # that thread
    except (AttributeError, OSError):
        pass
    if cpus is not None:
        try:
            os.sched_setaffinity(tid, set(cpus))
        except (AttributeError, OSError, ValueError):
            pass


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def _pin_threads(cpus: set[int], skip: int | None = None) -> list[str]:
    """Every thread of this process but ``skip`` onto ``cpus``; what failed for the calling
    thread (another thread may have ended meanwhile: not a problem)."""
    me = threading.get_native_id()
    problems = []
    for tid in _threads() or [0]:
        if tid == skip:
            continue
        try:
            os.sched_setaffinity(tid, cpus)
        except (AttributeError, OSError, ValueError) as exc:
            if tid in (0, me):
                problems.append(f"not pinned to CPU {sorted(cpus)} ({exc})")
    return problems


def pin_process(cpus: Iterable[int]) -> list[str]:
    """Every thread of this process, now and later (a thread inherits its creator's CPU set),
    only on ``cpus``: the SITL and the loopback driver keep off the companion's control CPU,
    Zenoh's runtime threads included. Returns what could not be applied."""
    return _pin_threads(set(cpus))


def isolate_thread(cpus: Iterable[int]) -> list[str]:
    """The calling thread only on ``cpus`` and every other thread of this process off them (on
    the CPUs the process may use minus ``cpus``): the control thread gets its CPU to itself
    (no Zenoh runtime thread or log writer evicts its caches between ticks). Threads the others
    create later inherit their creators' sets; a thread the calling thread creates later
    inherits ``cpus`` unless it moves itself (the NMPC worker does). Returns what could not be
    applied."""
    cpus = set(cpus)
    rest = other_cpus(cpus)
    problems = set_thread_policy(0, cpus)
    if rest is not None:
        _pin_threads(rest, skip=threading.get_native_id())
    return problems


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


def check_cpu_latency_us(max_us):
    """``max_us`` if it is a wake-up latency one can ask for (an integer >= 0, in us), else
    ``ValueError``."""
    if isinstance(max_us, bool) or not isinstance(max_us, int) or max_us < 0:
        raise ValueError(f"the CPU wake-up latency must be an integer >= 0 us, got {max_us!r}")
    return max_us


class CpuWakeupLatency:
    """A PM QoS request (Linux ``/dev/cpu_dma_latency``): while it is held, no CPU enters an
    idle state that takes longer than ``max_us`` to wake from; 0 keeps idle CPUs polling. What
    cyclictest and tuned's latency-performance profile do for a real-time loop. Closing it (or
    the process ending, however it ends) withdraws the request.

    Why the companion wants it: a 500 Hz loop sleeps between frames, and every wake-up from a
    halted CPU waits for the processor to come back (measured on the 2-CPU development VM, whose
    halted virtual CPUs the host must reschedule: a 1 ms sleep overslept by p99 2.8 ms and up to
    14 ms, counted as steal time; holding 0, p99 0.19 ms)."""

    def __init__(self, max_us: int):
        self.max_us = check_cpu_latency_us(max_us)
        self._fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
        try:
            os.write(self._fd, struct.pack("i", max_us))
        except OSError:
            os.close(self._fd)
            raise

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> CpuWakeupLatency:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def hold_cpu_wakeup_latency(max_us: int | None) -> tuple[CpuWakeupLatency | None, list[str]]:
    """The request of ``max_us`` (None: none asked) and what could not be applied (not
    permitted, no such device: reported, not fatal)."""
    if max_us is None:
        return None, []
    try:
        return CpuWakeupLatency(max_us), []
    except OSError as exc:
        return None, [f"CPU wake-up latency not limited to {max_us} us ({CPU_LATENCY_DEVICE}: {exc})"]


def current_cpu_wakeup_latency_us() -> int | None:
    """The limit in force (the strictest request of any process), None where unknown."""
    try:
        with open(CPU_LATENCY_DEVICE, "rb") as f:
            return struct.unpack("i", f.read(4))[0]
    except (OSError, struct.error):
        return None


def other_cpus(cpus: Iterable[int]) -> set[int] | None:
    """The CPUs this process may use minus ``cpus``; None if that leaves none (or is unknown)."""
    try:
        allowed = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    rest = allowed - set(cpus)
    return rest or None
