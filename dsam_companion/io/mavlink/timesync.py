"""The TIMESYNC offset filter of the link."""

from __future__ import annotations

from collections import deque


class TimesyncEstimator:
    """Offset of the peer's clock relative to ours from TIMESYNC round trips.

    One sample: we send ``ts1 = t0`` (our clock), the peer answers ``tc1 = t_peer``, it arrives
    at ``t1``. With symmetric path delays ``offset = t_peer - (t0 + t1) / 2``; the error of a
    sample is at most half its round trip ``t1 - t0``. The estimate is the median offset of the
    ``best_of`` lowest-RTT samples among the newest ``window`` (queueing only adds delay, so the
    fastest round trips are the least asymmetric); samples with RTT above ``max_rtt_ns`` are
    rejected. ``error_bound_ns`` is half the largest RTT among the samples used.
    """

    def __init__(
        self, window: int = 32, best_of: int = 8, max_rtt_ns: int = 20_000_000, min_samples: int = 5
    ):
        self.window = window
        self.best_of = best_of
        self.max_rtt_ns = max_rtt_ns
        self.min_samples = min_samples
        self._samples: deque[tuple[int, int]] = deque(maxlen=window)  # (rtt_ns, offset_ns)
        self.offset_ns: int | None = None
        self.error_bound_ns: int | None = None
        self.accepted = 0
        self.rejected = 0

    def add(self, t0_local_ns: int, t_peer_ns: int, t1_local_ns: int) -> bool:
        rtt = t1_local_ns - t0_local_ns
        if rtt < 0 or rtt > self.max_rtt_ns:
            self.rejected += 1
            return False
        offset = t_peer_ns - (t0_local_ns + t1_local_ns) // 2
        self._samples.append((rtt, offset))
        self.accepted += 1
        best = sorted(self._samples)[: self.best_of]
        offsets = sorted(o for _, o in best)
        n = len(offsets)
        self.offset_ns = offsets[n // 2] if n % 2 else (offsets[n // 2 - 1] + offsets[n // 2]) // 2
        self.error_bound_ns = max(r for r, _ in best) // 2
        return True

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    @property
    def converged(self) -> bool:
        return self.offset_ns is not None and len(self._samples) >= self.min_samples

    def reset(self) -> None:
        self._samples.clear()
        self.offset_ns = None
        self.error_bound_ns = None

    def peer_to_local_ns(self, t_peer_ns: int) -> int:
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC estimate yet")
        return t_peer_ns - self.offset_ns

    def local_to_peer_ns(self, t_local_ns: int) -> int:
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC estimate yet")
        return t_local_ns + self.offset_ns
