"""Benchmark of the error-state EKF on the SITL sensor stream (median / p95, microseconds).

The sensor events (1 kHz IMU, 120 Hz mocap with 10 ms latency, params/sitl/default.toml) are
generated first by the SITL sensor models on the analytic eight of the EKF tests; only the
EKF calls are timed (``time.perf_counter_ns`` around each call):

* predict           ``predict`` on a tick without a pose (propagation + covariance)
* update            ``update_mocap`` (delayed update: back to the capture time, gate, filterpy
                    update, carry forward to the newest sample through the buffer)
* predict + update  the sum of both on a tick that has a pose (what the control loop pays then)
* output            ``output()`` (copies for the controller)

Usage: ``python tools/bench_ekf.py [--seconds 20] [--repropagation linear|exact|both]``
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for the test trajectory

from dsam_companion.config.core import vary  # noqa: E402
from dsam_companion.config.estimation import load_estimation  # noqa: E402
from dsam_companion.estimation.ekf import ErrorStateEkf  # noqa: E402
from tests.estimation.test_ekf_trajectory import GRAVITY, sensor_events  # noqa: E402


def run(events, mode: str) -> dict[str, np.ndarray]:
    est = vary(load_estimation("default"), **{"buffer.repropagation": mode})
    ekf = ErrorStateEkf(est, GRAVITY)
    clock = time.perf_counter_ns
    pred, upd, both, out = [], [], [], []
    pending_pred = None  # predict time of the current tick, until we know whether a pose follows
    gc.disable()
    try:
        for e in events:
            if e.imu is not None:
                if pending_pred is not None:
                    pred.append(pending_pred)
                s = e.imu
                t0 = clock()
                ekf.predict(s.t_s, s.gyro_rad_s_body, s.specific_force_mps2_body)
                t1 = clock()
                o = ekf.output()
                t2 = clock()
                del o
                pending_pred = t1 - t0
                out.append(t2 - t1)
            elif not e.mocap.occluded:
                m = e.mocap
                t0 = clock()
                ekf.update_mocap(m.t_capture_s, m.p_world_m, m.q_wxyz)
                t1 = clock()
                upd.append(t1 - t0)
                if pending_pred is not None:
                    both.append(pending_pred + (t1 - t0))
                    pending_pred = None
    finally:
        gc.enable()
    # The first second contains initialization and first-touch effects: leave it out.
    skip = 1000
    return {
        "predict": np.array(pred[skip:]) / 1e3,
        "update": np.array(upd[120:]) / 1e3,
        "predict + update": np.array(both[120:]) / 1e3,
        "output": np.array(out[skip:]) / 1e3,
        "_counters": ekf.counters,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated flight time")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repropagation", choices=("linear", "exact", "both"), default="both")
    args = ap.parse_args()
    events = sensor_events(args.seconds, args.seed)
    modes = ("linear", "exact") if args.repropagation == "both" else (args.repropagation,)
    print(f"EKF benchmark: {args.seconds:g} s of 1 kHz IMU + 120 Hz mocap (10 ms latency), seed {args.seed}")
    for mode in modes:
        r = run(events, mode)
        c = r.pop("_counters")
        steps = c.repropagated_steps / max(1, c.mocap["accepted"])
        print(f"\nrepropagation = {mode!r}  (mean {steps:.1f} buffered samples carried forward per pose)")
        print(f"  {'call':<18} {'n':>6} {'median us':>10} {'p95 us':>9} {'max us':>9}")
        for name, v in r.items():
            print(
                f"  {name:<18} {len(v):>6} {np.median(v):>10.1f} {np.percentile(v, 95):>9.1f} {v.max():>9.1f}"
            )


if __name__ == "__main__":
    main()
