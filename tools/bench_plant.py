"""Benchmark of the SITL plant: wall-clock time per step and real-time factor.

    .venv/bin/python tools/bench_plant.py [--duration 4] [--repeats 3] [--dt 0.002]

Scenarios (plant time only; the stabiliser that holds the plant in contact is timed apart):
  free_flight     hover at the plant's own hover rotor speeds, arm forward, default sensors
  contact         the end effector pushed against the vertical whiteboard (about 1.3 N) and
                  held there by sitl.stabiliser.HoldStabiliser (sticking contact)
  contact_sliding the same, the base sliding along the wall at about 0.25 m/s

For each scenario and repeat it prints the median and 95th percentile of the wall-clock time of
one ``plant.step(..., dt)`` call, divided by the physics steps it covers, and three real-time
factors: simulated time / total plant wall time (``RTF wall``), the same from the median step
(``RTF med``, insensitive to the other processes preempting us), and simulated time / the CPU
time this thread spent in the plant (``RTF cpu``). The machine is shared: run it a few times.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from sitl.plant import Plant
from sitl.stabiliser import HoldStabiliser


def _vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def free_flight(duration_s: float, dt_s: float) -> tuple[np.ndarray, float, int, float]:
    plant = Plant(_vehicle(), load_sitl("default"), seed=1)
    plant.reset(np.array([0, 0, 1.0, 1, 0, 0, 0, 0.2, 0.0]))
    w = plant.hover_rotor_speeds()
    n = round(duration_s / dt_s)
    times = np.empty(n)
    cpu = 0.0
    for k in range(n):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        plant.step(w, (0.2, 0.0), dt_s)
        times[k] = time.perf_counter() - t0
        cpu += time.thread_time() - c0
        plant.sensors()
    return times, cpu, round(dt_s / plant.h), float(np.linalg.norm(plant.state.q[0:3] - [0, 0, 1.0]))


def contact(duration_s: float, dt_s: float, slide_mps: float = 0.0) -> tuple[np.ndarray, float, int, float]:
    plant = Plant(_vehicle(), load_sitl("whiteboard_vertical"), seed=1)
    yaw = math.pi / 2
    q0 = np.array([0, 0.70, 1.0, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2), 0, 0])
    plant.reset(q0)
    st = HoldStabiliser(
        plant, q0[0:3], yaw, kp_per_s2=(4, 0, 6), kd_per_s=(3, 2, 4), force_ff_world_n=(0, 1.0, 0)
    )
    for _ in range(round(1.5 / dt_s)):  # approach and settle (not timed)
        plant.step(st.command(), (0.0, 0.0), dt_s)
        plant.sensors()
    n = round(duration_s / dt_s)
    times = np.empty(n)
    cpu = 0.0
    fn = []
    for k in range(n):
        st.p_ref[0] = q0[0] + slide_mps * k * dt_s
        w = st.command()
        c0 = time.thread_time()
        t1 = time.perf_counter()
        plant.step(w, (0.0, 0.0), dt_s)
        times[k] = time.perf_counter() - t1
        cpu += time.thread_time() - c0
        plant.sensors()
        fn.append(plant.state.contact.normal_force_world_n[1])
    in_contact = float(np.mean(np.abs(fn) > 0.0))
    return times, cpu, round(dt_s / plant.h), in_contact


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.002, help="plant.step dt_s (the controller period)")
    args = ap.parse_args()
    print(f"plant.step(dt={args.dt * 1e3:g} ms), {args.duration:g} s simulated per run")
    print(
        f"{'scenario':16s} {'run':>3s} {'median us/phys-step':>20s} {'p95 us/phys-step':>17s} "
        f"{'RTF wall':>9s} {'RTF med':>8s} {'RTF cpu':>8s}  note"
    )
    scen = {
        "free_flight": lambda: free_flight(args.duration, args.dt),
        "contact": lambda: contact(args.duration, args.dt),
        "contact_sliding": lambda: contact(args.duration, args.dt, slide_mps=0.25),
    }
    for name, fn in scen.items():
        rtfs, meds, cpus = [], [], []
        for r in range(args.repeats):
            times, cpu, per, extra = fn()
            per_step = times / per * 1e6
            rtf = args.duration / float(np.sum(times))
            med = args.dt / float(np.median(times))
            rtf_cpu = args.duration / cpu if cpu > 0.0 else float("nan")
            rtfs.append(rtf)
            meds.append(med)
            cpus.append(rtf_cpu)
            if name == "free_flight":
                note = f"drift {extra * 1e3:.2f} mm"
            else:
                note = f"in contact {extra * 100:.0f} % of calls"
            print(
                f"{name:16s} {r:3d} {np.median(per_step):20.1f} {np.percentile(per_step, 95):17.1f} "
                f"{rtf:9.1f} {med:8.1f} {rtf_cpu:8.1f}  {note}"
            )
        print(
            f"{name:16s} over runs (median): RTF wall {np.median(rtfs):.1f}x, "
            f"RTF med {np.median(meds):.1f}x, RTF cpu {np.median(cpus):.1f}x"
        )


if __name__ == "__main__":
    main()
