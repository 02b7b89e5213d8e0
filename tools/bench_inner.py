"""Benchmark of the 500 Hz inner-loop tick (filters + INDI + tilt + allocation), NMPC excluded.

    .venv/bin/python tools/bench_inner.py [--ticks 5000] [--controller sim] [--vehicle sim_nominal]

The NMPC is replaced by a stand-in that returns a precomputed plan (a hover plan with small
accelerations), so the figures are the scheme's own cost. Reported per scheme/coupling:

* ``inner``: ticks on which the NMPC is not called (4 of every 5) -- the inner-loop tick the issue
  budgets (median <= 150 us);
* ``nmpc-tick``: ticks on which the (stand-in) NMPC is called, i.e. the scheme's overhead around a
  solve (wrench estimate, reference copy, plan checks), the solve itself excluded;
* the parts: the compiled inner step (filters, mass matrix, INDI, tilt, allocation: one call)
  with and without its output copy, the allocation's numeric API, ControlInput construction.

Sensor inputs are hover values with white noise (rotor speeds +-20 rad/s, accelerometer
+-0.3 m/s^2, gyro +-0.05 rad/s), so the allocation iterates as it would in flight.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.control.schemes import COUPLINGS, SCHEME_NAMES, ControlInput, Scheme
from dsam_companion.model.model import DSAMModel


@dataclasses.dataclass
class _Ref:
    F_hat: np.ndarray
    F_dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))  # disturbance model
    M_dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclasses.dataclass
class _Plan:
    u0: np.ndarray
    x_traj: np.ndarray
    ok: bool = True
    status: int = 0
    status_str: str = "success"
    fallback_used: str | None = None


class _PlanStandIn:
    def __init__(self, u0: np.ndarray, x0: np.ndarray, N: int, step_s: float):
        x = np.tile(x0, (N + 1, 1))
        k = np.arange(N + 1)[:, None] * step_s
        x[:, 3:6] += k * np.array([0.2, -0.1, 0.05])
        x[:, 10:13] += k * np.array([0.5, -0.3, 0.1])
        x[:, 15:17] += k * np.array([0.4, 0.0])
        self.plan = _Plan(u0, x)

    def solve(self, x0, ref):
        return self.plan


def _stats(ts_s: list[float]) -> str:
    a = np.asarray(ts_s) * 1e6
    return f"median {np.median(a):7.1f} us   p95 {np.percentile(a, 95):7.1f} us   (n={a.size})"


def _parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--controller", default="sim")
    ap.add_argument("--vehicle", default="sim_nominal")
    ap.add_argument("--seed", type=int, default=0)
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = _parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle(args.vehicle)
    controller = load_controller(args.controller)
    model = DSAMModel(vehicle)
    eta = np.array([0.3, 0.0])
    w_h = model.hover_rotor_speeds(eta)
    q0 = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, eta]
    x0 = np.r_[q0[0:3], np.zeros(3), q0[3:7], np.zeros(3), eta, np.zeros(2)]
    rng = np.random.default_rng(args.seed)
    n = args.ticks
    W = w_h + 20.0 * rng.standard_normal((n, 4))
    F = np.array([0.0, 0.0, vehicle.gravity_mps2]) + 0.3 * rng.standard_normal((n, 3))
    G = 0.05 * rng.standard_normal((n, 3))
    V = np.zeros((n, 8))
    V[:, 3:6] = G
    dt = 1.0 / controller.rates.inner_rate_hz
    print(
        f"inner-loop tick benchmark: {n} ticks per scheme, vehicle {vehicle.name}, controller {controller.name}"
    )

    # ControlInput construction (the runtime does it once per tick)
    t_ci = []
    for i in range(n):
        t = time.perf_counter()
        ControlInput(q0, V[i], F[i], G[i], W[i])
        t_ci.append(time.perf_counter() - t)
    print(f"  {'ControlInput(...)':28s} {_stats(t_ci)}")

    for name in SCHEME_NAMES:
        for coupling in COUPLINGS if name != "nmpc-ff" else ("whole-body",):
            nmpc = _PlanStandIn(np.r_[w_h, eta], x0, controller.nmpc.horizon_steps, controller.nmpc.step_s)
            scheme = Scheme(name, vehicle, controller, nmpc, lambda t_s: _Ref(np.zeros(3)), coupling=coupling)
            inputs = [ControlInput(q0, V[i], F[i], G[i], W[i]) for i in range(n)]
            for i in range(50):  # warm-up
                scheme.tick(i * dt, inputs[i])
            scheme.reset()
            inner, outer, iters = [], [], []
            for i in range(n):
                t = time.perf_counter()
                cmd = scheme.tick(i * dt, inputs[i])
                el = time.perf_counter() - t
                (outer if cmd.diagnostics.nmpc_solved else inner).append(el)
                if cmd.diagnostics.allocation is not None:
                    iters.append(cmd.diagnostics.allocation.iterations)
            label = f"{name} [{coupling}]" if name != "nmpc-ff" else name
            print(f"  {label:28s} inner     {_stats(inner)}")
            print(f"  {'':28s} nmpc-tick {_stats(outer)}")
            if iters:
                print(f"  {'':28s} Newton iterations: median {np.median(iters):.0f}, max {max(iters)}")

    # the parts
    scheme = Scheme("nmpc-ff-cindi", vehicle, controller, nmpc, lambda t_s: _Ref(np.zeros(3)))
    step, al = scheme.inner, scheme.allocator
    scheme.tick(0.0, inputs[0])  # a plan in the step's inputs
    t_s, t_c, t_a = [], [], []
    for i in range(n):
        t = time.perf_counter()
        step(commit=False)
        t_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        step._fast()
        t_c.append(time.perf_counter() - t)
        mu = model.rotors.G1_tilde @ (W[i] ** 2)
        t = time.perf_counter()
        al.allocate(mu, w_h)
        t_a.append(time.perf_counter() - t)
    kind = "compiled" if step.compiled else "CasADi VM"
    print(
        f"  {'part: InnerStep() call':28s} {_stats(t_s)}   ({kind}, {step.function.n_instructions()} operations)"
    )
    print(f"  {'part: its function alone':28s} {_stats(t_c)}")
    print(
        f"  {'part: NewtonAllocator API':28s} {_stats(t_a)}   (allocate(): the same expression, numeric API)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
