"""The flight controller's sample clock as the companion trusts it.

Every DSAM_SENSOR frame carries ``sample_time_us``: the FC's microsecond clock, ``uint32``, wrapping
every 71.6 min. The control core needs a time that only moves forward; a frame can carry anything.
:class:`FcClockGuard` sits between the two and decides, per frame:

``tick``
    the time advances by more than 0 and by no more than the wall time since the last accepted
    frame plus ``max_jump_s`` (a stalled link resumes with a gap; the IMU-loss failsafe judges the
    gap, not this guard). The frame is ticked on its unwrapped time.
``repeat``
    the same ``sample_time_us`` as the last accepted frame: a lockstep SITL re-sending a frame it
    got no acknowledgement for. The runtime answers it again without ticking.
``reject``
    the time goes backwards, jumps further than allowed (a replayed old frame, ``sample_time_us = 0``
    from a spoofer, one far in the future) or is otherwise implausible: counted
    (``rejected_backwards`` / ``rejected_jump``) and dropped, never ticked.
``reset``
    the rejected frames have formed a consistent timeline of their own for ``confirm_frames``
    frames in a row with no accepted frame in between: the FC rebooted (its clock restarted) or
    jumped for good. The guard re-anchors on the new timeline and the runtime handles it as a
    link fault (``CompanionCore.fc_link_fault``). A single spoofed frame, or spoofed frames mixed
    with the genuine stream, never re-anchor it.

The unwrapped time the core sees stays monotonic across a reset: the new timeline continues
from the last accepted time plus one frame period (``t_core = offset + t_fc``), so nothing down
the line ever sees time go back. Commands still echo the raw ``sample_time_us`` of their frame.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

UINT32_WRAP = 1 << 32
_HALF = UINT32_WRAP // 2


class Verdict(enum.Enum):
    TICK = "tick"
    REPEAT = "repeat"
    REJECT = "reject"
    RESET = "reset"


@dataclass
class FcClockCounters:
    accepted: int = 0
    repeats: int = 0
    rejected_backwards: int = 0
    rejected_jump: int = 0
    resets: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_backwards + self.rejected_jump


class FcClockGuard:
    """Per-frame verdicts on the FC's sample clock (see the module doc).

    ``frame_period_s``: the nominal frame period (2 ms at 500 Hz); ``max_jump_s``: the largest
    forward step beyond the wall time elapsed since the last accepted frame; ``confirm_frames``:
    consecutive frames of one new timeline needed to accept a reset.
    """

    def __init__(self, frame_period_s: float = 0.002, max_jump_s: float = 0.1, confirm_frames: int = 10):
        if not frame_period_s > 0 or not max_jump_s > 0 or confirm_frames < 2:
            raise ValueError("frame_period_s and max_jump_s must be > 0, confirm_frames >= 2")
        self.frame_period_us = round(frame_period_s * 1e6)
        self.max_jump_us = round(max_jump_s * 1e6)
        self.confirm_frames = int(confirm_frames)
        self.counters = FcClockCounters()
        self._last_raw: int | None = None
        self._last_mono_s = 0.0
        self._t_us = 0  # unwrapped core time of the last accepted frame, us
        # a candidate new timeline made of rejected frames: its last raw time, wall time, length
        self._cand_raw: int | None = None
        self._cand_mono_s = 0.0
        self._cand_n = 0

    @property
    def t_us(self) -> int:
        """The core time of the last accepted frame (us, monotonic, unwrapped)."""
        return self._t_us

    def _plausible_step(self, d: int, elapsed_s: float) -> bool:
        return 0 < d <= self.max_jump_us + max(int(elapsed_s * 1e6), 0)

    def check(self, sample_time_us: int, mono_s: float) -> tuple[Verdict, int]:
        """The verdict on a frame with ``sample_time_us`` read at monotonic time ``mono_s``, and
        the core time (us) to tick it on (meaningful for TICK, REPEAT and RESET)."""
        raw = int(sample_time_us) % UINT32_WRAP
        c = self.counters
        if self._last_raw is None:
            return self._accept(raw, mono_s, raw)
        d = (raw - self._last_raw) % UINT32_WRAP
        if d == 0:
            c.repeats += 1
            return Verdict.REPEAT, self._t_us
        if self._plausible_step(d, mono_s - self._last_mono_s):
            return self._accept(raw, mono_s, self._t_us + d)
        if d >= _HALF:
            c.rejected_backwards += 1
        else:
            c.rejected_jump += 1
        # does this frame continue a candidate timeline of rejected frames?
        if self._cand_raw is not None and self._plausible_step(
            (raw - self._cand_raw) % UINT32_WRAP, mono_s - self._cand_mono_s
        ):
            self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand_raw, self._cand_mono_s = raw, mono_s
        if self._cand_n >= self.confirm_frames:
            c.resets += 1
            return Verdict.RESET, self._accept(raw, mono_s, self._t_us + self.frame_period_us)[1]
        return Verdict.REJECT, self._t_us

    def _accept(self, raw: int, mono_s: float, t_us: int) -> tuple[Verdict, int]:
        self.counters.accepted += 1
        self._last_raw, self._last_mono_s, self._t_us = raw, mono_s, t_us
        self._cand_raw, self._cand_n = None, 0
        return Verdict.TICK, t_us
