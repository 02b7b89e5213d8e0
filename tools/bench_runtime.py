"""Benchmark of the companion in real time: control tick latency (sensor frame arrived
-> rotor command written) median / p99, deadline misses at 500 Hz.

    .venv/bin/python tools/bench_runtime.py [--campaign sitl_eight_short] [--out /tmp/bench_runtime]
                                            [--rt-priority 50] [--pin [--compare-unpinned]]
                                            [--cpu-latency-us 0|none [--compare-no-latency-request]]
                                            [--live [--compare-no-live]] [--repeats N]

This machine's speed varies between runs (README, Numbers): compare settings with --repeats and
--compare-unpinned / --compare-no-latency-request, which fly them alternately, back to back,
and print the medians. Each run also prints the machine's steal and idle shares over the flight
(a virtual machine: when the host is busy, its halted CPUs wake late) and the SITL's CPU and
frame lateness (a frame sent late arrives with the next one: a miss not of the companion's
making).

Runs the loopback flight with the SITL in real-time mode (two processes on this machine, the
SITL taking one core), all endpoints on free ports, and prints the companion's timing summary
as the companion measured it (its ``fly`` summary line) with the flight's EE error. A frame the
companion could not answer before the next one arrived is skipped (it still feeds the EKF) and
counted as a miss.

``--live``: the companion serves its live view (``fly --live``, docs/live-view.md) and a viewer
of this tool (a Foxglove WebSocket client, ``websockets``) subscribes to every channel for the
whole flight, as the Foxglove app would; ``--compare-no-live`` alternates flights with and
without it, back to back, and prints the messages the viewer received per channel.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path


def _parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--campaign", default="sitl_eight_short")
    ap.add_argument("--out", default=None)
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the companion's control loop and the SITL's emulator (0: off)",
    )
    ap.add_argument(
        "--pin",
        action="store_true",
        help="the companion's control thread alone on the last CPU, the SITL and the NMPC worker on the others",
    )
    ap.add_argument(
        "--cpu-latency-us",
        type=_latency_arg,
        default=0,
        help="the companion's PM QoS wake-up latency request, us ('none': no request; default 0, as the service runs)",
    )
    ap.add_argument(
        "--compare-no-latency-request",
        action="store_true",
        help="alternate flights with the latency request and without it, back to back",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="flights in a row (alternating with --pin --compare-unpinned); the figures of each and their median",
    )
    ap.add_argument(
        "--live",
        action="store_true",
        help="the companion serves its live view and a viewer of this tool subscribes to every channel",
    )
    ap.add_argument(
        "--compare-no-live",
        action="store_true",
        help="alternate flights with the live view (and its viewer) and without it, back to back",
    )
    ap.add_argument(
        "--compare-unpinned",
        action="store_true",
        help="with --pin: alternate pinned and unpinned flights, back to back",
    )
    return ap.parse_args(argv)


def main() -> int:
    args = _parse_args()
    latency_us = args.cpu_latency_us
    from experiments.loopback import run_loopback

    base = Path(args.out or tempfile.mkdtemp(prefix="bench_runtime_"))
    # (pinned, latency request, live view) of each variant, flown alternately
    live = args.live or args.compare_no_live
    variants = [(args.pin, latency_us, live)]
    if args.pin and args.compare_unpinned:
        variants.append((False, latency_us, live))
    if args.compare_no_latency_request and latency_us is not None:
        variants.append((args.pin, None, live))
    if args.compare_no_live:
        variants.append((args.pin, latency_us, False))
    prio = f"SCHED_FIFO {args.rt_priority}" if args.rt_priority > 0 else "SCHED_OTHER"
    runs: dict[tuple, list[dict]] = {v: [] for v in variants}
    code = 0
    for r in range(max(1, args.repeats)):
        for pin, lat, lv in variants:
            name = f"run{r}" + ("_pinned" if pin else "") + ("_nolatency" if lat is None else "")
            name += "_live" if lv else ""
            out = base / name if args.repeats > 1 or len(variants) > 1 else base
            stat0 = _cpu_stat()
            viewer = _Viewer(_free_port()) if lv else None
            try:
                code |= run_loopback(
                    out_dir=str(out),
                    campaign=args.campaign,
                    clock="realtime",
                    isolated=True,
                    rt_priority=args.rt_priority,
                    pin=pin,
                    cpu_latency_us=lat,
                    live=None if viewer is None else ("127.0.0.1", viewer.port),
                )
            except subprocess.TimeoutExpired as exc:  # a flight that would not end: the next one flies
                print(f"bench_runtime: {name}: {exc}", file=sys.stderr)
                code |= 1
            finally:
                if viewer is not None:
                    viewer.stop()
            m = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
            m.update(_machine(stat0, _cpu_stat(), out))
            runs[(pin, lat, lv)].append(m)
            print(
                f"\nbench_runtime (real time, {prio}, {_label(pin, lat, lv)}, load average {os.getloadavg()[0]:.2f}):"
            )
            if viewer is not None:
                print(f"  live view: the viewer received {viewer.summary()}")
            for k in KEYS:
                if k in m:
                    print(f"  {k:30s} {m[k]}")
            _breakdown(out)
    if args.repeats > 1 or len(variants) > 1:
        print("\nmedian over the runs (each run's figures above):")
        for (pin, lat, lv), ms in runs.items():
            cells = []
            for k in KEYS[1:]:
                vals = [m[k] for m in ms if isinstance(m.get(k), (int, float))]
                if vals:
                    cells.append(f"{k.replace('tick_', '')} {statistics.median(vals):.4g}")
            print(f"  {_label(pin, lat, lv)} n={len(ms)}: " + ", ".join(cells))
    return code


def _latency_arg(text: str) -> int | None:
    from dsam_companion.runtime.cli import microseconds_arg

    return None if text.lower() == "none" else microseconds_arg(text)


def _label(pin: bool, latency_us: int | None, live: bool = False) -> str:
    where = "pinned" if pin else "unpinned"
    where += ", no CPU latency request" if latency_us is None else f", CPU wake-up <= {latency_us} us"
    return where + (", live view watched" if live else ", no live view")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Viewer:
    """A Foxglove WebSocket client in a thread of its own: connects to the companion's live view
    on ``port`` as soon as it listens (retrying), subscribes to every advertised channel and
    counts the messages per topic until ``stop()``."""

    def __init__(self, port: int):
        self.port = port
        self.counts: dict[str, int] = {}
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="bench-viewer", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        import asyncio

        try:
            asyncio.run(self._session())
        except Exception as exc:  # noqa: BLE001 - reported in the summary, never ends the benchmark
            self.error = f"{type(exc).__name__}: {exc}"

    async def _session(self) -> None:
        import asyncio
        import struct

        import websockets

        url = f"ws://127.0.0.1:{self.port}"
        while not self._stop.is_set():
            try:
                ws = await websockets.connect(url, subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"])
                break
            except (OSError, websockets.exceptions.WebSocketException):
                await asyncio.sleep(0.2)
        else:
            return
        async with ws:
            topics: dict[int, str] = {}
            while not self._stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                except websockets.exceptions.ConnectionClosed:
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        new = {c["id"]: c["topic"] for c in msg["channels"]}
                        topics.update(new)
                        subs = [{"id": cid, "channelId": cid} for cid in new]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                (sid,) = struct.unpack_from("<I", frame, 1)
                topic = topics.get(sid, str(sid))
                self.counts[topic] = self.counts.get(topic, 0) + 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def summary(self) -> str:
        text = ", ".join(f"{t} {n}" for t, n in sorted(self.counts.items())) or "nothing"
        return text + (f" ({self.error})" if self.error else "")


KEYS = (
    "tick_ticks",
    "tick_latency_median_ms",
    "tick_latency_p99_ms",
    "tick_latency_max_ms",
    "tick_deadline_miss_fraction",
    "tick_skipped_frames",
    "ee_pos_rmse_m",
    "tick_control_cpu_per_frame_ms",
    "tick_nmpc_call_wall_median_ms",
    "tick_nmpc_call_wall_p99_ms",
    "tick_nmpc_call_cpu_median_ms",
    "sitl_cpu_per_frame_ms",
    "sitl_frame_lateness_p99_ms",
    "machine_steal_fraction",
    "machine_idle_fraction",
)


def _cpu_stat() -> list[int] | None:
    """The machine's CPU time counters (/proc/stat, all CPUs), None where there are none."""
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def _machine(before, after, out: Path) -> dict:
    """What else ran during the flight: the hypervisor's steal and the idle share of all CPUs
    (this machine is a VM; its speed varies with the host's load), the SITL's CPU per frame and
    how late its frames went out (a late frame arrives with the next: a miss not of the
    companion's making)."""
    m = {}
    if before is not None and after is not None:
        d = [b - a for a, b in zip(before, after, strict=True)]
        total = sum(d[:8]) or 1  # user nice system idle iowait irq softirq steal
        m["machine_steal_fraction"] = round(d[7] / total, 4) if len(d) > 7 else None
        m["machine_idle_fraction"] = round(d[3] / total, 4)
    try:
        s = json.loads((out / "sitl" / "summary.json").read_text())
        m["sitl_cpu_per_frame_ms"] = round(s["cpu_per_frame_ms"], 4)
        m["sitl_frame_lateness_p99_ms"] = round(s["lateness_ms"]["p99"], 4)
    except (OSError, KeyError, ValueError, TypeError):
        pass
    return m


def _breakdown(out: Path) -> None:
    """Where a flying tick's time goes (the companion's tick log), by tick kind."""
    import numpy as np

    from dsam_companion.config.campaign import load_campaign
    from dsam_companion.io.log import read_structured_log
    from dsam_companion.runtime.companion import STATE_CODE
    from dsam_companion.runtime.statemachine import FLYING

    try:
        tick = read_structured_log(out / "companion")["tick"]
        deadline_s = load_campaign(out / "params" / "campaign.toml").failsafe.deadline_s
    except (OSError, KeyError, ValueError) as exc:
        print(f"  (no tick log: {exc})")
        return
    flying = np.isin(tick["state"], [STATE_CODE[s] for s in FLYING])
    nmpc = tick["nmpc_solved"] > 0.5
    after = np.r_[False, nmpc[:-1]]
    kinds = (
        ("NMPC ticks", flying & nmpc),
        ("the tick after", flying & after),
        ("other ticks", flying & ~nmpc & ~after),
    )
    print(
        "  in flight, ms (median / p99):       queued   core.tick   after cmd    latency   "
        f"> {deadline_s * 1e3:g} ms"
    )
    for name, sel in kinds:
        if not sel.any():
            continue
        cols = [tick[c][sel] * 1e3 for c in ("queued_s", "core_tick_s", "after_command_s", "latency_s")]
        cells = "  ".join(f"{np.median(c):5.2f}/{np.percentile(c, 99):5.2f}" for c in cols)
        miss = float(np.mean(tick["latency_s"][sel] > deadline_s))
        print(f"  {name:16s} n={int(sel.sum()):5d}  {cells}   {100 * miss:5.1f} %")


if __name__ == "__main__":
    raise SystemExit(main())
