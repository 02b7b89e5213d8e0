"""A plain simulation loop around the plant, readable in one screen.

    from sitl.run import simulate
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
    rec = Recording()
    n = round(duration_s / dt_s)
    batch = plant.sensors()
    for _ in range(n):
        t = plant.t_s
        w_cmd, j_cmd = controller(t, batch)
        rec.commands_t_s.append(t)
        rec.rotor_cmd_rad_s.append(np.asarray(w_cmd, dtype=float))
        plant.step(w_cmd, j_cmd, dt_s)
        batch = plant.sensors()
        rec.imu += batch.imu
        rec.mocap += batch.mocap
        rec.joints += batch.joints
        rec.rotors += batch.rotors
        rec.truth_parts.append(batch.truth)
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
