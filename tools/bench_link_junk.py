"""What junk costs the link: random datagrams of 64..1400 bytes through the parser.

    python tools/bench_link_junk.py [-n 2000] [--seed 1]

Rows (median and p95 per datagram in microseconds, and the mean per byte):

* ``stream feed``: :meth:`MavlinkCodec.feed`, the byte-stream path (pymavlink's ``parse_char``
  with resynchronisation), which the link used on UDP before it parsed datagram by datagram;
* ``feed_datagram``: the per-datagram path with the pre-filter (what the link uses on UDP);
* ``link poll, UDP``: a :class:`MavlinkLink` on 127.0.0.1 polling the same datagrams sent by a
  raw socket, per datagram (receive, pre-filter, accounting); one poll per datagram;
* ``feed_datagram, one valid frame + junk``: a DSAM_SENSOR frame inside junk, for the cost
  of the candidate path.

Every datagram is accounted: the script checks ``bytes_in == accepted + dropped + pending``.
"""

from __future__ import annotations

import argparse
import select
import socket
import time

import numpy as np

from dsam_companion.config.core import vary
from dsam_companion.config.link import load_link
from dsam_companion.io.mavlink import MavlinkCodec, MavlinkLink, UdpTransport, sensor_msg


def _datagrams(rng: np.random.Generator, n: int) -> list[bytes]:
    sizes = rng.integers(64, 1401, n)
    return [rng.integers(0, 256, int(k), dtype=np.uint8).tobytes() for k in sizes]


def _per_call(fn, items: list[bytes]) -> np.ndarray:
    out = np.empty(len(items))
    pc = time.perf_counter_ns
    for i, d in enumerate(items):
        t0 = pc()
        fn(d)
        out[i] = pc() - t0
    return out / 1e3


def _row(name: str, us: np.ndarray, n_bytes: int) -> None:
    per_byte = us.sum() / n_bytes
    print(f"{name:<44}{np.median(us):>10.2f}{np.percentile(us, 95):>10.2f}{per_byte:>12.4f}")


def _check(codec: MavlinkCodec) -> None:
    s = codec.stats
    assert s.bytes_in == s.bytes_accepted + s.bytes_dropped + codec.pending_bytes, s


def _link_poll(items: list[bytes]) -> np.ndarray:
    p = vary(
        load_link("companion_gcs"),
        **{"transport.udp_local": "127.0.0.1:0", "timing.timesync_rate_hz": 0.0},
    )
    link = MavlinkLink(p, UdpTransport(("127.0.0.1", 0), None))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = link.transport.local_address
    out = np.empty(len(items))
    pc = time.perf_counter_ns
    try:
        for i, d in enumerate(items):
            tx.sendto(d, dest)
            select.select([link.transport.fileno()], [], [], 1.0)
            t0 = pc()
            link.poll(service=False)
            out[i] = pc() - t0
        _check(link.codec)
    finally:
        tx.close()
        link.close()
    return out / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=2000, help="random datagrams per row")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    items = _datagrams(rng, a.n)
    n_bytes = sum(len(d) for d in items)
    print(f"{a.n} random datagrams of 64..1400 bytes ({n_bytes / a.n:.0f} bytes mean)")
    print(f"{'':<44}{'us/dgram':>10}{'p95':>10}{'us/byte':>12}")

    stream = MavlinkCodec(1, 191)
    _row("stream feed (byte-stream parser)", _per_call(stream.feed, items), n_bytes)
    _check(stream)
    per_dg = MavlinkCodec(1, 191)
    _row("feed_datagram (pre-filter)", _per_call(per_dg.feed_datagram, items), n_bytes)
    _check(per_dg)
    assert per_dg.stats.frames_accepted == 0 and per_dg.pending_bytes == 0
    _row("link poll, UDP, one datagram per poll", _link_poll(items), n_bytes)

    tx = MavlinkCodec(1, 1)
    msg = sensor_msg(0, [0.01, -0.02, 0.1], [0.1, -0.2, 9.81], [1100.0, 1105.0, 1098.0, 1101.0], [0.3, -0.1])
    mixed = [d[: len(d) // 2] + tx.encode(msg) + d[len(d) // 2 :] for d in items]
    rx = MavlinkCodec(1, 191)
    us = _per_call(rx.feed_datagram, mixed)
    _row("feed_datagram, one valid frame + junk", us, sum(len(d) for d in mixed))
    _check(rx)
    print(f"valid frames recovered from the mixed datagrams: {rx.stats.frames_accepted} of {len(mixed)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
