"""The FC clock guard's verdicts on hostile and faulty sample times."""

from __future__ import annotations

import numpy as np

from dsam_companion.runtime.fc_clock import UINT32_WRAP, FcClockGuard, Verdict


def _stream(guard, t0_us, n, mono0=0.0, period_us=2000):
    out = []
    for k in range(n):
        out.append(guard.check(t0_us + k * period_us, mono0 + k * period_us * 1e-6))
    return out


def test_a_steady_stream_ticks_on_its_own_time_across_the_uint32_wrap():
    g = FcClockGuard()
    t0 = UINT32_WRAP - 5 * 2000
    res = _stream(g, t0, 20)
    assert all(v is Verdict.TICK for v, _ in res)
    times = np.array([t for _, t in res])
    np.testing.assert_array_equal(np.diff(times), 2000)
    assert times[0] == t0 and times[-1] == t0 + 19 * 2000  # unwrapped past 2^32


def test_zero_replayed_and_future_frames_are_rejected_and_the_stream_goes_on():
    g = FcClockGuard()
    res = _stream(g, 10_000_000, 50)
    t_last = res[-1][1]
    mono = 50 * 0.002
    assert g.check(0, mono)[0] is Verdict.REJECT  # a spoofer's / rebooting FC's zero
    assert g.check(10_000_000 + 3 * 2000, mono)[0] is Verdict.REJECT  # an old genuine frame replayed
    assert g.check(10_000_000 + 1000 * 1_000_000, mono)[0] is Verdict.REJECT  # +1000 s
    v, t = g.check(10_000_000 + 50 * 2000, mono)
    assert v is Verdict.TICK and t == t_last + 2000
    assert g.counters.rejected_backwards == 2 and g.counters.rejected_jump == 1 and g.counters.resets == 0


def test_a_gap_after_a_stalled_link_is_a_tick_not_a_reject():
    g = FcClockGuard(max_jump_s=0.1)
    _stream(g, 1_000_000, 10)
    # 0.5 s of silence on the wall clock, then the FC's next frame 0.5 s later on its clock
    v, _ = g.check(1_000_000 + 9 * 2000 + 500_000, 9 * 0.002 + 0.5)
    assert v is Verdict.TICK


def test_the_same_sample_time_again_is_a_repeat():
    g = FcClockGuard()
    _stream(g, 2_000_000, 5)
    assert g.check(2_000_000 + 4 * 2000, 0.02)[0] is Verdict.REPEAT
    assert g.counters.repeats == 1


def test_a_reboot_is_confirmed_after_consistent_frames_and_core_time_stays_monotonic():
    g = FcClockGuard(confirm_frames=10)
    res = _stream(g, 600_000_000, 100)
    t_before = res[-1][1]
    verdicts = []
    for k in range(12):  # the rebooted FC counts from 2 ms again
        verdicts.append(g.check(2000 + k * 2000, 0.2 + k * 0.002))
    kinds = [v for v, _ in verdicts]
    assert kinds[:9] == [Verdict.REJECT] * 9 and kinds[9] is Verdict.RESET
    assert kinds[10:] == [Verdict.TICK, Verdict.TICK]
    ticks = [t for v, t in verdicts[9:]]
    # the new timeline's first frame 2 ms of wall time after the last accepted one, the
    # confirming frame 9 frames after that on the new clock: the core time keeps the wall's pace
    assert ticks[0] == t_before + 2000 + 9 * 2000 and np.all(np.diff(ticks) == 2000)
    assert g.counters.resets == 1


def test_spoofed_frames_interleaved_with_the_genuine_stream_never_reset_it():
    g = FcClockGuard(confirm_frames=10)
    rng = np.random.default_rng(3)
    t = 50_000_000
    mono = 0.0
    for _k in range(500):
        t += 2000
        mono += 0.002
        assert g.check(t, mono)[0] is Verdict.TICK
        # a spoofer replays a consistent timeline of its own, 10 s behind
        assert g.check(t - 10_000_000 + int(rng.integers(0, 3)), mono)[0] is Verdict.REJECT
    assert g.counters.resets == 0


def _live(t_us: int, lat_s: float = 0.0002) -> tuple[int, float]:
    """A genuine frame sent at FC time ``t_us`` (the FC clock = the wall clock + 1000 s) and read
    ``lat_s`` later: (sample_time_us, read time)."""
    return t_us, (t_us * 1e-6 - 1000.0) + lat_s


def test_a_descheduled_companion_and_a_full_socket_buffer_never_make_a_reset():
    """The companion stopped for 1 s: the socket kept the first 0.4 s of frames and dropped the
    rest; they are read late, then the live ones 0.6 s further on the FC clock. All ticks."""
    g = FcClockGuard(max_jump_s=0.1, confirm_frames=10)
    t = 1_000_000_000
    for _ in range(100):
        t += 2000
        assert g.check(*_live(t))[0] is Verdict.TICK
    t_stop = t
    wake_s = _live(t_stop)[1] + 1.0
    # the buffered frames, read in batches right after waking (all read at about the same time)
    for k in range(1, 201):
        v, _ = g.check(t_stop + k * 2000, wake_s + k * 1e-5)
        assert v is Verdict.TICK, k
    # the live frames behind the gap: 0.6 s ahead of the last one read, 2 ms of wall time later
    verdicts = [g.check(*_live(t_stop + 500_000 + k * 2000))[0] for k in range(1, 30)]
    assert verdicts == [Verdict.TICK] * 29
    assert g.counters.rejected == 0 and g.counters.resets == 0


def test_frames_read_in_one_batch_after_a_stall_are_ticks():
    """A batch of 50 frames (0.1 s of the FC's clock) read in one go after a 0.3 s stall,
    each at the time it was in hand."""
    g = FcClockGuard(max_jump_s=0.1, confirm_frames=10)
    t = 5_000_000_000 % UINT32_WRAP
    for _ in range(20):
        t += 2000
        g.check(*_live(t))
    in_hand_s = _live(t)[1] + 0.3 + 0.1
    for k in range(1, 201):  # 0.4 s of frames, the newest 0.4 s ahead of the last accepted
        assert g.check(t + k * 2000, in_hand_s)[0] is Verdict.TICK
    assert g.counters.resets == 0


def test_frames_beyond_the_best_lead_are_still_rejected():
    g = FcClockGuard(max_jump_s=0.1, confirm_frames=10)
    t = 2_000_000_000
    for _ in range(50):
        t += 2000
        g.check(*_live(t))
    _, mono = _live(t + 2000)
    assert g.check(t + 2000 + 150_000, mono)[0] is Verdict.REJECT  # 0.15 s ahead of the FC clock
    assert g.check(t + 2000 + 1000 * 1_000_000, mono)[0] is Verdict.REJECT  # +1000 s
    assert g.check(t + 2000 + 90_000, mono)[0] is Verdict.TICK  # within max_jump_s
    assert g.counters.rejected_jump == 2


def test_the_bound_follows_an_fc_clock_slower_than_the_wall_clock():
    """The FC clock runs 500 ppm slow for 10 min: every genuine frame ticks, and the bound has
    followed it (a frame 0.25 s ahead of the FC clock is refused, as at the start)."""
    g = FcClockGuard(max_jump_s=0.1, confirm_frames=10)
    t0 = 3_000_000_000
    n = 300_000  # 600 s at 500 Hz
    for k in range(n):
        assert g.check(t0 + k * 2000, k * 0.002 / (1 - 500e-6))[0] is Verdict.TICK
    mono = n * 0.002 / (1 - 500e-6)
    assert g.check(t0 + n * 2000 + 250_000, mono)[0] is Verdict.REJECT


def test_a_link_silent_for_minutes_resumes_with_a_tick():
    g = FcClockGuard(max_jump_s=0.1)
    _stream(g, 1_000_000, 10)
    # 300 s of silence; the FC clock ran 500 ppm slow meanwhile
    assert g.check(1_000_000 + 9 * 2000 + int(300e6 * (1 - 500e-6)), 9 * 0.002 + 300.0)[0] is Verdict.TICK


def test_a_reboot_read_while_the_companion_was_stalled_keeps_the_wall_pace():
    """The FC reboots (its clock from 2 ms) while the companion is stopped: the new timeline is
    placed after the last accepted frame by the wall time between their reads."""
    g = FcClockGuard(confirm_frames=10)
    res = _stream(g, 600_000_000, 100)
    t_before = res[-1][1]
    mono_last = 99 * 0.002
    verdicts = [g.check(2000 + k * 2000, mono_last + 0.5 + k * 0.002) for k in range(10)]
    assert verdicts[-1][0] is Verdict.RESET
    assert verdicts[-1][1] == t_before + 500_000 + 9 * 2000
