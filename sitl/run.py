"""The one loop that steps the plant, readable in one screen, and a recording driver on it.

    from sitl.run import fly, simulate
    ticks = fly(plant, step, n_ticks=500, dt_s=0.002)   # step(k, t_s) -> commands, or None: stop
    rec = simulate(plant, controller, duration_s=5.0, dt_s=0.002)
    rec.truth.q, rec.imu, rec.mocap ...

``controller(t_s, batch) -> (rotor_speed_cmd_rad_s, joint_cmd_rad)`` is called every ``dt_s``
with the sensor samples delivered since the last call (``SensorBatch``, ground truth included).

``python -m sitl.run [--sitl NAME] [--vehicle NAME] [--duration S]`` holds the plant at a point
with the test stabiliser (sitl.stabiliser) and prints what the sensors delivered: a smoke test
of a parameter set.
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .plant import Plant, SensorBatch, TruthLog
from .sensors import ImuSample, JointSample, MocapSample, RotorSample

Controller = Callable[[float, SensorBatch], tuple]
# step(k, t_s) -> (rotor_speed_cmd_rad_s, joint_cmd_rad) for tick k at t_s = k * dt_s; None stops
Step = Callable[[int, float], tuple | None]


def fly(plant: Plant, step: Step, n_ticks: int, dt_s: float) -> int:
    """Step ``plant`` ``n_ticks`` times by ``dt_s``, each with the commands ``step(k, k * dt_s)``
    returns (it reads the plant's sensors or truth itself); ``None`` ends the flight before that
    tick's step. Returns the number of ticks flown. Every driver of the plant outside the SITL's
    network server (the recording below, the experiments' in-process runners) flies this loop."""
    for k in range(n_ticks):
        cmd = step(k, k * dt_s)
        if cmd is None:
            return k
        plant.step(cmd[0], cmd[1], dt_s=dt_s)
    return n_ticks


@dataclass
class Recording:
    imu: list[ImuSample] = field(default_factory=list)
    mocap: list[MocapSample] = field(default_factory=list)
    joints: list[JointSample] = field(default_factory=list)
    rotors: list[RotorSample] = field(default_factory=list)
    truth_parts: list[TruthLog] = field(default_factory=list)
    commands_t_s: list[float] = field(default_factory=list)
    rotor_cmd_rad_s: list[np.ndarray] = field(default_factory=list)

    @property
    def truth(self) -> TruthLog:
        """All truth rows, concatenated."""
        names = [n for n, _ in TruthLog._COLS]
        return TruthLog(**{n: np.concatenate([getattr(p, n) for p in self.truth_parts]) for n in names})


def simulate(plant: Plant, controller: Controller, duration_s: float, dt_s: float) -> Recording:
    """Fly ``controller(t_s, batch)`` (the samples delivered since its last call) and record
    every sample and command."""
    rec = Recording()
    batch = [plant.sensors()]

    def take() -> None:  # the samples the last plant step delivered
        b = batch[0] = plant.sensors()
        rec.imu += b.imu
        rec.mocap += b.mocap
        rec.joints += b.joints
        rec.rotors += b.rotors
        rec.truth_parts.append(b.truth)

    def step(k: int, _t: float):
        if k > 0:
            take()
        t = plant.t_s
        w_cmd, j_cmd = controller(t, batch[0])
        rec.commands_t_s.append(t)
        rec.rotor_cmd_rad_s.append(np.asarray(w_cmd, dtype=float))
        return w_cmd, j_cmd

    if fly(plant, step, round(duration_s / dt_s), dt_s):
        take()
    return rec


def main(argv: list[str] | None = None) -> int:
    from dsam_companion.config.core import ParameterWarning
    from dsam_companion.config.sitl import load_sitl
    from dsam_companion.config.vehicle import load_vehicle

    from .stabiliser import HoldStabiliser

    ap = argparse.ArgumentParser(description="Hold the SITL plant at a point and summarise its sensors.")
    ap.add_argument("--sitl", default="default")
    ap.add_argument("--vehicle", default="sim_nominal")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle(args.vehicle)
    plant = Plant(vehicle, load_sitl(args.sitl), seed=args.seed)
    plant.reset(np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    st = HoldStabiliser(plant, [0.0, 0.0, 1.0])
    rec = simulate(plant, lambda t, b: (st.command(), (0.0, 0.0)), args.duration, 0.002)
    tr = rec.truth
    print(f"sitl={args.sitl} vehicle={args.vehicle} t={plant.t_s:.3f} s")
    print(f"  imu {len(rec.imu)}  mocap {len(rec.mocap)} (occluded {sum(s.occluded for s in rec.mocap)})")
    print(f"  joints {len(rec.joints)}  rotors {len(rec.rotors)}  truth rows {len(tr)}")
    print(f"  base drift {np.linalg.norm(tr.q[-1, 0:3] - [0, 0, 1.0]) * 1e3:.2f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
