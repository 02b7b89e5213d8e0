"""Benchmark of the error-state EKF on the SITL sensor stream (median / p95, microseconds).

The sensor events (IMU at ``--imu-rate``, 120 Hz mocap with 10 ms latency and 1 ms jitter,
params/sitl/default.toml) are generated first by the SITL sensor models on an analytic eight
(the trajectory of the EKF tests: a 0.2 Hz figure eight with a vertical oscillation and a
sinusoidal ZYX attitude, up to about 1.4 m/s and 25 deg of tilt); only the EKF calls are timed, each call individually, both as wall time
(``perf_counter_ns``) and as the thread's CPU time (``thread_time_ns``, which leaves out time
the scheduler gave to other processes on this shared machine):

* predict           ``predict`` on a tick without a pose (propagation + covariance)
* update            ``update_mocap`` (delayed update: back to the capture time, gate, update,
                    carry forward to the newest sample through the buffer)
* predict + update  the sum of both on a tick that has a pose (what the control loop pays then)
* output            ``output()`` (copies for the controller)

The companion receives the IMU at 500 Hz over MAVLink, the default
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
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from dsam_companion.config.core import vary
from dsam_companion.config.estimation import load_estimation
from dsam_companion.config.sitl import SitlParams, load_sitl
from dsam_companion.estimation.ekf import ErrorStateEkf
from sitl.sensors import ImuModel, MocapModel

GRAVITY = 9.81
W_EIGHT = 2.0 * np.pi * 0.2  # rad/s
A_X, A_Y, Z0, A_Z, W_Z = 1.0, 1.0, 1.0, 0.2, 0.9
# ZYX Euler angle sinusoids (amplitude rad, rad/s, phase rad): angle(t) = sum a sin(w t + phase)
YAW = ((0.5, 0.5, 0.0), (0.1, 2.1, 1.0))
PITCH = ((0.15, 1.3, 0.4), (0.05, 3.1, 0.0))
ROLL = ((0.2, 1.7, 0.0), (0.05, 2.9, 0.3))


def _angle(terms, t):
    return (
        sum(a * np.sin(w * t + ph) for a, w, ph in terms),
        sum(a * w * np.cos(w * t + ph) for a, w, ph in terms),
    )


def eight(t: np.ndarray):
    """(p, a (world), R_IB, q_IB [w, x, y, z], omega_body) of the analytic eight at times t."""
    w, wz = W_EIGHT, W_Z
    p = np.stack([A_X * np.sin(w * t), 0.5 * A_Y * np.sin(2 * w * t), Z0 + A_Z * np.sin(wz * t)], -1)
    a = np.stack(
        [-A_X * w**2 * np.sin(w * t), -2 * A_Y * w**2 * np.sin(2 * w * t), -A_Z * wz**2 * np.sin(wz * t)], -1
    )
    (yaw, yd), (th, thd), (ph, phd) = _angle(YAW, t), _angle(PITCH, t), _angle(ROLL, t)
    rot = Rotation.from_euler("ZYX", np.stack([yaw, th, ph], -1))
    omega = np.stack(
        [
            phd - yd * np.sin(th),
            thd * np.cos(ph) + yd * np.sin(ph) * np.cos(th),
            -thd * np.sin(ph) + yd * np.cos(ph) * np.cos(th),
        ],
        -1,
    )
    return p, a, rot.as_matrix(), rot.as_quat()[:, [3, 0, 1, 2]], omega


@dataclass
class Event:
    """One sensor event in arrival order: an IMU sample or a mocap frame."""

    t_s: float
    imu: object | None = None
    mocap: object | None = None


def default_sitl(**changes) -> SitlParams:
    return vary(load_sitl("default"), **changes) if changes else load_sitl("default")


def sensor_events(duration_s: float, seed: int, sitl: SitlParams) -> list[Event]:
    """The SITL IMU and mocap models on the eight, in the order the companion would receive them
    (IMU measured at every physics step, mocap at its capture times)."""
    rng = np.random.default_rng(seed)
    imu = ImuModel(sitl.imu, np.random.default_rng(rng.integers(2**63)))
    moc = MocapModel(sitl.mocap, np.random.default_rng(rng.integers(2**63)))
    dt = 1.0 / sitl.imu.rate_hz
    n = int(round(duration_s / dt))
    t_phys = np.arange(n) * dt
    p, a, R, q, omega = eight(t_phys)
    t_caps = np.arange(int(duration_s * sitl.mocap.rate_hz) + 2) / sitl.mocap.rate_hz
    p_cap, _, _, q_cap, _ = eight(t_caps)
    events: list[Event] = []
    imu_queue: list[Event] = []
    j_cap = 0
    for k in range(n):
        now = t_phys[k]
        arrived = []
        while j_cap < len(t_caps) and t_caps[j_cap] <= now + 1e-12:
            arrived += moc.measure(t_caps[j_cap], p_cap[j_cap], q_cap[j_cap])
            j_cap += 1
        arrived += moc.measure(now, p[k], q[k])
        s = imu.measure(now, R[k], omega[k], a[k], GRAVITY)
        imu_queue.append(Event(s.t_s, imu=s))
        due = [Event(m.t_arrival_s, mocap=m) for m in arrived]
        while imu_queue and imu_queue[0].t_s <= now + 1e-12:
            due.append(imu_queue.pop(0))
        due.sort(key=lambda e: (e.t_s, e.mocap is not None))
        events += due
    return events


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
