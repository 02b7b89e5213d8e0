"""Experiment parameter set (``params/experiments/*.toml``): which vehicle model, controller
tuning and SITL world a run uses, the reference trajectory, the scheme options and the metric
windows. One file per experiment of thesis Chapter 5; sweeps list values for dotted keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .core import ParamsBase, load_params, param_error, resolve_param_file, section, spec

SCHEMES = ("nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi")
TRAJECTORY_KINDS = ("eight", "hover", "surface_writing", "blackboard_line", "fixed_end_effector")
COUPLING = ("whole-body", "decoupled")


@dataclass(frozen=True)
class TrajectorySpec(ParamsBase):
    _section: ClassVar[str] = "trajectory"
    kind: str = spec(
        "str", choices=TRAJECTORY_KINDS, doc="a function of dsam_companion.reference.trajectories"
    )
    args: dict = spec("table", doc="its keyword arguments (checked against the function's signature)")


@dataclass(frozen=True)
class SchemeOptions(ParamsBase):
    _section: ClassVar[str] = "scheme"
    coupling: str = spec(
        "str", choices=COUPLING, doc="whole-body (4-41, 4-50) or decoupled (4-48, 4-54) INDI"
    )
    force_in_dynamics: bool = spec("bool", doc="NMPC: reference contact force in the dynamics (4-9)")
    force_in_cost: bool = spec("bool", doc="NMPC: contact-force term in the cost (4-6, 4-28); false = noFF")
    state_feedback: str = spec(
        "str",
        choices=("truth",),
        doc="the in-process runner feeds back the plant's true state; the EKF in the loop is the "
        "companion's (dsam-sim loopback, experiments.core_loop.fly_core)",
    )
    arm_correction: bool = spec("bool", doc="CINDI: the eta1 correction (4-62 as adapted; false = ablation)")
    consistent_nmpc_state: bool = spec("bool", doc="CINDI: NMPC re-solved without the position INDI's tilt")
    joint_command: str = spec(
        "str",
        choices=("planned_position", "pd_reference"),
        doc="servo goal: the plan's position or 4-13's eta_r",
    )


@dataclass(frozen=True)
class MetricOptions(ParamsBase):
    _section: ClassVar[str] = "metrics"
    t_eval_start_s: float = spec("float", ge=0.0, unit="s", doc="metrics ignore samples before this time")
    contact_transient_s: float = spec(
        "float", ge=0.0, unit="s", doc="force metrics start this long after first contact"
    )


@dataclass(frozen=True)
class ExperimentParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str", doc="one line, shown by `dsam-sim list`")
    vehicle: str = spec("str", doc="the controller's vehicle model (params/vehicle/)")
    controller: str = spec("str", doc="controller tuning (params/controller/)")
    sitl: str = spec("str", doc="plant world, sensors and mismatch (params/sitl/)")
    duration_s: float = spec("float", gt=0.0, le=600.0, unit="s")
    default_scheme: str = spec("str", choices=SCHEMES)
    seed: int = spec("int", ge=0)
    trajectory: TrajectorySpec = section()
    scheme: SchemeOptions = section()
    metrics: MetricOptions = section()
    sweep: dict = spec("table", doc="dotted key -> list of values; the cases are their cartesian product")

    def check(self) -> None:
        for key, values in self.sweep.items():
            head = key.split(".")[0]
            if head not in ("trajectory", "scheme", "controller", "default_scheme"):
                raise param_error(
                    f"sweep.{key}", "may only vary trajectory.args.*, scheme.*, controller or default_scheme"
                )
            if not isinstance(values, tuple) or len(values) == 0:
                raise param_error(f"sweep.{key}", "must be a non-empty list of values")


def load_experiment(name_or_path: str | Path) -> ExperimentParams:
    """Load ``params/experiments/<name>.toml`` (or a path)."""
    return load_params(ExperimentParams, resolve_param_file("experiments", name_or_path))
