"""Streaming statistics: quantiles within the stated relative error of numpy's on random data,
merge equals one histogram of all samples, rolling-window counts against a brute-force count,
and memory that does not grow with the number of samples."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from dsam_companion.runtime.stats import LatencyHistogram, WindowCounter

PS = (0.001, 0.01, 0.1, 0.25, 0.5, 0.75, 0.9, 0.99, 0.999)


def _latencies(rng: np.random.Generator, n: int) -> np.ndarray:
    """Tick-latency-like data: lognormal around 0.6 ms with a heavy tail of late ticks."""
    x = rng.lognormal(np.log(6e-4), 0.4, n)
    late = rng.random(n) < 0.01
    x[late] = rng.uniform(2e-3, 0.08, late.sum())
    return x


@pytest.mark.parametrize("bins_per_decade", [10, 100])
def test_quantiles_are_within_the_stated_relative_error(bins_per_decade: int) -> None:
    rng = np.random.default_rng(bins_per_decade)
    x = _latencies(rng, 20_000)
    h = LatencyHistogram(bins_per_decade=bins_per_decade)
    for v in x.tolist():
        h.add(v)
    assert h.rel_error == pytest.approx(10 ** (0.5 / bins_per_decade) - 1)
    assert h.count == len(x) and h.invalid == 0
    assert h.sum_s == pytest.approx(x.sum(), rel=1e-12)
    assert h.max_s == x.max() and h.min_s == x.min() and h.mean_s == pytest.approx(x.mean())
    for p in PS:
        want = float(np.quantile(x, p, method="inverted_cdf"))
        got = h.quantile(p)
        assert abs(got - want) / want <= h.rel_error * (1 + 1e-9), (p, got, want)
    assert h.quantile(0.0) == x.min() and h.quantile(1.0) == x.max()
    # a coarse histogram really is coarse: the bound is not vacuous
    if bins_per_decade == 10:
        errs = [abs(h.quantile(p) - np.quantile(x, p, method="inverted_cdf")) for p in PS]
        assert max(errs) > 0.0


def test_out_of_range_and_invalid_samples() -> None:
    h = LatencyHistogram(lo_s=1e-4, hi_s=1.0, bins_per_decade=20)
    for v in (0.0, -1.0, 5e-5, 2e-3, 3.0, 7.0, float("nan")):
        h.add(v)
    assert h.count == 6 and h.invalid == 1
    assert h.min_s == -1.0 and h.max_s == 7.0
    assert h.quantile(0.5) == pytest.approx(1e-4)  # the 3rd smallest (5e-5) is below lo_s
    assert abs(h.quantile(4 / 6) - 2e-3) / 2e-3 <= h.rel_error
    assert h.quantile(0.99) == 7.0  # above hi_s: the maximum
    assert math.isnan(LatencyHistogram().quantile(0.5))
    empty = LatencyHistogram().as_dict()
    assert empty["count"] == 0 and empty["p99_s"] is None and empty["max_s"] is None
    with pytest.raises(ValueError, match="p must be in"):
        h.quantile(1.5)
    with pytest.raises(ValueError, match="lo_s < hi_s"):
        LatencyHistogram(lo_s=1.0, hi_s=0.5)
    with pytest.raises(ValueError, match="bins_per_decade"):
        LatencyHistogram(bins_per_decade=0)


def test_merge_equals_one_histogram_of_all_samples() -> None:
    rng = np.random.default_rng(3)
    a, b = _latencies(rng, 5000), _latencies(rng, 3000)
    ha, hb, hall = LatencyHistogram(), LatencyHistogram(), LatencyHistogram()
    for v in a.tolist():
        ha.add(v)
        hall.add(v)
    for v in b.tolist():
        hb.add(v)
        hall.add(v)
    ha.merge(hb)
    assert ha.count == hall.count == 8000
    assert ha.sum_s == pytest.approx(hall.sum_s) and ha.max_s == hall.max_s and ha.min_s == hall.min_s
    assert all(ha.quantile(p) == hall.quantile(p) for p in PS)
    d = ha.as_dict()
    assert d["count"] == 8000 and d["max_s"] == float(max(a.max(), b.max()))
    assert (
        abs(d["p99_s"] - np.quantile(np.r_[a, b], 0.99, method="inverted_cdf"))
        <= d["p99_s"] * ha.rel_error * 1.01
    )
    with pytest.raises(ValueError, match="same bins"):
        ha.merge(LatencyHistogram(bins_per_decade=10))


def test_histogram_memory_does_not_grow_with_samples() -> None:
    rng = np.random.default_rng(4)
    data = _latencies(rng, 200_000).tolist()
    h = LatencyHistogram()
    n_bins = h.n_bins
    tracemalloc.start()
    try:
        for v in data[:1000]:
            h.add(v)
        before = tracemalloc.get_traced_memory()[0]
        for v in data[1000:]:
            h.add(v)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert h.count == 200_000 and h.n_bins == n_bins
    # a list of samples would hold 199,000 floats (> 1.5 MB); the histogram holds its counters
    assert after - before < 16_384, after - before


def _brute_counts(t: np.ndarray, hit: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    sel = (t > lo) & (t <= hi)
    return int(hit[sel].sum()), int(sel.sum())


def test_window_counter_against_brute_force() -> None:
    rng = np.random.default_rng(5)
    window_s, buckets = 0.5, 10
    width = window_s / buckets
    t = np.cumsum(rng.exponential(0.002, 20_000))  # ~40 s of 500 Hz-ish ticks
    hit = rng.random(t.size) < np.where((t > 10) & (t < 12), 0.3, 0.01)  # a burst of misses
    wc = WindowCounter(window_s, buckets)
    in_burst = after_burst = None
    for k, (tk, hk) in enumerate(zip(t.tolist(), hit.tolist(), strict=True)):
        wc.add(tk, hk)
        if in_burst is None and tk >= 11.5:
            in_burst = wc.fraction(tk)
        if after_burst is None and tk >= 13.0:
            after_burst = wc.fraction(tk)
        if k % 97 == 0:
            hits, total = wc.hits(tk), wc.total(tk)
            # exactly the events of this bucket and the `buckets` before it
            kb = math.floor(tk / width)
            assert (hits, total) == _brute_counts(
                t[: k + 1], hit[: k + 1], (kb - buckets) * width - 1e-12, tk
            )
            # so: every event of the last window_s, nothing older than window_s + one bucket
            in_min = _brute_counts(t[: k + 1], hit[: k + 1], tk - window_s, tk)
            in_max = _brute_counts(t[: k + 1], hit[: k + 1], tk - window_s - width, tk)
            assert in_min[1] <= total <= in_max[1] and in_min[0] <= hits <= in_max[0]
            assert wc.fraction(tk) == (hits / total if total else 0.0)
    assert wc.dropped == 0
    assert in_burst is not None and in_burst > 0.2
    assert after_burst is not None and after_burst < 0.05
    assert wc.total(t[-1] + 10 * window_s) == 0 and wc.fraction(t[-1] + 10 * window_s) == 0.0


def test_window_counter_ignores_stale_and_non_finite_times_and_stays_small() -> None:
    wc = WindowCounter(0.5, buckets=5)
    wc.add(10.0, True)
    wc.add(10.0 - 2.0, True)  # older than the window: dropped
    wc.add(float("nan"), True)
    wc.add(float("inf"), False)
    assert (wc.hits(10.0), wc.total(10.0), wc.dropped) == (1, 1, 3)
    wc.add(9.8, False)  # slightly out of order but inside the window: counted
    assert wc.total(10.0) == 2 and wc.fraction(10.0) == 0.5
    tracemalloc.start()
    try:
        for k in range(1000):
            wc.add(20.0 + 0.002 * k, k % 3 == 0)
        before = tracemalloc.get_traced_memory()[0]
        for k in range(1000, 200_000):
            wc.add(20.0 + 0.002 * k, k % 3 == 0)
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert after - before < 4096, after - before
    t_end = 20.0 + 0.002 * 199_999
    assert abs(wc.fraction(t_end) - 1 / 3) < 0.01
    with pytest.raises(ValueError, match="window_s"):
        WindowCounter(0.0)
    with pytest.raises(ValueError, match="buckets"):
        WindowCounter(1.0, buckets=0)
