"""The flight record of one closed-loop run: ground truth beside references and commands, one
row per inner-loop tick. Written to ``record.npz`` (numpy) by every run, in-process or loopback.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# name -> (shape per row, unit / meaning)
CHANNELS: dict[str, tuple[tuple[int, ...], str]] = {
    "t_s": ((), "s, simulation time"),
    "p_b_world_m": ((3,), "m, true base position"),
    "q_IB_wxyz": ((4,), "true base attitude"),
    "eta_rad": ((2,), "rad, true joint angles"),
    "p_e_world_m": ((3,), "m, true end-effector position"),
    "n_e_world": ((3,), "true end-effector direction (x axis of E)"),
    "p_e_ref_world_m": ((3,), "m, reference end-effector position"),
    "n_e_ref_world": ((3,), "reference end-effector direction"),
    "f_n_ref_n": ((), "N, reference normal force magnitude"),
    "contact_indicator_ref": ((), "i_c of the reference (4-8)"),
    "f_normal_world_n": ((3,), "N, true contact normal force on the vehicle"),
    "f_friction_world_n": ((3,), "N, true friction force on the vehicle"),
    "f_disturbance_world_n": ((3,), "N, disturbance force applied to the base"),
    "rotor_cmd_rad_s": ((4,), "rad/s, commanded rotor speeds"),
    "rotor_speed_rad_s": ((4,), "rad/s, true rotor speeds"),
    "joint_cmd_rad": ((2,), "rad, commanded joint positions"),
    "nmpc_ok": ((), "1 when the last NMPC solve succeeded"),
    "f_ext_est_world_n": ((3,), "N, the controller's external-force estimate"),
}


@dataclass
class FlightRecord:
    """Append rows with :meth:`append`; :meth:`arrays` stacks them."""

    rows: dict[str, list] = field(default_factory=lambda: {k: [] for k in CHANNELS})
    meta: dict = field(default_factory=dict)

    def append(self, **values) -> None:
        missing = set(CHANNELS) - set(values)
        extra = set(values) - set(CHANNELS)
        if missing or extra:
            raise ValueError(f"record row: missing {sorted(missing)}, unknown {sorted(extra)}")
        for k, v in values.items():
            self.rows[k].append(np.asarray(v, dtype=float))

    def __len__(self) -> int:
        return len(self.rows["t_s"])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, (shape, _) in CHANNELS.items():
            out[k] = (
                np.array(self.rows[k], dtype=float).reshape((len(self), *shape))
                if self.rows[k]
                else np.zeros((0, *shape))
            )
        return out

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path, **self.arrays(), **{f"meta__{k}": np.asarray(str(v)) for k, v in self.meta.items()}
        )
        return path


def load_record(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


__all__ = ["CHANNELS", "FlightRecord", "load_record"]
