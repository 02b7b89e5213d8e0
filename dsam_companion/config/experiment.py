"""Experiment parameter set (``params/experiments/*.toml``): which vehicle model, controller
tuning and SITL world a run uses, the reference trajectory, the scheme options and the metric
windows. One file per experiment of thesis Chapter 5; sweeps list values for dotted keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from .controller import SCHEME_NAMES, ControllerParams, SchemeKind
from .core import ParameterError, ParamsBase, load_params, param_error, section, spec
from .search import resolve_param_file

SCHEMES = SCHEME_NAMES
TRAJECTORY_KINDS = (
    "eight",
    "hover",
    "surface_writing",
    "blackboard_line",
    "fixed_end_effector",
    "arm_swing",
)
COUPLING = ("whole-body", "decoupled")
JOINT_COMMANDS = ("planned_position", "pd_reference")
STATE_FEEDBACK = ("truth", "estimate")
SERVO_LEAD_S = 0.04
"""Default servo lead: the joint goal is the plan's position this far ahead (plus one inner
period). A Dynamixel-like position servo follows its goal about one position-loop time constant
late (the SITL's: 1/25 s); fed the plan's current position it runs that much behind the plan, and
the NMPC, whose arm model 4-13 knows nothing of that, replans around an arm that is always late."""


@dataclass(frozen=True)
class PlanSchedule:
    """When an NMPC solve runs relative to the tick's command and from which tick its plan is
    flown (:mod:`dsam_companion.control.schedule`).

    ``after_command``: the NMPC tick's command comes from the plan in use and the solve runs in
    ``Scheme.finish_tick`` (the real-time iteration's feedback / preparation split; the companion).
    ``delay_ticks`` = d: the plan is flown from d ticks after the tick whose state it starts from;
    d > 1 (needs ``after_command``) runs the solve in the background meanwhile.
    ``wait_for_plan``: a background plan not done when due is waited for (deterministic); False
    (the companion in real time): it is taken at the first tick that finds it done."""

    after_command: bool = False
    delay_ticks: int = 1
    wait_for_plan: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "after_command", bool(self.after_command))
        object.__setattr__(self, "wait_for_plan", bool(self.wait_for_plan))
        d = self.delay_ticks
        if not (isinstance(d, int) and not isinstance(d, bool) and d >= 1):
            raise ValueError(f"delay_ticks must be an integer >= 1, got {d!r}")
        if d > 1 and not self.after_command:
            raise ValueError("delay_ticks > 1 needs after_command=True")

    def check(self, controller: ControllerParams) -> None:
        """ValueError unless the plan is due within one NMPC period."""
        n = controller.rates.inner_ticks_per_nmpc
        if self.delay_ticks > n:
            raise ValueError(f"delay_ticks must be an integer in [1, {n}], got {self.delay_ticks!r}")


@dataclass(frozen=True)
class SchemeVariant:
    """Everything that selects a variant of a scheme (the thesis's ablations and this
    implementation's documented departures, ``docs/thesis-deviations.md``), passed whole to
    ``control.schemes.Scheme`` / ``build_scheme``. An experiment's ``[scheme]`` section gives one
    (:meth:`SchemeOptions.variant`); the defaults are the tuned configuration.

    * ``coupling``: "whole-body" (4-41, 4-50) or "decoupled" (4-48, 4-54) INDI, both layers.
    * ``arm_correction`` (NMPC-FF-CINDI): correct the joint goal for the tilt the position INDI
      adds; False is the ablation.
    * ``joint_command``: the servo goal, "planned_position" (the plan's joint angle
      ``servo_lead_s`` ahead) or "pd_reference" (the set point eta_r of the PD arm model 4-13).
    * ``consistent_nmpc_state`` (NMPC-FF-CINDI): the NMPC plans for the vehicle without the
      position INDI's disturbance tilt; False is the thesis as printed.
    * ``disturbance_tilt_time_constant_s``, ``servo_time_constant_s``: first-order lags of that
      tilt and of the part of the joint correction the servo has realised.
    * ``disturbance_model``: the NMPC predicts with the estimated external wrench (offset-free
      NMPC); None: as the controller's ``nmpc.disturbance_model_schemes`` lists.
    * ``force_in_dynamics`` / ``force_in_cost``: the NMPC's contact-force ablations of 5-1-4
      (used where ``build_scheme`` builds the NMPC).
    * ``schedule``: :class:`PlanSchedule`."""

    coupling: str = "whole-body"
    arm_correction: bool = True
    joint_command: str = "planned_position"
    consistent_nmpc_state: bool = True
    disturbance_tilt_time_constant_s: float = 0.05
    servo_time_constant_s: float = 0.05
    servo_lead_s: float = SERVO_LEAD_S
    disturbance_model: bool | None = None
    force_in_dynamics: bool = True
    force_in_cost: bool = True
    schedule: PlanSchedule = field(default_factory=PlanSchedule)

    def __post_init__(self) -> None:
        if self.coupling not in COUPLING:
            raise ValueError(f"unknown coupling {self.coupling!r}; choose one of {list(COUPLING)}")
        if self.joint_command not in JOINT_COMMANDS:
            raise ValueError(
                f"unknown joint_command {self.joint_command!r}; choose one of {list(JOINT_COMMANDS)}"
            )
        if not isinstance(self.schedule, PlanSchedule):
            raise TypeError(f"schedule must be a PlanSchedule, got {type(self.schedule).__name__}")
        for name in ("arm_correction", "consistent_nmpc_state", "force_in_dynamics", "force_in_cost"):
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in ("disturbance_tilt_time_constant_s", "servo_time_constant_s", "servo_lead_s"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.disturbance_model is not None:
            object.__setattr__(self, "disturbance_model", bool(self.disturbance_model))

    def check(self, controller: ControllerParams) -> None:
        """ValueError unless the variant fits ``controller``'s NMPC horizon and rates."""
        step_s, n = controller.nmpc.step_s, controller.nmpc.horizon_steps
        if not 0.0 <= self.servo_lead_s < step_s * (n - 1):
            raise ValueError(f"servo_lead_s must be in [0, {step_s} * (N - 1)), got {self.servo_lead_s}")
        self.schedule.check(controller)

    @property
    def whole_body(self) -> bool:
        return self.coupling == "whole-body"

    def uses_disturbance_model(self, kind: SchemeKind, controller: ControllerParams) -> bool:
        """``disturbance_model``, or where it is None whether the controller lists ``kind``."""
        if self.disturbance_model is None:
            return kind.value in controller.nmpc.disturbance_model_schemes
        return self.disturbance_model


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
        choices=STATE_FEEDBACK,
        doc="truth: the plant's true state (no sensors); estimate: the companion core and its EKF "
        "on the SITL's sensors (experiments.core_loop.fly_experiment); see check_state_feedback",
    )
    arm_correction: bool = spec("bool", doc="CINDI: the eta1 correction (4-62 as adapted; false = ablation)")
    consistent_nmpc_state: bool = spec("bool", doc="CINDI: NMPC re-solved without the position INDI's tilt")
    joint_command: str = spec(
        "str",
        choices=JOINT_COMMANDS,
        doc="servo goal: the plan's position or 4-13's eta_r",
    )

    def variant(self) -> SchemeVariant:
        """These options as the scheme takes them (the rest of :class:`SchemeVariant` at its
        defaults)."""
        return SchemeVariant(
            coupling=self.coupling,
            arm_correction=self.arm_correction,
            joint_command=self.joint_command,
            consistent_nmpc_state=self.consistent_nmpc_state,
            force_in_dynamics=self.force_in_dynamics,
            force_in_cost=self.force_in_cost,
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
    vehicle: str = spec(
        "str", ref="vehicle", doc="the controller's vehicle model (a name, or a path relative to this file)"
    )
    controller: str = spec(
        "str", ref="controller", doc="controller tuning (a name, or a path relative to this file)"
    )
    sitl: str = spec(
        "str", ref="sitl", doc="plant world, sensors and mismatch (a name, or a path relative to this file)"
    )
    estimation: str = spec(
        "str",
        ref="estimation",
        doc='the EKF\'s parameter set, flown with [scheme] state_feedback = "estimate" (a name or a path)',
    )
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


def check_state_feedback(exp: ExperimentParams, sitl, feedback: str | None = None) -> str:
    """The state feedback a run of ``exp`` flies with (``feedback``, e.g. ``dsam-sim run
    --feedback``, over the file's ``[scheme] state_feedback``), checked against the SITL set
    ``sitl`` (its ``SitlParams``): fed back the true state, the controller sees no sensor, so a
    SITL whose sensor settings differ from the shipped defaults (``config.sitl.
    sensor_settings_changed``) would change nothing; that is a ParameterError naming the SITL
    file, the first such key and the rule, never silence."""
    from .sitl import sensor_settings_changed  # the SITL's schema, beside this one

    mode = exp.scheme.state_feedback if feedback is None else feedback
    if mode not in STATE_FEEDBACK:
        raise ParameterError(
            exp.source, "scheme.state_feedback", f"must be one of {list(STATE_FEEDBACK)}, got {mode!r}"
        )
    changed = sensor_settings_changed(sitl) if mode == "truth" else []
    if changed:
        more = f" (and {len(changed) - 1} more: {', '.join(changed[1:])})" if len(changed) > 1 else ""
        raise ParameterError(
            sitl.source,
            changed[0],
            f"differs from the default SITL sensors{more}; a sensor setting takes effect only with "
            f'[scheme] state_feedback = "estimate" (experiment {exp.source} flies on "truth")',
        )
    return mode


def load_experiment(name_or_path: str | Path) -> ExperimentParams:
    """Load ``params/experiments/<name>.toml`` (or a path)."""
    return load_params(ExperimentParams, resolve_param_file("experiments", name_or_path))
