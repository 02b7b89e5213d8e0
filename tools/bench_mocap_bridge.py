"""Mocap bridge benchmark: the latency the bridge adds and the poses lost over a run.

Two cases, each ``--duration-s`` (default 60 s) after the first pose arrives: motioncapture's
mock backend at its rate (``params/mocap/bridge_mock.toml``, 100 Hz nominal) and the synthetic
source at 300 Hz (``params/mocap/bridge_synthetic.toml``), both on a free loopback port.

Latency, two figures per pose (time.monotonic, one host):
- bridge: from the source handing over the frame to the bridge's put returning (the bridge's
  own conversion, encoding and Zenoh put);
- to subscriber: from the same hand-over to a Zenoh callback subscriber in this process
  getting the payload (bridge + Zenoh loopback). Both sources stamp the capture time at the
  hand-over (capture latency 0), so this is arrival - capture, with the wire's microsecond
  rounding (+-0.5 us).
Lost: frames from the first one received to the last one published that never arrived.

Target: bridge latency <= 0.5 ms median. Exit 1 if a target is missed (median
over 0.5 ms, or a pose lost).

    python tools/bench_mocap_bridge.py [--duration-s 60] [--cases mock synthetic300]
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import statistics
import sys
import threading
import time

import numpy as np
import zenoh

from dsam_companion.config.core import vary
from dsam_companion.config.mocap import MocapBridgeSetup, load_mocap_bridge
from dsam_companion.io.mocap import decode_pose, key_expr_for, zenoh_config
from dsam_companion.io.mocap_bridge import MocapBridge, open_source
from dsam_companion.io.mocap_sources import SyntheticSource

CASES = {"mock": "bridge_mock", "synthetic300": "bridge_synthetic"}
TARGET_MEDIAN_S = 0.5e-3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(a: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(a), p)) if a else float("nan")


def run_case(name: str, duration_s: float) -> dict:
    base = load_mocap_bridge(CASES[name])
    ep = [f"tcp/127.0.0.1:{_free_port()}"]
    link = vary(base.link, **{"publisher.listen_endpoints": ep, "subscriber.connect_endpoints": ep})
    bridge_params = vary(base.bridge, stats_period_s=3600.0)  # keep every latency sample
    setup = MocapBridgeSetup(bridge_params, link)
    subject = next(iter(bridge_params.subjects.values()))
    arrivals: list[tuple[float, bytes]] = []

    def on_sample(sample: zenoh.Sample) -> None:
        arrivals.append((time.monotonic(), sample.payload.to_bytes()))

    session = zenoh.open(zenoh_config(link.subscriber))
    sub = session.declare_subscriber(key_expr_for(subject), on_sample)
    src = (
        SyntheticSource(300.0, list(bridge_params.subjects))
        if bridge_params.capture.backend == "synthetic"
        else open_source(setup)
    )
    stop = threading.Event()
    with MocapBridge(setup, src) as bridge:
        th = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
        th.start()
        deadline = time.monotonic() + 30.0
        while not arrivals and time.monotonic() < deadline:
            time.sleep(0.01)
        if not arrivals:
            raise RuntimeError(f"{name}: no pose arrived within 30 s")
        n_warm = len(arrivals)
        frames_warm = bridge.stats.frames
        bridge_lat_start = len(bridge.stats.window_latency_s)
        time.sleep(duration_s)
        stop.set()
        th.join(10.0)
        time.sleep(0.3)
        stats = bridge.stats
        bridge_lat = stats.window_latency_s[bridge_lat_start:]
    sub.undeclare()
    session.close()
    poses = [(t, decode_pose(p)) for t, p in arrivals]
    f0 = poses[0][1].frame_number
    last = stats.frames - 1
    got = {p.frame_number for _, p in poses}
    lost = sum(1 for n in range(f0, last + 1) if n not in got)
    measured = poses[n_warm:]
    lat = [t - p.t_capture_s for t, p in measured]
    span = stats.frames - frames_warm
    return {
        "case": name,
        "frames": span,
        "rate_hz": span / duration_s,
        "received": len(measured),
        "lost": lost,
        "skipped": stats.skipped,
        "put_errors": stats.put_errors,
        "bridge_median_ms": statistics.median(bridge_lat) * 1e3,
        "bridge_p95_ms": _pct(bridge_lat, 95) * 1e3,
        "sub_median_ms": statistics.median(lat) * 1e3,
        "sub_p95_ms": _pct(lat, 95) * 1e3,
        "sub_max_ms": max(lat) * 1e3,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=["mock", "synthetic300"])
    args = ap.parse_args(argv)
    print(
        f"machine: {platform.node()} {platform.machine()} {os.cpu_count()} CPUs, "
        f"{platform.python_implementation()} {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.2f} at start"
    )
    ok = True
    print(
        f"{'case':<13} {'frames':>7} {'Hz':>6} {'lost':>5} {'skip':>5} {'bridge med/p95 ms':>18} "
        f"{'to sub med/p95/max ms':>22}"
    )
    for name in args.cases:
        r = run_case(name, args.duration_s)
        print(
            f"{r['case']:<13} {r['frames']:>7} {r['rate_hz']:>6.1f} {r['lost']:>5} {r['skipped']:>5} "
            f"{r['bridge_median_ms']:>8.3f}/{r['bridge_p95_ms']:<9.3f} "
            f"{r['sub_median_ms']:>7.3f}/{r['sub_p95_ms']:.3f}/{r['sub_max_ms']:.3f}"
        )
        ok &= r["lost"] == 0 and r["put_errors"] == 0 and r["bridge_median_ms"] <= TARGET_MEDIAN_S * 1e3
    print(f"load average {os.getloadavg()[0]:.2f} at end; targets {'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
