"""Benchmark of one NMPC-FF real-time iteration (issue 4: median <= 1.5 ms, p95 <= 2.5 ms).

    .venv/bin/python tools/bench_nmpc.py [--calls 1000] [--controller sim] [--vehicle sim_nominal]
                                         [--interpreted] [--warmup 50]

Flies the NMPC closed loop on its own discrete model along a figure-eight reference (thesis
eq. 5-1 shape, f_r = 0.2 Hz, 1 m amplitude, base at 1 m height, hover attitude and hover rotor
speeds as input reference), one solve per 10 ms NMPC period, and prints median / p95 / max of

* ``solve``: the whole :meth:`NmpcFF.solve` call, Python side included (validation, warm-start
  shift, buffers, status, result object);
* ``compiled``: the generated C function alone (linearisation + QP assembly + HPIPM + update),
  timed on the same inputs right after each solve.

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
    args = ap.parse_args(argv)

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


def _rk4_increment(nmpc, x, u, dt):
    f = nmpc.continuous_dynamics
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


if __name__ == "__main__":
    sys.exit(main())
