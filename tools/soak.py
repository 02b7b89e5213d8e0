"""Real-time hover soak: do memory, deadline misses and the logs stay bounded over a long flight?

    python tools/soak.py                         # 60 min hover, 5-min windows
    python tools/soak.py --minutes 3 --window-min 1

The SITL (``--clock realtime``) and the companion (``dsam-companion fly``) run as two processes
on free ports; an outside ground station arms, takes off, and once the companion hovers keeps
it there (after take-off the companion hovers until the operator starts the trajectory or
lands) for ``--minutes``, then lands. Every ``--sample-s`` (10 s) the resident set size
(``VmRSS`` of ``/proc/<pid>/status``) of both processes and the size of the companion's log
directory are sampled. Reported per window of ``--window-min`` minutes of hover: the fraction
of the companion's ticks later than 2 ms (frame arrival -> command, its tick log), each
process's RSS change against the first sample after minute 1, the log directory's size.

Targets (exit code 1 if one fails, or the flight does not complete): RSS of both processes
within ``--rss-mb`` (5 MB) of minute 1 in every later sample, misses under 1 % in every
window, the log directory within ``--log-limit-mb``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import numpy as np  # noqa: E402

from dsam_companion.io.log import read_structured_log  # noqa: E402
from experiments.attacked_flight import DEADLINE_S, AttackedFlight  # noqa: E402


def rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` in MB (NaN if the process is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return math.nan


def dir_mb(path: Path) -> float:
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except OSError:
                pass
    return total / 1e6


class Sampler(threading.Thread):
    """Samples (t since start, companion RSS, SITL RSS, log dir MB) every ``period_s``."""

    def __init__(self, pids: tuple[int, int], log_dir: Path, period_s: float):
        super().__init__(name="soak-sampler", daemon=True)
        self.pids, self.log_dir, self.period_s = pids, log_dir, period_s
        self.samples: list[tuple[float, float, float, float]] = []
        self._halt = threading.Event()
        self.t0 = time.monotonic()

    def run(self) -> None:
        while not self._halt.is_set():
            self.samples.append(
                (time.monotonic() - self.t0, rss_mb(self.pids[0]), rss_mb(self.pids[1]), dir_mb(self.log_dir))
            )
            self._halt.wait(self.period_s)

    def stop(self) -> None:
        self._halt.set()
        self.join(self.period_s + 5)


def _parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="hover time (default %(default)s)")
    ap.add_argument(
        "--window-min", type=float, default=5.0, help="report window, minutes (default %(default)s)"
    )
    ap.add_argument("--sample-s", type=float, default=10.0, help="RSS / log size sampling period, s")
    ap.add_argument("--rss-mb", type=float, default=5.0, help="RSS growth allowed after minute 1, MB")
    ap.add_argument(
        "--miss-limit", type=float, default=0.01, help="deadline-miss fraction allowed per window"
    )
    ap.add_argument("--log-limit-mb", type=float, default=1000.0, help="companion log directory limit, MB")
    ap.add_argument("--campaign", default="sitl_eight_short")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO of both processes (0: off)")
    ap.add_argument("--out", default=None, help="run directory (default runs/soak/<time>)")
    args = ap.parse_args(argv)
    if not (args.minutes > 0 and args.window_min > 0 and args.sample_s > 0):
        ap.error("--minutes, --window-min and --sample-s must be > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse_args(argv)
    out = Path(args.out or f"runs/soak/{time.strftime('%Y%m%dT%H%M%S')}")
    hover_s = args.minutes * 60.0
    f = AttackedFlight(out, args.campaign, "realtime", rt_priority=args.rt_priority,
                       max_duration_s=hover_s + 600.0)  # fmt: skip
    sampler = Sampler(f.pids(), out / "companion", args.sample_s)
    hover_t0 = [math.nan]

    def on_hover() -> None:
        hover_t0[0] = time.monotonic() - sampler.t0
        print(f"soak: hovering for {args.minutes:g} min", flush=True)

    sampler.start()
    try:
        r = f.fly(on_hover=on_hover, hover_s=hover_s, trajectory=False)
    finally:
        sampler.stop()
        r = f.close()
    print(f"soak: flight {'completed' if r.completed else 'FAILED: ' + str(r.error)}; "
          f"companion exit {r.companion_rc}, SITL exit {r.sitl_rc}; states {[s.value if s else None for s in r.states]}")  # fmt: skip
    ok = bool(r.completed and r.companion_rc == 0 and r.sitl_rc == 0)

    try:
        tick = read_structured_log(out / "companion")["tick"]
    except (OSError, KeyError, ValueError) as exc:
        print(f"soak: no tick log: {exc}")
        return 1
    from dsam_companion.runtime.companion import STATE_CODE
    from dsam_companion.runtime.statemachine import State

    hov = tick["state"] == float(STATE_CODE[State.HOVER])
    if not np.any(hov):
        print("soak: the companion never hovered")
        return 1
    t = tick["t_fc_s"]
    t_h0 = t[np.argmax(hov)]
    s = np.array(sampler.samples) if sampler.samples else np.zeros((0, 4))
    t_s = s[:, 0] - hover_t0[0] if len(s) else s[:, 0]
    ref = s[(t_s >= 60.0)][:1] if len(s) else s
    if len(ref) == 0:
        print("soak: no RSS sample after minute 1 (hover shorter than a minute?)")
    win_s = args.window_min * 60.0
    n_win = max(1, math.ceil(hover_s / win_s))
    print(f"\nlogs in {out}")
    head = f"{'window (min)':<14} {'ticks':>8} {'miss>2ms':>9} {'RSS comp dMB':>12} {'RSS sitl dMB':>12} {'log MB':>8}"
    print(head + "\n" + "-" * len(head))
    for k in range(n_win):
        a, b = k * win_s, min((k + 1) * win_s, hover_s)
        sel = hov & (t - t_h0 >= a) & (t - t_h0 < b)
        lat = tick["latency_s"][sel]
        miss = float(np.mean(lat > DEADLINE_S)) if lat.size else math.nan
        in_w = (t_s >= max(a, 60.0)) & (t_s < b) if len(s) else np.zeros(0, bool)
        if len(ref) and np.any(in_w):
            d_comp = float(np.nanmax(np.abs(s[in_w, 1] - ref[0, 1])))
            d_sitl = float(np.nanmax(np.abs(s[in_w, 2] - ref[0, 2])))
        else:
            d_comp = d_sitl = math.nan
        log_mb = float(s[(t_s < b), 3].max()) if len(s) and np.any(t_s < b) else math.nan
        print(
            f"{a / 60:>5.1f}-{b / 60:<8.1f} {lat.size:>8} {miss:>9.2%} {d_comp:>12.2f} {d_sitl:>12.2f} {log_mb:>8.1f}"
        )
        if not (miss < args.miss_limit):
            ok = False
        if (math.isfinite(d_comp) and d_comp > args.rss_mb) or (
            math.isfinite(d_sitl) and d_sitl > args.rss_mb
        ):
            ok = False
        if math.isfinite(log_mb) and log_mb > args.log_limit_mb:
            ok = False
    if len(s):
        print(f"RSS at the last sample: companion {s[-1, 1]:.1f} MB, SITL {s[-1, 2]:.1f} MB; "
              f"companion log dir {s[-1, 3]:.1f} MB (limit {args.log_limit_mb:g})")  # fmt: skip
    print(f"soak: {'all targets met' if ok else 'TARGET(S) MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
