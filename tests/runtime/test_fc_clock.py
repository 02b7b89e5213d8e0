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
    assert ticks[0] == t_before + 2000 and np.all(np.diff(ticks) == 2000)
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
