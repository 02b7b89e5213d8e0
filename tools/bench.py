"""All benchmarks of the project in one command; each prints medians and p95s.

    .venv/bin/python tools/bench.py [--quick] [--only nmpc,inner,ekf,wire,plant,runtime,link_budget]

Issue targets (README, "Numbers"): NMPC-FF RTI step median <= 1.5 ms / p95 <= 2.5 ms; inner tick
median <= 150 us; EKF predict + update median <= 100 us; sensor-frame parse <= 20 us; plant
>= 20x (free flight) / >= 10x (contact) real time; companion tick latency median <= 1 ms,
p99 <= 3 ms, deadline misses < 1 % at 500 Hz (real time, SITL on the same machine).
Numbers on a shared machine vary with its load: the load average is printed with each.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = {
    "nmpc": ["bench_nmpc.py", "--calls", "1000"],
    "inner": ["bench_inner.py", "--ticks", "5000"],
    "ekf": ["bench_ekf.py"],
    "wire": ["bench_wire.py"],
    "plant": ["bench_plant.py"],
    "link_budget": ["link_budget.py"],
    "runtime": ["bench_runtime.py", "--pin"],  # as the README's real-time row is measured
}
QUICK = {
    "nmpc": ["--calls", "300"],
    "inner": ["--ticks", "1500"],
    "plant": ["--duration", "2", "--repeats", "1"],
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(BENCHES))
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = ap.parse_args()
    failed = []
    for name in args.only.split(","):
        cmd = [sys.executable, str(HERE / BENCHES[name][0]), *BENCHES[name][1:]]
        if args.quick and name in QUICK:
            cmd = [sys.executable, str(HERE / BENCHES[name][0]), *QUICK[name]]
        print(f"\n===== {name} (load average {os.getloadavg()[0]:.2f}): {' '.join(cmd[1:])}", flush=True)
        if subprocess.run(cmd).returncode != 0:
            failed.append(name)
    if failed:
        print(f"\nfailed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
