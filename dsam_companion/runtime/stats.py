"""Fixed-size streaming statistics for the control loop: memory does not grow with the number of
samples, so a companion left running all day keeps a flat footprint.

- :class:`LatencyHistogram`: log-spaced histogram of durations (tick latency, NMPC solve time)
  with count, sum, min, max and quantiles of bounded relative error; histograms with the same
  bins merge (e.g. per-window histograms into a flight's).
- :class:`WindowCounter`: hits and totals over a rolling time window on a caller-supplied clock
  (e.g. the fraction of deadline misses over the last 0.5 s), kept in a ring of buckets.

Both are meant to be fed from one thread (the control thread); read them from another only for
monitoring (a read may see a sample half-added).
"""

from __future__ import annotations

import math
from typing import Any


class LatencyHistogram:
    """Histogram of durations in seconds on log-spaced bins between ``lo_s`` and ``hi_s``.

    Each decade is split into ``bins_per_decade`` bins of ratio ``r = 10 ** (1 / bins_per_decade)``;
    one extra bin holds values below ``lo_s`` (zero and negative included) and one values at or
    above ``hi_s``. :meth:`add` costs one logarithm and a list increment; memory is
    ``decades * bins_per_decade + 2`` counters whatever the number of samples.

    :meth:`quantile` ``(p)`` returns the geometric centre of the bin holding the sample of rank
    ``ceil(p * count)`` (numpy's ``np.quantile(x, p, method="inverted_cdf")``), clamped to the
    observed ``[min_s, max_s]``. For a sample in ``[lo_s, hi_s)`` its relative error is at most
    :attr:`rel_error` ``= sqrt(r) - 1`` (1.16 % with the default 100 bins per decade). A sample
    below ``lo_s`` is reported as ``lo_s`` or ``min_s`` (absolute error below ``lo_s``); one at or
    above ``hi_s`` as ``max_s``. ``quantile(0)`` is ``min_s`` and ``quantile(1)`` is ``max_s``,
    exactly. NaN samples are not binned; they are counted in :attr:`invalid`.
    """

    __slots__ = (
        "lo_s",
        "hi_s",
        "bins_per_decade",
        "count",
        "invalid",
        "sum_s",
        "min_s",
        "max_s",
        "_counts",
        "_inv_lo",
        "_scale",
        "_last",
    )

    def __init__(self, lo_s: float = 1e-6, hi_s: float = 10.0, bins_per_decade: int = 100):
        if not (math.isfinite(lo_s) and math.isfinite(hi_s) and 0.0 < lo_s < hi_s):
            raise ValueError(f"LatencyHistogram: need 0 < lo_s < hi_s, both finite (got {lo_s}, {hi_s})")
        if not (isinstance(bins_per_decade, int) and 1 <= bins_per_decade <= 10_000):
            raise ValueError(
                f"LatencyHistogram: bins_per_decade must be an int in [1, 10000] (got {bins_per_decade!r})"
            )
        self.lo_s = float(lo_s)
        self.hi_s = float(hi_s)
        self.bins_per_decade = bins_per_decade
        n_inner = math.ceil(math.log10(self.hi_s / self.lo_s) * bins_per_decade - 1e-9)
        self._counts = [0] * (n_inner + 2)  # [below lo_s, n_inner log bins, at or above hi_s]
        self._inv_lo = 1.0 / self.lo_s
        self._scale = bins_per_decade / math.log(10.0)
        self._last = n_inner  # index of the last log bin
        self.count = 0
        self.invalid = 0
        self.sum_s = 0.0
        self.min_s = math.inf
        self.max_s = -math.inf

    @property
    def rel_error(self) -> float:
        """Bound on a quantile's relative error for samples in ``[lo_s, hi_s)``."""
        return 10.0 ** (0.5 / self.bins_per_decade) - 1.0

    @property
    def n_bins(self) -> int:
        return len(self._counts)

    def add(self, x_s: float) -> None:
        """Add one duration (seconds)."""
        if x_s != x_s:  # NaN
            self.invalid += 1
            return
        self.count += 1
        self.sum_s += x_s
        if x_s > self.max_s:
            self.max_s = x_s
        if x_s < self.min_s:
            self.min_s = x_s
        if x_s < self.lo_s:
            self._counts[0] += 1
        elif x_s >= self.hi_s:
            self._counts[-1] += 1
        else:
            i = int(math.log(x_s * self._inv_lo) * self._scale) + 1
            self._counts[i if i <= self._last else self._last] += 1

    @property
    def mean_s(self) -> float:
        return self.sum_s / self.count if self.count else math.nan

    def _bin_value(self, i: int) -> float:
        if i == 0:
            return self.lo_s
        if i == len(self._counts) - 1:
            return self.max_s
        return self.lo_s * math.exp((i - 0.5) / self._scale)

    def quantile(self, p: float) -> float:
        """The ``p``-quantile (``0 <= p <= 1``) within :attr:`rel_error`; NaN when empty."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"quantile: p must be in [0, 1] (got {p})")
        if self.count == 0:
            return math.nan
        if p == 0.0:
            return self.min_s
        if p == 1.0:
            return self.max_s
        rank = max(1, math.ceil(p * self.count - 1e-9 * self.count))
        seen = 0
        for i, c in enumerate(self._counts):
            seen += c
            if seen >= rank:
                return min(max(self._bin_value(i), self.min_s), self.max_s)
        return self.max_s  # not reached: the counts sum to count

    def merge(self, other: LatencyHistogram) -> None:
        """Add ``other``'s samples to this histogram (same ``lo_s``, ``hi_s``, ``bins_per_decade``)."""
        if (other.lo_s, other.hi_s, other.bins_per_decade) != (self.lo_s, self.hi_s, self.bins_per_decade):
            raise ValueError(
                "merge: histograms must have the same bins "
                f"(lo_s, hi_s, bins_per_decade: {(self.lo_s, self.hi_s, self.bins_per_decade)} "
                f"vs {(other.lo_s, other.hi_s, other.bins_per_decade)})"
            )
        self._counts = [a + b for a, b in zip(self._counts, other._counts, strict=True)]
        self.count += other.count
        self.invalid += other.invalid
        self.sum_s += other.sum_s
        self.min_s = min(self.min_s, other.min_s)
        self.max_s = max(self.max_s, other.max_s)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready summary: count, invalid, sum, mean, min, max, p50/p90/p99/p99.9 (s) and
        the quantiles' relative-error bound; the extremes are None when empty."""
        empty = self.count == 0

        def f(x: float) -> float | None:
            return None if empty else float(x)

        return {
            "count": self.count,
            "invalid": self.invalid,
            "sum_s": float(self.sum_s),
            "mean_s": f(self.mean_s),
            "min_s": f(self.min_s),
            "max_s": f(self.max_s),
            "p50_s": f(self.quantile(0.5)),
            "p90_s": f(self.quantile(0.9)),
            "p99_s": f(self.quantile(0.99)),
            "p999_s": f(self.quantile(0.999)),
            "quantile_rel_error": self.rel_error,
        }


class WindowCounter:
    """Hits among events over a rolling window of the caller's clock, in O(``buckets``) memory.

    Time is cut into buckets of ``window_s / buckets``; :meth:`fraction`, :meth:`hits` and
    :meth:`total` at time ``t_s`` count the events of ``t_s``'s bucket and of the ``buckets``
    before it, i.e. every event of the last ``window_s`` and none older than
    ``window_s * (1 + 1 / buckets)``. :meth:`add` is O(1); the queries are O(``buckets``).
    Query at (or after) the time of the newest event added: older buckets are reused for newer
    times. Events older than the window at the time they are added (a clock that went
    backwards) and non-finite times are ignored and counted in :attr:`dropped`.
    """

    __slots__ = ("window_s", "buckets", "dropped", "_width_s", "_ids", "_hits", "_totals", "_newest")

    def __init__(self, window_s: float, buckets: int = 10):
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError(f"WindowCounter: window_s must be finite and > 0 s (got {window_s})")
        if not (isinstance(buckets, int) and 1 <= buckets <= 100_000):
            raise ValueError(f"WindowCounter: buckets must be an int in [1, 100000] (got {buckets!r})")
        self.window_s = float(window_s)
        self.buckets = buckets
        self.dropped = 0
        self._width_s = self.window_s / buckets
        n = buckets + 1
        self._ids = [-(2**62)] * n  # bucket number held by each ring slot
        self._hits = [0] * n
        self._totals = [0] * n
        self._newest = -(2**62)

    def add(self, t_s: float, hit: bool) -> None:
        """Count one event at ``t_s`` (seconds on the caller's clock); ``hit``: e.g. a deadline miss."""
        if not math.isfinite(t_s):
            self.dropped += 1
            return
        k = math.floor(t_s / self._width_s)
        if k > self._newest:
            self._newest = k
        elif k < self._newest - self.buckets:
            self.dropped += 1
            return
        j = k % (self.buckets + 1)
        if self._ids[j] != k:
            if self._ids[j] > k:  # the slot already holds a newer bucket
                self.dropped += 1
                return
            self._ids[j] = k
            self._hits[j] = 0
            self._totals[j] = 0
        self._totals[j] += 1
        if hit:
            self._hits[j] += 1

    def _sums(self, t_s: float) -> tuple[int, int]:
        k = math.floor(t_s / self._width_s)
        hits = total = 0
        for b, h, n in zip(self._ids, self._hits, self._totals, strict=True):
            if k - self.buckets <= b <= k:
                hits += h
                total += n
        return hits, total

    def hits(self, t_s: float) -> int:
        return self._sums(t_s)[0]

    def total(self, t_s: float) -> int:
        return self._sums(t_s)[1]

    def fraction(self, t_s: float) -> float:
        """Hits / events over the window ending at ``t_s``; 0.0 with no event in it."""
        hits, total = self._sums(t_s)
        return hits / total if total else 0.0


__all__ = ["LatencyHistogram", "WindowCounter"]
