"""Wire benchmarks: parse of one DSAM_SENSOR frame and encode of one rotor command.

    python tools/bench_wire.py [-n 20000]

Prints median and p95 (and p99) per call in microseconds, measured call by call with
``time.perf_counter_ns`` (its own overhead, ~0.1 us, included). "codec" is the link's parser
(:class:`~dsam_companion.io.mavlink.MavlinkCodec`: pymavlink's parse_char plus accounting,
sequence check, resync lookahead); "pymavlink" is the bare generated ``MAVLink.parse_char``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dsam_companion.io.log import FlightLog
from dsam_companion.io.mavlink import MavlinkCodec, decode_sensor, rotor_speed_cmd, sensor_msg

KEY = bytes(range(32))


def _time(fn, n: int) -> np.ndarray:
    for _ in range(min(1000, n)):  # warm up
        fn()
    out = np.empty(n)
    pc = time.perf_counter_ns
    for i in range(n):
        t0 = pc()
        fn()
        out[i] = pc() - t0
    return out / 1e3


def _row(name: str, us: np.ndarray) -> None:
    print(f"{name:<52}{np.median(us):>9.2f}{np.percentile(us, 95):>9.2f}{np.percentile(us, 99):>9.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=20000, help="calls per benchmark")
    n = ap.parse_args(argv).n

    def frames(signing: bool) -> list[bytes]:
        tx = MavlinkCodec(1, 1, signing_key=KEY if signing else None)
        msg = sensor_msg(
            0, [0.01, -0.02, 0.1], [0.1, -0.2, 9.81], [1100.0, 1105.0, 1098.0, 1101.0], [0.3, -0.1], 1
        )
        return [tx.encode(msg) for _ in range(n + 1000)]

    print(f"{'per call, us':<52}{'median':>9}{'p95':>9}{'p99':>9}")
    for signing in (False, True):
        tag = "signed" if signing else "unsigned"
        fs = frames(signing)
        rx = MavlinkCodec(1, 191, signing_key=KEY if signing else None)
        it = iter(fs)
        _row(f"parse one DSAM_SENSOR frame, codec ({tag})", _time(lambda rx=rx, it=it: rx.feed(next(it)), n))
        assert rx.stats.frames_accepted == n + min(1000, n) and rx.stats.frames_dropped == 0
        raw = MavlinkCodec(1, 191, signing_key=KEY if signing else None).mav
        it2 = iter(fs)
        _row(
            f"parse one DSAM_SENSOR frame, bare pymavlink ({tag})",
            _time(lambda raw=raw, it2=it2: raw.parse_char(next(it2)), n),
        )
    m = MavlinkCodec(2, 2).feed(frames(False)[0])[0]
    _row("decode_sensor (message -> numpy SensorSample)", _time(lambda: decode_sensor(m), n))
    w = np.array([1100.0, 1105.0, 1098.0, 1101.0])
    for signing in (False, True):
        tx = MavlinkCodec(1, 191, signing_key=KEY if signing else None)
        tag = "signed" if signing else "unsigned"
        _row(
            f"encode one rotor command (build + pack, {tag})",
            _time(lambda tx=tx: tx.encode(rotor_speed_cmd(1, 1, 123, w)), n),
        )
    frame = MavlinkCodec(1, 191).encode(rotor_speed_cmd(1, 1, 123, w))
    with tempfile.TemporaryDirectory() as tmp, FlightLog(Path(tmp), fsync_interval_s=None) as log:
        _row("log: tlog write_frame (buffered)", _time(lambda: log.tlog.write_frame(frame), n))
        fields = [("t_s", "s"), ("p_b_world_m", "m", (3,)), ("v_b_world_m_s", "m/s", (3,)), ("q_b", "", (4,))]
        ch = log.channel("ekf", fields)
        p, v, q = np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0])
        _row(
            "log: structured write_values (4 fields, 11 floats)",
            _time(lambda: ch.write_values(0.1, p, v, q), n),
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
