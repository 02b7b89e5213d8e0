"""Benchmark of the error-state EKF on the SITL sensor stream (median / p95, microseconds).

The sensor events (IMU at ``--imu-rate``, 120 Hz mocap with 10 ms latency and 1 ms jitter,
params/sitl/default.toml) are generated first by the SITL sensor models on the analytic eight
of the EKF tests; only the EKF calls are timed, each call individually, both as wall time
(``perf_counter_ns``) and as the thread's CPU time (``thread_time_ns``, which leaves out time
the scheduler gave to other processes on this shared machine):

* predict           ``predict`` on a tick without a pose (propagation + covariance)
* update            ``update_mocap`` (delayed update: back to the capture time, gate, update,
                    carry forward to the newest sample through the buffer)
* predict + update  the sum of both on a tick that has a pose (what the control loop pays then)
* output            ``output()`` (copies for the controller)

The companion receives the IMU at 500 Hz over MAVLink (issue 6's sensor frame), the default
here; ``--imu-rate 1000`` is the SITL's raw IMU rate. A reference line (a 15 x 15 matrix
product, about 1 us on an idle core) and the load average, printed for every run, show how
loaded the machine was; ``--repeat N`` runs each mode N times (the machine is shared: compare
runs, not single numbers).

Usage: ``python tools/bench_ekf.py [--seconds 20] [--imu-rate 500] [--repropagation linear|exact|both]
[--repeat 1]``
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for the test trajectory

from dsam_companion.config.core import vary  # noqa: E402
from dsam_companion.config.estimation import load_estimation  # noqa: E402
from dsam_companion.estimation.ekf import ErrorStateEkf  # noqa: E402
from tests.estimation.test_ekf_trajectory import GRAVITY, default_sitl, sensor_events  # noqa: E402


def reference_us() -> float:
    a = np.random.default_rng(0).normal(size=(15, 15))
    t = []
    for _ in range(2000):
        t0 = time.perf_counter_ns()
        a @ a
        t.append(time.perf_counter_ns() - t0)
    return float(np.median(t)) / 1e3


def run(events, mode: str, imu_rate_hz: float, mocap_rate_hz: float) -> tuple[dict[str, np.ndarray], object]:
    est = vary(load_estimation("default"), **{"buffer.repropagation": mode})
    ekf = ErrorStateEkf(est, GRAVITY)
    wall, cpu = time.perf_counter_ns, time.thread_time_ns
    rows: dict[str, list[tuple[int, int]]] = {
        "predict": [],
        "update": [],
        "predict + update": [],
        "output": [],
    }
    pending = None  # (wall, cpu) of this tick's predict until we know whether a pose follows
    gc.disable()
    try:
        for e in events:
            if e.imu is not None:
                if pending is not None:
                    rows["predict"].append(pending)
                s = e.imu
                w0, c0 = wall(), cpu()
                ekf.predict(s.t_s, s.gyro_rad_s_body, s.specific_force_mps2_body)
                w1, c1 = wall(), cpu()
                ekf.output()
                w2, c2 = wall(), cpu()
                pending = (w1 - w0, c1 - c0)
                rows["output"].append((w2 - w1, c2 - c1))
            elif not e.mocap.occluded:
                m = e.mocap
                w0, c0 = wall(), cpu()
                ekf.update_mocap(m.t_capture_s, m.p_world_m, m.q_wxyz)
                w1, c1 = wall(), cpu()
                rows["update"].append((w1 - w0, c1 - c0))
                if pending is not None:
                    rows["predict + update"].append((pending[0] + w1 - w0, pending[1] + c1 - c0))
                    pending = None
    finally:
        gc.enable()
    # Leave out the first second (initialization, first touches).
    first = {
        "predict": int(imu_rate_hz),
        "output": int(imu_rate_hz),
        "update": mocap_rate_hz,
        "predict + update": mocap_rate_hz,
    }
    out = {k: np.array(v[int(first[k]) :], dtype=float) / 1e3 for k, v in rows.items()}
    return out, ekf.counters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated flight time")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--imu-rate", type=float, default=500.0, help="IMU rate the EKF sees, Hz")
    ap.add_argument("--repropagation", choices=("linear", "exact", "both"), default="both")
    ap.add_argument("--repeat", type=int, default=1, help="runs per mode")
    args = ap.parse_args()
    sitl = default_sitl(**{"imu.rate_hz": args.imu_rate})
    events = sensor_events(args.seconds, args.seed, sitl)
    modes = ("linear", "exact") if args.repropagation == "both" else (args.repropagation,)
    print(
        f"EKF benchmark: {args.seconds:g} s, IMU {args.imu_rate:g} Hz, mocap {sitl.mocap.rate_hz:g} Hz "
        f"(latency {1e3 * sitl.mocap.latency_s:g} ms), seed {args.seed}"
    )
    for rep in range(args.repeat):
        for mode in modes:
            r, c = run(events, mode, args.imu_rate, sitl.mocap.rate_hz)
            steps = c.repropagated_steps / max(1, c.mocap["accepted"])
            print(
                f"\nrepropagation = {mode!r}, run {rep + 1}/{args.repeat}  ({steps:.1f} buffered samples "
                f"carried forward per pose, {c.mocap['accepted']} poses accepted, {c.mocap['gated']} gated)"
            )
            print(
                f"  machine: load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; "
                f"15x15 matmul reference {reference_us():.2f} us (median)"
            )
            table(r)


def table(r: dict[str, np.ndarray]) -> None:
    print(
        f"  {'call':<18} {'n':>6} {'wall median':>12} {'wall p95':>9} {'cpu median':>11} {'cpu p95':>8}  (us)"
    )
    for name, v in r.items():
        w, cp = v[:, 0], v[:, 1]
        print(
            f"  {name:<18} {len(v):>6} {np.median(w):>12.1f} {np.percentile(w, 95):>9.1f} "
            f"{np.median(cp):>11.1f} {np.percentile(cp, 95):>8.1f}"
        )


if __name__ == "__main__":
    main()
