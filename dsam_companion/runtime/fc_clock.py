"""The flight controller's sample clock as the companion trusts it.

Every DSAM_SENSOR frame carries ``sample_time_us``: the FC's microsecond clock, ``uint32``, wrapping
every 71.6 min. The control core needs a time that only moves forward; a frame can carry anything.
:class:`FcClockGuard` sits between the two and decides, per frame:

``tick``
    the time advances by more than 0 and to no later than the FC clock can have reached when the
    frame was read: the wall time of the read plus the largest lead of the FC clock over the wall
    clock seen in an accepted frame, plus ``max_jump_s``. The lead is taken from the best frame
    (the one read soonest after it was sent), not from the last: a frame that waited in the socket
    while the companion was descheduled, or a gap where a full socket buffer dropped frames, then
    the live frames behind it, are all ticks (the IMU-loss failsafe judges the gap, not this
    guard). The largest lead decays by ``LEAD_DECAY`` (1000 ppm, well above a crystal's drift of
    tens of ppm), so the bound follows an FC clock slower than the wall clock; the step from the
    last accepted frame is allowed the wall time since its read plus ``max_jump_s`` in any case
    (a link silent for minutes resumes). The frame is ticked on its unwrapped time. The caller passes the wall
    time at which the frame was in its hands (after the read), never an earlier one.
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
    link fault (``CompanionCore.fc_link_fault``): in flight the FC-link failsafe; on the ground
    back to BOOT, and ready to arm again once the sensors and the estimator are. A single spoofed
    frame, or spoofed frames mixed with the genuine stream, never re-anchor it.

The unwrapped time the core sees stays monotonic across a reset and goes on at the wall clock's
pace: the new timeline's first frame is placed after the last accepted time by the wall time
between their reads (at least one frame period), and the frames after it by their own clock
(``t_core = offset + t_fc``). So a core whose other inputs (mocap capture times on the SITL's
clock) kept running finds them where they were: nothing down the line ever sees time go back,
and a reboot before take-off can become ready again. Commands still echo the raw
``sample_time_us`` of their frame.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

UINT32_WRAP = 1 << 32
_HALF = UINT32_WRAP // 2
LEAD_DECAY = 1e-3  # s/s: how fast the largest lead of the FC clock over the wall clock decays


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
        # the largest lead of the core time over the wall clock at the read (us), and when
        self._lead_us = 0.0
        self._lead_mono_s = 0.0
        # a candidate new timeline made of rejected frames: its last raw time, wall time, length;
        # its first frame's raw time and wall time
        self._cand_raw: int | None = None
        self._cand_mono_s = 0.0
        self._cand_n = 0
        self._cand_first_raw = 0
        self._cand_first_mono_s = 0.0

    @property
    def t_us(self) -> int:
        """The core time of the last accepted frame (us, monotonic, unwrapped)."""
        return self._t_us

    def _plausible_step(self, d: int, elapsed_s: float) -> bool:
        return 0 < d < _HALF and d <= self.max_jump_us + max(int(elapsed_s * 1e6), 0)

    def _plausible(self, d: int, mono_s: float) -> bool:
        """A forward step ``d`` (us) from the last accepted frame, read at ``mono_s``: within the
        best lead (decayed) plus ``max_jump_s``, or within the wall time since the last read."""
        if not 0 < d < _HALF:
            return False
        lead_us = self._lead_us - LEAD_DECAY * max(mono_s - self._lead_mono_s, 0.0) * 1e6
        if self._t_us + d - mono_s * 1e6 <= lead_us + self.max_jump_us:
            return True
        return self._plausible_step(d, mono_s - self._last_mono_s)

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
        if self._plausible(d, mono_s):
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
            self._cand_first_raw, self._cand_first_mono_s = raw, mono_s
        self._cand_raw, self._cand_mono_s = raw, mono_s
        if self._cand_n >= self.confirm_frames:
            c.resets += 1
            # the new timeline's first frame after the last accepted one by the wall time between
            # their reads (at least a frame period), this frame after it by the new clock
            gap_us = max(self.frame_period_us, round((self._cand_first_mono_s - self._last_mono_s) * 1e6))
            t_us = self._t_us + gap_us + (raw - self._cand_first_raw) % UINT32_WRAP
            self._lead_us = -math.inf  # a new clock: its lead is learnt afresh
            return Verdict.RESET, self._accept(raw, mono_s, t_us)[1]
        return Verdict.REJECT, self._t_us

    def _accept(self, raw: int, mono_s: float, t_us: int) -> tuple[Verdict, int]:
        self.counters.accepted += 1
        self._last_raw, self._last_mono_s, self._t_us = raw, mono_s, t_us
        lead_us = t_us - mono_s * 1e6
        decayed = self._lead_us - LEAD_DECAY * max(mono_s - self._lead_mono_s, 0.0) * 1e6
        if self.counters.accepted == 1 or lead_us >= decayed:
            self._lead_us, self._lead_mono_s = lead_us, mono_s
        self._cand_raw, self._cand_n = None, 0
        return Verdict.TICK, t_us
