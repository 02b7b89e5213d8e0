"""Benchmark of one NMPC-FF real-time iteration (target: median <= 1.5 ms, p95 <= 2.5 ms).

    .venv/bin/python tools/bench_nmpc.py [--calls 1000] [--controller sim] [--vehicle sim_nominal]
                                         [--interpreted] [--warmup 50]
    .venv/bin/python tools/bench_nmpc.py --flight [--flight-scheme nmpc-ff-cindi] [--flight-s 20]
                                         [--repeats 3]

Flies the NMPC closed loop on its own discrete model along a figure-eight reference (thesis
eq. 5-1 shape, f_r = 0.2 Hz, 1 m amplitude, base at 1 m height, hover attitude and hover rotor
speeds as input reference), one solve per 10 ms NMPC period, and prints median / p95 / max of

* ``solve``: the whole :meth:`NmpcFF.solve` call, Python side included (validation, warm-start
  shift, buffers, status, result object);
* ``compiled``: the generated C function alone (linearisation + QP assembly + HPIPM + update),
  timed on the same inputs right after each solve.

``--flight`` instead flies an in-process closed loop (target: a 20 s NMPC-FF-CINDI
flight at >= 2x real time): ``experiments.runner.run_closed_loop`` -- SITL plant (default preset, 1 kHz
physics, sensors), the scheme at 500 Hz with the NMPC at 100 Hz, ground-truth feedback -- along
the 1 m eight (5-1, 0.2 Hz), ``--repeats`` times, and prints the wall time and the real-time
factor (simulated / wall seconds) of each flight, their median and minimum, and the same by the
process's CPU time (what the flight costs, whatever else the machine runs).

The compiled library comes from the cache (``$DSAM_CACHE_DIR`` or ~/.cache/dsam_companion); the
first run compiles it (tens of seconds). The machine's load matters: run it more than once.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np


def eight_reference(nmpc, t0: float):
    """Stage references of a figure eight starting at time t0."""
    from dsam_companion.control.nmpc import NmpcReference

    N, dt = nmpc.N, nmpc.step_s
    w = 2.0 * np.pi * 0.2
    t = t0 + dt * np.arange(N + 1)
    x_ref = np.tile(nmpc.hover_state(), (N + 1, 1))
    x_ref[:, 0] = np.sin(w * t)
    x_ref[:, 1] = np.cos(w * t) * np.sin(w * t)
    x_ref[:, 3] = w * np.cos(w * t)
    x_ref[:, 4] = w * np.cos(2.0 * w * t)
    ref = NmpcReference.stationary(nmpc, nmpc.hover_state())
    ref.x_ref = x_ref
    p_e0, _ = nmpc.ee_position_direction(nmpc.hover_state(position=(0.0, 0.0, 0.0)))
    ref.p_E_ref = x_ref[:, 0:3] + p_e0
    return ref


def stats_ms(a) -> str:
    a = np.asarray(a) * 1e3
    return f"median {np.median(a):7.3f} ms   p95 {np.percentile(a, 95):7.3f} ms   max {np.max(a):7.3f} ms"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=1000, help="timed RTI calls (>= 500 recommended)")
    ap.add_argument("--warmup", type=int, default=50, help="untimed calls first")
    ap.add_argument("--controller", default="sim")
    ap.add_argument("--vehicle", default="sim_nominal")
    ap.add_argument("--interpreted", action="store_true", help="CasADi virtual machine instead of C")
    ap.add_argument("--flight", action="store_true", help="real-time factor of an in-process flight")
    ap.add_argument("--flight-scheme", default="nmpc-ff-cindi")
    ap.add_argument("--flight-s", type=float, default=20.0, help="simulated seconds per flight")
    ap.add_argument("--repeats", type=int, default=3, help="flights (--flight)")
    args = ap.parse_args(argv)
    if args.flight:
        return flight(args)

    from dsam_companion.config.controller import load_controller
    from dsam_companion.config.core import ParameterWarning
    from dsam_companion.config.vehicle import load_vehicle
    from dsam_companion.control.nmpc import NmpcFF

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle(args.vehicle)
    controller = load_controller(args.controller)
    t_build = time.perf_counter()
    nmpc = NmpcFF(vehicle, controller, codegen=not args.interpreted, deadline_s=1.0)
    t_build = time.perf_counter() - t_build
    period = 1.0 / controller.rates.nmpc_rate_hz

    x = nmpc.hover_state()
    t_sim = 0.0
    solve_s, compiled_s, rerun_s, ipm_iters, fails = [], [], [], [], 0
    for k in range(args.warmup + args.calls):
        ref = eight_reference(nmpc, t_sim)
        sol = nmpc.solve(x, ref)
        if k >= args.warmup:
            solve_s.append(sol.solve_time_s)
            ipm_iters.append(sol.iterations)
            fails += not sol.ok
            if nmpc.codegen:
                compiled_s.append(nmpc.last_compiled_call_s)  # the C call inside that solve
                rerun_s.append(nmpc.time_compiled_step())  # the same call again, caches warm
        # advance the model one NMPC period with the first input (sub-stepped RK4 of f_d's ODE)
        u = sol.u0
        for _ in range(5):
            x = x + _rk4_increment(nmpc, x, u, period / 5)
            x[6:10] /= np.linalg.norm(x[6:10])
        t_sim += period

    print(
        f"NMPC-FF RTI benchmark: {args.vehicle} / {args.controller}, N={nmpc.N}, step={nmpc.step_s} s, "
        f"{'interpreted' if args.interpreted else 'compiled C (gcc -O1) + HPIPM'}, pid {os.getpid()}"
    )
    print(
        f"build (from cache if present): {t_build:.2f} s   calls: {args.calls}   "
        f"failed/fallback steps: {fails}   IPM iterations: median {np.median(ipm_iters):.0f}, "
        f"max {np.max(ipm_iters)}"
    )
    print(f"solve() incl. Python : {stats_ms(solve_s)}")
    if compiled_s:
        print(f"compiled call alone  : {stats_ms(compiled_s)}   (inside solve)")
        print(f"compiled call, rerun : {stats_ms(rerun_s)}   (same inputs again, caches warm)")
    try:
        load = os.getloadavg()
        print(f"load average: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    except OSError:
        pass
    return 0


def flight(args) -> int:
    from dsam_companion.config.controller import load_controller
    from dsam_companion.config.sitl import load_sitl
    from dsam_companion.reference import build_reference, trajectories
    from experiments.runner import quiet_load_vehicle, run_closed_loop

    vehicle = quiet_load_vehicle(args.vehicle)
    controller = load_controller(args.controller)
    sitl = load_sitl("default")
    a = controller.arm_model
    horizon_s = controller.nmpc.horizon_steps * controller.nmpc.step_s
    reference = build_reference(
        trajectories.eight(duration_s=args.flight_s),
        vehicle,
        args.flight_s + horizon_s + 0.1,
        transition_width_m=controller.contact.transition_width_m,
        arm_model_gains=(a.kp_arm_per_s2, a.kd_arm_per_s),
    )
    print(
        f"in-process closed-loop flight: {args.flight_scheme}, {args.flight_s:g} s eight, SITL default, "
        f"{args.vehicle} / {args.controller}, pid {os.getpid()}"
    )
    rtf, rtf_cpu = [], []
    for i in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        rec, diverged, scheme = run_closed_loop(
            scheme_name=args.flight_scheme,
            vehicle=vehicle,
            controller=controller,
            sitl=sitl,
            reference=reference,
            duration_s=args.flight_s,
        )
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        sim_s = float(rec.arrays()["t_s"][-1]) + 1.0 / controller.rates.inner_rate_hz
        rtf.append(sim_s / wall)
        rtf_cpu.append(sim_s / cpu)
        print(
            f"  flight {i + 1}: {sim_s:.2f} s simulated in {wall:.2f} s wall -> {rtf[-1]:.2f}x real time"
            f" ({cpu:.2f} s CPU -> {rtf_cpu[-1]:.2f}x)"
            f"{'  (DIVERGED)' if diverged else ''}   NMPC solves {scheme.n_nmpc_solves}   "
            f"load {os.getloadavg()[0]:.2f}"
        )
    print(f"real-time factor: median {np.median(rtf):.2f}x   min {np.min(rtf):.2f}x   (target >= 2x)")
    print(f"by CPU time     : median {np.median(rtf_cpu):.2f}x   (this process only; less load-dependent)")
    return 0


def _rk4_increment(nmpc, x, u, dt):
    f = nmpc.continuous_dynamics
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


if __name__ == "__main__":
    sys.exit(main())
