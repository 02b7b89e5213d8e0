"""Controller parameter set: NMPC-FF (Tables 5-4, 5-6, B-1), arm model, contact model, tilt-
prioritised attitude gains (5-2, 5-7), INDI filters (5-3 in rad/s, 5-8 in Hz), allocation, rates.

Weights are the diagonals of the thesis's weighting matrices. Naming follows the cost text
(4-19 ... 4-28): ``Q_n_E`` is the end-effector direction weight that the tables call Q_q,E.
``Q_eta_ddot`` (listed in the tables, not defined in the cost text) penalises the modelled joint
acceleration of eq. 4-13.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .core import Frequency, ParamsBase, load_params, param_error, section, spec
from .search import resolve_param_file


class SchemeKind(enum.StrEnum):
    """The control schemes of thesis Chapter 4; the value is the scheme's name."""

    NMPC_FF = "nmpc-ff"  # 4-1: the NMPC's first input, held between solves
    NMPC_FF_INDI = "nmpc-ff-indi"  # 4-2: attitude INDI on the plan's angular acceleration
    NMPC_FF_CINDI = "nmpc-ff-cindi"  # 4-3: position INDI -> tilt-prioritised attitude -> attitude INDI

    @classmethod
    def parse(cls, name: str) -> SchemeKind:
        """The kind named ``name`` (ValueError for any other name)."""
        try:
            return cls(name)
        except ValueError:
            raise ValueError(f"unknown scheme {name!r}; choose one of {list(SCHEME_NAMES)}") from None

    @property
    def has_attitude_indi(self) -> bool:
        """An attitude INDI and the allocation make the rotor speeds (else the NMPC's u0 does)."""
        return self is not SchemeKind.NMPC_FF

    @property
    def has_position_indi(self) -> bool:
        """A position INDI makes the thrust vector and, through the tilt layer, the attitude."""
        return self is SchemeKind.NMPC_FF_CINDI


SCHEME_NAMES: tuple[str, ...] = tuple(k.value for k in SchemeKind)


@dataclass(frozen=True)
class RatesParams(ParamsBase):
    _section: ClassVar[str] = "rates"
    nmpc_rate_hz: float = spec(
        "float", gt=0.0, unit="Hz", doc="NMPC solve rate (the thesis's f_outer = 100 Hz)"
    )
    inner_rate_hz: float = spec(
        "float", gt=0.0, unit="Hz", doc="INDI / allocation loop rate (f_inner = 500 Hz)"
    )

    @property
    def inner_ticks_per_nmpc(self) -> int:
        return round(self.inner_rate_hz / self.nmpc_rate_hz)

    def check(self) -> None:
        ratio = self.inner_rate_hz / self.nmpc_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise param_error(self.key("inner_rate_hz"), "must be a whole multiple of nmpc_rate_hz")


@dataclass(frozen=True)
class NmpcWeights(ParamsBase):
    _section: ClassVar[str] = "nmpc.weights"
    Q_p_E: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="end-effector position (4-25)")
    Q_n_E: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="end-effector direction (4-26); tables: Q_q,E")
    Q_p_B: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="base position (4-19)")
    Q_v: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="base velocity (4-20)")
    Q_q_B: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="base attitude (4-21)")
    Q_omega: np.ndarray = spec("array", shape=(3,), ge=0.0, doc="body rate (4-22)")
    Q_eta: np.ndarray = spec("array", shape=(2,), ge=0.0, doc="joint angles (4-23)")
    Q_eta_dot: np.ndarray = spec("array", shape=(2,), ge=0.0, doc="joint rates (4-24)")
    Q_eta_ddot: np.ndarray = spec("array", shape=(2,), ge=0.0, doc="modelled joint acceleration of eq. 4-13")
    Q_u: np.ndarray = spec("array", shape=(4,), ge=0.0, doc="rotor-speed input (4-27)")
    Q_f: float = spec("float", ge=0.0, doc="contact-force error (4-28)")


@dataclass(frozen=True)
class NmpcParams(ParamsBase):
    _section: ClassVar[str] = "nmpc"
    horizon_steps: int = spec("int", ge=1, le=200, doc="N")
    step_s: float = spec("float", gt=0.0, le=1.0, unit="s", doc="Delta t_NMPC")
    rotor_speed_cost_scale_rad_s: float = spec(
        "float", gt=0.0, unit="rad/s", doc="rotor-speed errors are divided by this before Q_u weighs them"
    )
    disturbance_model_schemes: tuple[str, ...] = spec(
        "str_list",
        doc="schemes whose NMPC predicts with the estimated external wrench as a constant disturbance "
        "on the base outside contact (offset-free NMPC; a departure from the thesis, see control/nmpc.py)",
    )
    weights: NmpcWeights = section()

    SCHEMES: ClassVar[tuple[str, ...]] = SCHEME_NAMES

    def check(self) -> None:
        names = self.disturbance_model_schemes
        bad = [n for n in names if n not in self.SCHEMES]
        if bad or len(set(names)) != len(names):
            raise param_error(
                self.key("disturbance_model_schemes"),
                f"must list distinct schemes out of {list(self.SCHEMES)}, got {list(names)}",
            )


@dataclass(frozen=True)
class ArmModelParams(ParamsBase):
    _section: ClassVar[str] = "arm_model"
    kp_arm_per_s2: float = spec("float", gt=0.0, unit="1/s^2", doc="k_p,arm of the PD arm model (4-13)")
    kd_arm_per_s: float = spec("float", ge=0.0, unit="1/s", doc="k_d,arm of the PD arm model (4-13)")


ARM_ACCELERATION_MODELS = ("pd_model", "servo")
SERVO_GOALS = ("plan_lead", "plan_inverse", "reference_inverse")


@dataclass(frozen=True)
class ServoModelParams(ParamsBase):
    """The joint acceleration the whole-body INDI laws (4-41, 4-50) expect of the arm.

    ``arm_acceleration = "pd_model"``: the PD arm model 4-37 on the NMPC's set point (the thesis).
    ``"servo"``: an internal model of each position-servoed joint (a Dynamixel-like servo's
    cascade, :mod:`dsam_companion.control.servo_model`) fed the goals actually sent: the set
    point slews at ``profile_velocity_rad_s``; the position loop asks omega_des = clip(k_pos (set
    point - eta), +-velocity_limit_rad_s); a PI velocity loop on the low-passed velocity gives
    the torque (clipped, with a first-order current lag) that accelerates the joint's own
    inertia. Give the servo's own values (its control table), not the plant's: the flight package
    never reads the simulator's parameters. With ``"servo"`` the NMPC also plans from the model's
    joint rate (either coupling): the encoders' tracked rate lags the joint.

    ``goal`` (the joint command ``planned_position``, either coupling): ``"plan_lead"`` sends the
    plan's joint angle the scheme's ``servo_lead_s`` ahead (``sim.toml``); the inverse
    goals send what makes these servos follow a joint trajectory, its angle plus its rate /
    ``position_gain_per_s`` (that lead bounded by ``velocity_limit_rad_s`` / ``position_gain_per_s``,
    :func:`dsam_companion.control.servo_model.inverse_goal`): ``"plan_inverse"`` of the plan's joint
    trajectory, ``"reference_inverse"`` of the joint reference the plan was solved for (the arm then
    follows the reference the end-effector error is measured against; the NMPC still plans the
    base with the joints it measures). A reference window whose joint rate exceeds
    ``followable_rate_rad_s`` anywhere is not followable by these servos: sent in open loop it
    would swing the arm at the servo's limit ahead of the plan, so its plan is flown with the plan
    lead instead."""

    _section: ClassVar[str] = "servo_model"
    arm_acceleration: str = spec(
        "str", choices=ARM_ACCELERATION_MODELS, doc="the whole-body laws' joint acceleration model"
    )
    control_rate_hz: float = spec("float", gt=0.0, le=10000.0, unit="Hz", doc="servo firmware loop rate")
    position_gain_per_s: float = spec("float", gt=0.0, unit="1/s", doc="position loop k_pos")
    velocity_limit_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="velocity command limit")
    profile_velocity_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="set-point slew limit")
    velocity_filter_cutoff_hz: float = spec("float", gt=0.0, unit="Hz", doc="velocity estimate low-pass")
    velocity_gain_nm_s_per_rad: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m s/rad", doc="vel P")
    velocity_integral_gain_nm_per_rad: np.ndarray = spec(
        "array", shape=(2,), ge=0.0, unit="N m/rad", doc="velocity loop integral gain"
    )
    torque_limit_nm: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m", doc="torque limit")
    torque_time_constant_s: float = spec("float", gt=0.0, unit="s", doc="current loop lag")
    observer_gain: float = spec(
        "float", ge=0.0, le=1.0, doc="per-tick pull of the model's joint angle to the measured one"
    )
    goal: str = spec(
        "str", choices=SERVO_GOALS, doc="joint goal under planned_position (plan lead or servo inverse)"
    )
    followable_rate_rad_s: float = spec(
        "float", gt=0.0, unit="rad/s", doc="reference_inverse: fastest joint reference rate followed"
    )


@dataclass(frozen=True)
class SurfaceTrackingParams(ParamsBase):
    """Where the surface really is (:mod:`dsam_companion.control.surface`): the contact
    reference's penetration is capped relative to the surface the end effector touches, and a
    surface not found where expected is searched for deeper."""

    _section: ClassVar[str] = "surface_tracking"
    enabled: bool = spec("bool", doc="adjust contact references to the touched surface")
    detect_force_n: float = spec(
        "float", gt=0.0, unit="N", doc="contact: external-force estimate along e_n above this"
    )
    max_penetration_m: float = spec(
        "float", ge=0.0, le=0.1, unit="m", doc="deepest reference behind the touched surface"
    )
    search_speed_mps: float = spec("float", gt=0.0, le=0.1, unit="m/s", doc="deeper search speed")
    max_surface_error_m: float = spec(
        "float", ge=0.0, le=0.2, unit="m", doc="largest surface-position error searched or accepted"
    )
    surface_filter_s: float = spec(
        "float", gt=0.0, unit="s", doc="low-pass time constant of the surface depth"
    )
    contact_overdue_m: float = spec(
        "float",
        gt=0.0,
        le=0.05,
        unit="m",
        doc="reference this far past the expected surface without contact: overdue",
    )
    force_ramp_s: float = spec(
        "float", gt=0.0, unit="s", doc="the expected contact force ramps up this long after the first contact"
    )


@dataclass(frozen=True)
class ContactModelParams(ParamsBase):
    _section: ClassVar[str] = "contact"
    k_p_contact_n_per_m: float = spec(
        "float", ge=0.0, unit="N/m", doc="linear spring of the force cost (4-6)"
    )
    transition_width_m: float = spec("float", gt=0.0, unit="m", doc="w_t of the contact indicator (4-8)")


@dataclass(frozen=True)
class AttitudeParams(ParamsBase):
    _section: ClassVar[str] = "attitude"
    k_q_red: float = spec("float", ge=0.0, unit="1/s^2", doc="reduced-attitude (tilt) gain (4-61)")
    k_q_yaw: float = spec("float", ge=0.0, unit="1/s^2", doc="yaw gain (4-61)")
    K_rate: np.ndarray = spec("array", shape=(3,), ge=0.0, unit="1/s", doc="rate gains roll, pitch, yaw")
    use_mpc_feedforward: bool = spec("bool", doc="add the NMPC angular-acceleration feed-forward in 4-61")


@dataclass(frozen=True)
class FilterParams(ParamsBase):
    _section: ClassVar[str] = "filters"
    f_att_cutoff: Frequency = spec(
        "frequency", doc="attitude INDI filter (angular acceleration, rotor speeds)"
    )
    f_outer_cutoff: Frequency = spec("frequency", doc="position INDI filter (linear acceleration)")
    f_allo_cutoff: Frequency = spec("frequency", doc="allocation rotor-speed filter")
    rotor_speed_delay_ticks: int = spec(
        "int",
        ge=0,
        le=10,
        doc=(
            "inner ticks the measured rotor speeds are held back before every filter, so that the "
            "rotor torque they give lines up in time with the angular acceleration differenced "
            "from the gyro (INDI synchronisation)"
        ),
    )


@dataclass(frozen=True)
class AllocationParams(ParamsBase):
    _section: ClassVar[str] = "allocation"
    tolerance_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="Newton convergence epsilon (4-70)")
    max_iterations: int = spec("int", ge=1, le=100, doc="Newton iteration limit")


@dataclass(frozen=True)
class ControllerParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    rates: RatesParams = section()
    nmpc: NmpcParams = section()
    arm_model: ArmModelParams = section()
    servo_model: ServoModelParams = section()
    contact: ContactModelParams = section()
    surface_tracking: SurfaceTrackingParams = section()
    attitude: AttitudeParams = section()
    filters: FilterParams = section()
    allocation: AllocationParams = section()

    def check(self) -> None:
        # All INDI filters run in the inner loop.
        nyquist_hz = 0.5 * self.rates.inner_rate_hz
        for name in ("f_att_cutoff", "f_outer_cutoff", "f_allo_cutoff"):
            f: Frequency = getattr(self.filters, name)
            if f.hz >= nyquist_hz:
                raise param_error(
                    f"filters.{name}",
                    f"cut-off {f} = {f.hz:.3f} Hz must be below the Nyquist frequency {nyquist_hz:g} Hz "
                    f"of its {self.rates.inner_rate_hz:g} Hz loop",
                )


def load_controller(name_or_path: str | Path) -> ControllerParams:
    """Load ``params/controller/<name>.toml`` (or a path)."""
    return load_params(ControllerParams, resolve_param_file("controller", name_or_path))
