"""The control loop's real-time accounting and hygiene: :class:`TickTiming` (tick latency,
deadline misses, where the CPU goes) and :class:`LoopCollector` (Python's cyclic garbage
collector run between ticks, never inside one).
"""

from __future__ import annotations

import gc
import math
from dataclasses import dataclass, field

from .stats import LatencyHistogram


class LoopCollector:
    """Python's cyclic garbage collector run by the control loop at the end of an iteration, when
    the tick's command is out, instead of automatically at whatever allocation crosses a
    threshold (that can be inside ``core.tick``, before the command). Measured in process, an
    8 s flight: 269 automatic young collections of ~0.15 ms (up to 1.2 ms), 24 of the middle
    generation of ~1.5 ms (up to 8 ms) and 3 full ones of 27-55 ms, each landing in whichever tick
    allocated the object that crossed the threshold.

    Between :meth:`start` and :meth:`stop`: the start-up heap is frozen out of the collector,
    automatic collection is off, and :meth:`step` collects the young generation once ``gen0`` objects are pending (Python's
    default threshold), the middle one after ``gen1`` young collections; the oldest generation
    (what survived two collections since the freeze) only while not flying. :meth:`stop`
    restores automatic collection."""

    def __init__(self, gen0: int = 700, gen1: int = 10, gen2: int = 10):
        self.gen0, self.gen1, self.gen2 = gen0, gen1, gen2
        self.collections = [0, 0, 0]
        self._was_enabled = True

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        self._was_enabled = gc.isenabled()
        gc.disable()

    def stop(self) -> None:
        if self._was_enabled:
            gc.enable()

    def step(self, flying: bool) -> None:
        c0, c1, c2 = gc.get_count()
        if c2 >= self.gen2 and not flying:
            gen = 2
        elif c1 >= self.gen1:
            gen = 1
        elif c0 >= self.gen0:
            gen = 0
        else:
            return
        gc.collect(gen)
        self.collections[gen] += 1


@dataclass
class TickTiming:
    """Tick latency (frame arrived -> rotor command written) and deadline misses; a frame that
    was skipped because a newer one was already waiting counts as a miss too. Fixed-size: the
    latencies and the NMPC call times go into histograms (:class:`~.stats.LatencyHistogram`),
    so a service left running all day keeps the same memory."""

    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    misses: int = 0
    skipped: int = 0
    frames_before_loop: int = 0  # real time: queued while the process started (not misses)
    # in flight: the control thread's CPU time and the frames it handled (ticked or skipped)
    flight_cpu_s: float = 0.0
    flight_frames: int = 0
    nmpc_wall: LatencyHistogram = field(default_factory=LatencyHistogram)
    nmpc_cpu: LatencyHistogram = field(default_factory=LatencyHistogram)

    def add(self, dt_s: float, deadline_s: float) -> bool:
        """Count one tick; True if it missed its deadline."""
        self.latency.add(dt_s)
        missed = dt_s > deadline_s
        if missed:
            self.misses += 1
        return missed

    def add_nmpc_call(self, wall_s: float, cpu_s: float) -> None:
        if math.isfinite(wall_s) and math.isfinite(cpu_s):
            self.nmpc_wall.add(wall_s)
            self.nmpc_cpu.add(cpu_s)

    def summary(self, deadlines: bool = True) -> dict[str, float]:
        """``deadlines=False`` (lockstep: simulated time, no wall-clock deadline): the latency
        figures without the miss counts."""
        h = self.latency
        if h.count == 0:
            return {"ticks": 0}
        out = {
            "ticks": int(h.count),
            "latency_median_ms": h.quantile(0.5) * 1e3,
            "latency_p99_ms": h.quantile(0.99) * 1e3,
            "latency_max_ms": h.max_s * 1e3,
        }
        if deadlines:
            out["deadline_misses"] = int(self.misses)
            out["deadline_miss_fraction"] = float(self.misses / (h.count + self.skipped))
        out["skipped_frames"] = int(self.skipped)
        out["frames_before_loop"] = int(self.frames_before_loop)
        return {**out, **self._cpu_summary()}

    def _cpu_summary(self) -> dict[str, float]:
        """Where the CPU goes: the control thread's CPU time per frame in flight (against the
        2 ms period), the NMPC's compiled call, wall and CPU (more wall than CPU: its thread
        waited for a processor)."""
        out = {}
        if self.flight_frames:
            out["control_cpu_per_frame_ms"] = self.flight_cpu_s / self.flight_frames * 1e3
        if self.nmpc_wall.count:
            out["nmpc_call_wall_median_ms"] = self.nmpc_wall.quantile(0.5) * 1e3
            out["nmpc_call_wall_p99_ms"] = self.nmpc_wall.quantile(0.99) * 1e3
            out["nmpc_call_cpu_median_ms"] = self.nmpc_cpu.quantile(0.5) * 1e3
        return out
