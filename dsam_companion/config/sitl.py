"""SITL parameter set: physics rate and integrator, rotor/servo models, world (surfaces, contact,
friction), disturbances, model mismatch and sensors (IMU, motion capture, joint encoders, rotor
telemetry). Loaded from ``params/sitl/<name>.toml``; ``default.toml`` documents every value the
thesis does not give in its ``[assumptions]`` table.

Frames and signs (see ``config/vehicle.py``): world I is z up; a surface's ``normal`` e_n points
out of the surface towards the vehicle; penetration d = (p_c - p_e)^T e_n is positive behind the
surface (SEED_NOTES). Forces of disturbances are world vectors on the base CoG; torques are in B.

Noise conventions (said once here, and in the names): IMU white noise is given as a *density*
(``..._density_..._sqrt_hz``); the standard deviation of one sample at ``rate_hz`` is
``density * sqrt(rate_hz)`` (the usual discrete-time equivalent, as in Kalibr/IMU datasheets).
A bias random walk (``..._random_walk_..._sqrt_hz``) grows by ``rw * sqrt(dt)`` per sample.
Motion-capture, encoder and telemetry noise are standard deviations per sample (``..._std_...``).

Lists of tables (``[[world.surfaces]]``, ``[[disturbances.force_pulses]]``,
``[[disturbances.torque_pulses]]``) are parsed here too; an error names the element, e.g.
``world.surfaces[1].normal``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .core import (
    ParameterError,
    ParamsBase,
    load_params,
    param_error,
    resolve_param_file,
    section,
    spec,
)

# ----------------------------------------------------------------------------------------------
# helpers for lists of tables
# ----------------------------------------------------------------------------------------------


def _parse_table_list(cls: type[ParamsBase], data: Any, key: str) -> tuple:
    if not isinstance(data, (list, tuple)):
        raise param_error(key, "must be a list of tables ([[...]] in TOML), possibly empty")
    out = []
    for i, item in enumerate(data):
        if isinstance(item, cls):
            out.append(item)
            continue
        try:
            out.append(cls.from_mapping(item, f"{key}[{i}]"))
        except ParameterError as exc:
            k = exc.key
            if k.startswith(key + ".") or k == key:
                k = f"{key}[{i}]" + k[len(key) :]
            raise ParameterError(exc.file, k, exc.rule) from None
    return tuple(out)


def _mapping_with_lists(obj: ParamsBase, list_fields: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in fields(obj):
        if not f.init:
            continue
        v = getattr(obj, f.name)
        if f.name in list_fields:
            out[f.name] = [x.to_mapping() for x in v]
        elif isinstance(v, ParamsBase):
            out[f.name] = v.to_mapping()
        elif isinstance(v, np.ndarray):
            out[f.name] = v.tolist()
        else:
            out[f.name] = v
    return out


def _from_mapping_with_lists(
    cls: type, data: Mapping[str, Any], prefix: str, list_fields: dict[str, type[ParamsBase]]
) -> Any:
    if not isinstance(data, Mapping):
        raise param_error(prefix or "<top>", "must be a table")
    plain = {k: v for k, v in data.items() if k not in list_fields}
    lists = {}
    for name, item_cls in list_fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in data:
            raise param_error(key, "missing key (required; an empty list [] is allowed)")
        lists[name] = _parse_table_list(item_cls, data[name], key)
    # Let ParamsBase check unknown/missing plain keys: build with a temporary subclass-free path.
    known = {f.name for f in fields(cls) if f.init}
    for k in plain:
        if k not in known:
            kk = f"{prefix}.{k}" if prefix else k
            raise param_error(kk, f"unknown key (allowed here: {', '.join(sorted(known))})")
    kwargs: dict[str, Any] = dict(lists)
    for f in fields(cls):
        if not f.init or f.name in list_fields:
            continue
        kk = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in plain:
            raise param_error(kk, "missing key (required)")
        kwargs[f.name] = plain[f.name]
    return cls(**kwargs)


def _check_list(obj: ParamsBase, name: str, item_cls: type) -> None:
    v = getattr(obj, name)
    if isinstance(v, list):
        v = tuple(v)
        object.__setattr__(obj, name, v)
    if not isinstance(v, tuple) or not all(isinstance(x, item_cls) for x in v):
        raise param_error(obj.key(name), f"must be a tuple of {item_cls.__name__}")


# ----------------------------------------------------------------------------------------------
# physics, rotors, servos
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhysicsParams(ParamsBase):
    _section: ClassVar[str] = "physics"
    rate_hz: float = spec("float", ge=1000.0, le=100000.0, unit="Hz", doc="fixed physics step rate")
    integrator: str = spec(
        "str",
        choices=("semi_implicit", "rk4"),
        doc="semi_implicit: symplectic Euler with a linearly implicit contact force (stable for stiff "
        "contact, fast); rk4: classical 4th order, explicit (accuracy checks, no stiff contact)",
    )
    rotor_gyroscopic: bool = spec("bool", doc="include the rotors' gyroscopic torque -omega x h_rotors (G3)")


@dataclass(frozen=True)
class ServoParams(ParamsBase):
    """Dynamixel-like position servo per joint: profile (velocity-limited set point) -> position P
    loop -> velocity PI loop on the encoder-derived velocity -> current (torque) limit -> first
    order torque lag; plus gearbox viscous friction and joint end stops."""

    _section: ClassVar[str] = "servos"
    control_rate_hz: float = spec("float", gt=0.0, unit="Hz", doc="servo firmware loop rate")
    encoder_ticks_per_rev: int = spec("int", ge=16, doc="output-shaft encoder resolution")
    profile_velocity_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="set-point slew limit")
    position_gain_per_s: float = spec("float", gt=0.0, unit="1/s", doc="position error -> velocity command")
    velocity_limit_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="velocity command limit")
    velocity_filter_cutoff_hz: float = spec("float", gt=0.0, unit="Hz", doc="encoder velocity low-pass")
    velocity_gain_nm_s_per_rad: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m s/rad", doc="vel P")
    velocity_integral_gain_nm_per_rad: np.ndarray = spec(
        "array", shape=(2,), ge=0.0, unit="N m/rad", doc="vel I"
    )
    torque_limit_nm: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="N m", doc="current/torque limit")
    torque_time_constant_s: float = spec("float", gt=0.0, unit="s", doc="current loop lag")
    viscous_friction_nm_s_per_rad: np.ndarray = spec("array", shape=(2,), ge=0.0, unit="N m s/rad")
    joint_stop_stiffness_nm_per_rad: float = spec("float", ge=0.0, unit="N m/rad", doc="beyond joint limits")
    joint_stop_damping_nm_s_per_rad: float = spec("float", ge=0.0, unit="N m s/rad")
    model: str = spec(
        "str",
        choices=("dynamixel", "pd_model"),
        doc="'dynamixel': the servo above; 'pd_model': an ideal joint that follows the PD arm "
        "model 4-13 exactly, eta_ddot = kp (goal - eta) - kd eta_dot (computed torque from the plant's "
        "own dynamics, no limits, friction or encoder): the thesis's simulated arm",
    )
    pd_model_kp_per_s2: float = spec("float", gt=0.0, unit="1/s^2", doc="'pd_model': kp of 4-13")
    pd_model_kd_per_s: float = spec("float", ge=0.0, unit="1/s", doc="'pd_model': kd of 4-13")

    @property
    def tick_rad(self) -> float:
        return 2.0 * math.pi / self.encoder_ticks_per_rev


@dataclass(frozen=True)
class MismatchParams(ParamsBase):
    """The plant's true vehicle differs from the vehicle file by these factors (5-1-2: arm mass
    0.25 kg = 1.25 x 0.2 kg, arm inertia x 1.1, thrust coefficients x 1.1)."""

    _section: ClassVar[str] = "mismatch"
    arm_mass_scale: float = spec("float", gt=0.0, le=10.0)
    arm_inertia_scale: float = spec("float", gt=0.0, le=10.0)
    thrust_coeff_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)
    drag_coeff_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)
    rotor_time_constant_scale: np.ndarray = spec("array", shape=(4,), gt=0.0, le=10.0)

    @property
    def is_nominal(self) -> bool:
        return (
            self.arm_mass_scale == 1.0
            and self.arm_inertia_scale == 1.0
            and bool(np.all(self.thrust_coeff_scale == 1.0))
            and bool(np.all(self.drag_coeff_scale == 1.0))
            and bool(np.all(self.rotor_time_constant_scale == 1.0))
        )


# ----------------------------------------------------------------------------------------------
# world
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceParams(ParamsBase):
    """A finite planar surface: a rectangle through ``point_m`` with outward ``normal`` (towards the
    vehicle), in-plane axis ``tangent_u`` (projected onto the plane), half sizes along u and
    v = n x u, and a slab ``thickness_m`` behind it (deeper end-effector points get no force)."""

    _section: ClassVar[str] = "world.surfaces"
    name: str = spec("str")
    point_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="a point on the surface (world)")
    normal: np.ndarray = spec("array", shape=(3,), doc="outward normal e_n, towards the vehicle (world)")
    tangent_u: np.ndarray = spec("array", shape=(3,), doc="in-plane axis for the extent (world)")
    half_extent_m: np.ndarray = spec("array", shape=(2,), gt=0.0, unit="m", doc="half sizes along u, v")
    thickness_m: float = spec("float", gt=0.0, unit="m", doc="contact active for 0 < d < thickness")
    stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="k_P of 2-30")
    damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="k_D of 2-30")
    transition_width_m: float = spec("float", gt=0.0, unit="m", doc="w of s(d, w) in 2-30")
    mu_static: float = spec("float", ge=0.0, le=5.0, doc="mu_s of 2-31")
    mu_kinetic: float = spec("float", ge=0.0, le=5.0, doc="mu_d (kinetic) of 2-31")
    v_crit_mps: float = spec("float", gt=0.0, unit="m/s", doc="v_crit of 2-31")
    friction_eps_mps: float = spec("float", gt=0.0, unit="m/s", doc="epsilon of 2-32")

    def check(self) -> None:
        n = float(np.linalg.norm(self.normal))
        if n < 1e-9:
            raise param_error(self.key("normal"), "must be a non-zero vector")
        u = self.tangent_u - (self.tangent_u @ self.normal) / n**2 * self.normal
        if np.linalg.norm(u) < 1e-6 * max(1.0, float(np.linalg.norm(self.tangent_u))):
            raise param_error(self.key("tangent_u"), "must not be parallel to the normal")
        if self.mu_kinetic > self.mu_static:
            raise param_error(self.key("mu_kinetic"), "kinetic friction must not exceed static friction")
        if self.friction_eps_mps >= self.v_crit_mps:
            raise param_error(self.key("friction_eps_mps"), "must be below v_crit_mps")
        if self.transition_width_m >= self.thickness_m:
            raise param_error(self.key("transition_width_m"), "must be below thickness_m")

    @property
    def unit_normal(self) -> np.ndarray:
        return self.normal / np.linalg.norm(self.normal)

    @property
    def unit_u(self) -> np.ndarray:
        n = self.unit_normal
        u = self.tangent_u - (self.tangent_u @ n) * n
        return u / np.linalg.norm(u)

    @property
    def unit_v(self) -> np.ndarray:
        return np.cross(self.unit_normal, self.unit_u)


@dataclass(frozen=True)
class WorldParams(ParamsBase):
    _section: ClassVar[str] = "world"
    surfaces: tuple[SurfaceParams, ...] = field(default=())

    def check(self) -> None:
        _check_list(self, "surfaces", SurfaceParams)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], prefix: str = "") -> WorldParams:
        return _from_mapping_with_lists(cls, data, prefix, {"surfaces": SurfaceParams})

    def to_mapping(self) -> dict[str, Any]:
        return _mapping_with_lists(self, ("surfaces",))


@dataclass(frozen=True)
class ForcePulseParams(ParamsBase):
    """A force on the base CoG (world vector) from t_start_s for duration_s; ``shape`` "rect" is a
    step on and off, "smooth" a raised-cosine (Hann) pulse with the same peak."""

    _section: ClassVar[str] = "disturbances.force_pulses"
    t_start_s: float = spec("float", ge=0.0, unit="s")
    duration_s: float = spec("float", gt=0.0, unit="s")
    force_world_n: np.ndarray = spec("array", shape=(3,), unit="N")
    shape: str = spec("str", choices=("rect", "smooth"))


@dataclass(frozen=True)
class TorquePulseParams(ParamsBase):
    _section: ClassVar[str] = "disturbances.torque_pulses"
    t_start_s: float = spec("float", ge=0.0, unit="s")
    duration_s: float = spec("float", gt=0.0, unit="s")
    torque_body_nm: np.ndarray = spec("array", shape=(3,), unit="N m", doc="torque on the base, in B")
    shape: str = spec("str", choices=("rect", "smooth"))


@dataclass(frozen=True)
class DisturbanceParams(ParamsBase):
    """Wind as a force on the base: constant + gust (a first-order Gauss-Markov process per world
    axis with stationary std ``gust_std_n`` and correlation time ``gust_time_constant_s``),
    a constant body torque, and lists of force and torque pulses."""

    _section: ClassVar[str] = "disturbances"
    wind_force_world_n: np.ndarray = spec("array", shape=(3,), unit="N")
    gust_std_n: np.ndarray = spec("array", shape=(3,), ge=0.0, unit="N")
    gust_time_constant_s: float = spec("float", gt=0.0, unit="s")
    constant_torque_body_nm: np.ndarray = spec("array", shape=(3,), unit="N m")
    force_pulses: tuple[ForcePulseParams, ...] = field(default=())
    torque_pulses: tuple[TorquePulseParams, ...] = field(default=())

    def check(self) -> None:
        _check_list(self, "force_pulses", ForcePulseParams)
        _check_list(self, "torque_pulses", TorquePulseParams)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], prefix: str = "") -> DisturbanceParams:
        return _from_mapping_with_lists(
            cls, data, prefix, {"force_pulses": ForcePulseParams, "torque_pulses": TorquePulseParams}
        )

    def to_mapping(self) -> dict[str, Any]:
        return _mapping_with_lists(self, ("force_pulses", "torque_pulses"))


@dataclass(frozen=True)
class GroundParams(ParamsBase):
    """A horizontal floor at world z = ``height_m`` touched by the base's landing-gear feet.

    Each foot (a point fixed in B) gets a spring-damper normal force along +z when it is below
    the floor: F_n = max(0, k d + s(d) c d_dot) with penetration d = height - z_foot and the
    damping faded in over ``damping_transition_m`` (s = min(1, d / w), no impulse at first touch);
    and a Coulomb friction force from a tangential anchor spring ("bristle" model): the foot is
    tied to the point where it touched down by ``tangential_stiffness`` and
    ``tangential_damping``; when that force exceeds ``friction_mu`` F_n the foot slides (the
    anchor follows) with |F_t| = mu F_n. Sticking is exact (no creep under a load below mu F_n).
    The forces are explicit in the step; the defaults keep every gear mode well inside the
    stability limit of the 1 kHz symplectic step (omega h ~ 0.1, damping c h / m ~ 0.2).

    The end effector does not touch the floor through this section; add a ``world.surfaces``
    entry at the same height for that (``params/sitl/ground.toml`` does). Off by default."""

    _section: ClassVar[str] = "ground"
    enabled: bool = spec("bool", doc="false: no floor (free flight as before)")
    height_m: float = spec("float", unit="m", doc="floor height, world z")
    feet_body_m: np.ndarray = spec(
        "array", unit="m", doc="landing-gear contact points in B, [[x, y, z], ...]"
    )
    stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="normal stiffness per foot")
    damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="normal damping per foot")
    damping_transition_m: float = spec("float", gt=0.0, unit="m", doc="damping fades in over this depth")
    friction_mu: float = spec("float", ge=0.0, le=5.0, doc="Coulomb friction coefficient (static = kinetic)")
    tangential_stiffness_n_per_m: float = spec("float", gt=0.0, unit="N/m", doc="anchor spring per foot")
    tangential_damping_n_s_per_m: float = spec("float", ge=0.0, unit="N s/m", doc="anchor damper per foot")

    def check(self) -> None:
        f = self.feet_body_m
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 3:
            raise param_error(
                self.key("feet_body_m"), f"must be a list of at least 3 [x, y, z] points, got shape {f.shape}"
            )


@dataclass(frozen=True)
class FlightControllerParams(ParamsBase):
    """The SITL's flight-controller emulator (``sitl/autopilot.py``): sensor stream rate, IMU
    ranges, the command-timeout failsafe and its landing controller.

    Failsafe (no fresh rotor command for ``command_timeout_s`` while armed): ``"land"`` levels the
    vehicle on the FC's own attitude estimate (gyro + accelerometer complementary filter), holds
    yaw rate at zero and descends at ``land_descent_speed_mps`` on an accelerometer-integrated
    vertical velocity, detects the touchdown and stops the motors (disarmed); ``"stop"`` stops
    the motors at once (disarmed). Either way the failsafe latches until the vehicle is disarmed."""

    _section: ClassVar[str] = "flight_controller"
    sensor_rate_hz: float = spec("float", ge=50.0, le=2000.0, unit="Hz", doc="DSAM_SENSOR frame rate")
    imu_output: str = spec(
        "str",
        choices=("mean", "latest"),
        doc="DSAM_SENSOR's IMU values: the mean of the IMU samples of the frame period (an FC's "
        "delta-angle/velocity integration: noise density kept at the frame rate) or the newest sample",
    )
    gyro_range_rad_s: float = spec("float", gt=0.0, unit="rad/s", doc="gyro clips (and flags) at +- this")
    accel_range_mps2: float = spec("float", gt=0.0, unit="m/s^2", doc="accelerometer clips at +- this")
    telemetry_stale_s: float = spec(
        "float", gt=0.0, unit="s", doc="rotor/joint telemetry older than this is flagged stale"
    )
    command_timeout_s: float = spec(
        "float", gt=0.0, le=1.0, unit="s", doc="no fresh rotor command for this long while armed: failsafe"
    )
    failsafe_action: str = spec("str", choices=("land", "stop"), doc="what the command-timeout failsafe does")
    disarm_max_thrust_fraction: float = spec(
        "float",
        ge=0.0,
        le=2.0,
        doc="a disarm is refused (unless forced) while commanded thrust / weight exceeds this",
    )
    attitude_filter_gain_rad_s: float = spec(
        "float",
        gt=0.0,
        le=10.0,
        unit="rad/s",
        doc="accelerometer tilt-correction gain of the FC's attitude filter",
    )
    land_descent_speed_mps: float = spec("float", gt=0.0, le=3.0, unit="m/s", doc="failsafe descent speed")
    land_attitude_bandwidth_rad_s: float = spec(
        "float", gt=0.0, le=100.0, unit="rad/s", doc="failsafe attitude loop natural frequency"
    )
    land_velocity_gain_per_s: float = spec("float", gt=0.0, unit="1/s", doc="vertical velocity P gain")
    land_velocity_integral_gain_per_s2: float = spec(
        "float", ge=0.0, unit="1/s^2", doc="vertical velocity I gain"
    )
    land_detect_time_s: float = spec(
        "float", gt=0.0, unit="s", doc="landed: not descending at low thrust for this long"
    )
    land_detect_thrust_fraction: float = spec(
        "float", gt=0.0, lt=1.0, doc="landed needs the commanded thrust / weight below this"
    )
    land_max_duration_s: float = spec(
        "float", gt=0.0, unit="s", doc="the landing is cut (motors stop) after this"
    )
    realtime_max_lag_s: float = spec(
        "float",
        gt=0.0,
        le=1.0,
        unit="s",
        doc="real-time mode: a lag behind the wall clock beyond this is slipped, not caught up",
    )


# ----------------------------------------------------------------------------------------------
# sensors
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuParams(ParamsBase):
    """IMU at the base CoG, axes of B. Densities and random walks: see the module docstring."""

    _section: ClassVar[str] = "imu"
    rate_hz: float = spec("float", ge=100.0, le=10000.0, unit="Hz")
    gyro_noise_density_rad_s_sqrt_hz: float = spec("float", ge=0.0, unit="rad/s/sqrt(Hz)")
    gyro_bias_random_walk_rad_s2_sqrt_hz: float = spec("float", ge=0.0, unit="rad/s^2/sqrt(Hz)")
    gyro_bias_initial_rad_s: np.ndarray = spec("array", shape=(3,), unit="rad/s")
    accel_noise_density_mps2_sqrt_hz: float = spec("float", ge=0.0, unit="m/s^2/sqrt(Hz)")
    accel_bias_random_walk_mps3_sqrt_hz: float = spec("float", ge=0.0, unit="m/s^3/sqrt(Hz)")
    accel_bias_initial_mps2: np.ndarray = spec("array", shape=(3,), unit="m/s^2")
    delay_s: float = spec(
        "float", ge=0.0, le=1.0, unit="s", doc="sample stamped t shows the physics at t - delay"
    )

    @property
    def gyro_noise_std_rad_s(self) -> float:
        """Standard deviation of one gyro sample's white noise."""
        return self.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(self.rate_hz)

    @property
    def accel_noise_std_mps2(self) -> float:
        return self.accel_noise_density_mps2_sqrt_hz * math.sqrt(self.rate_hz)


@dataclass(frozen=True)
class MocapParams(ParamsBase):
    """Motion capture of the base pose. Random dropouts lose the frame (no sample, the frame number
    still advances); frames captured inside a scheduled occlusion window are delivered with
    ``occluded=True`` and NaN pose. The calibration offset is a fixed rotation on the body side,
    q_meas = q_IB * q_off with R_off = R_y(pitch) R_x(roll) (a rigid-body definition made while
    the vehicle was not quite level): a level vehicle reads roll/pitch = the offset."""

    _section: ClassVar[str] = "mocap"
    rate_hz: float = spec("float", ge=100.0, le=200.0, unit="Hz")
    position_noise_std_m: float = spec("float", ge=0.0, unit="m", doc="per axis, per sample")
    attitude_noise_std_rad: float = spec("float", ge=0.0, unit="rad", doc="per body axis, per sample")
    latency_s: float = spec("float", ge=0.0, le=1.0, unit="s", doc="capture -> arrival")
    latency_jitter_std_s: float = spec("float", ge=0.0, unit="s", doc="|N(0, std)| added to the latency")
    dropout_probability: float = spec("float", ge=0.0, lt=1.0, doc="per frame, independent")
    occlusion_windows_s: np.ndarray = spec("array", unit="s", doc="[[t_start, t_end], ...] or []")
    calibration_roll_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")
    calibration_pitch_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")

    def check(self) -> None:
        w = self.occlusion_windows_s
        if w.size == 0:
            w = np.zeros((0, 2))
            w.setflags(write=False)
            object.__setattr__(self, "occlusion_windows_s", w)
        elif w.ndim != 2 or w.shape[1] != 2:
            raise param_error(self.key("occlusion_windows_s"), "must be a list of [t_start, t_end] pairs")
        elif np.any(w[:, 1] <= w[:, 0]):
            raise param_error(self.key("occlusion_windows_s"), "each window must end after it starts")


@dataclass(frozen=True)
class JointEncoderParams(ParamsBase):
    """Joint angles as the servos report them (their own encoder, quantised to
    ``servos.encoder_ticks_per_rev``), plus optional extra noise."""

    _section: ClassVar[str] = "joint_encoders"
    rate_hz: float = spec("float", gt=0.0, le=10000.0, unit="Hz")
    noise_std_rad: float = spec("float", ge=0.0, unit="rad", doc="added before quantisation")
    delay_s: float = spec("float", ge=0.0, le=1.0, unit="s")


@dataclass(frozen=True)
class RotorTelemetryParams(ParamsBase):
    _section: ClassVar[str] = "rotor_telemetry"
    rate_hz: float = spec("float", gt=0.0, le=10000.0, unit="Hz")
    noise_std_rad_s: float = spec("float", ge=0.0, unit="rad/s")
    resolution_rad_s: float = spec("float", ge=0.0, unit="rad/s", doc="0 = no quantisation")
    delay_s: float = spec("float", ge=0.0, le=1.0, unit="s")


# ----------------------------------------------------------------------------------------------
# fault injection
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultParams(ParamsBase):
    """Faults the SITL injects for the failsafe tests, all off in ``default.toml``. Times are
    simulated seconds since the SITL started (t = 0), the clock of the plant and of the mocap
    capture stamps.

    * ``mocap_outage_s = [start, end]``: no pose is published for frames captured in
      start <= t < end (lost, not occluded: nothing arrives; frame numbers still advance).
    * ``mocap_future_stamp_at_s``: the first pose captured at or after this time carries a
      capture time 1000 s (:data:`MOCAP_FUTURE_STAMP_OFFSET_S`) in the future.
    * ``torque_pulse_body_nm`` from ``torque_pulse_at_s`` for ``torque_pulse_duration_s``: a
      rectangular torque on the base in B, on top of ``[disturbances]`` (the same mechanism as
      ``disturbances.torque_pulses``); strong enough, it flips the vehicle. A horizontal force
      pulse is ``[[disturbances.force_pulses]]`` with a horizontal ``force_world_n``.
    * ``fc_clock_reset_at_s``: the flight controller's sample clock restarts from 0 at this
      time (``sample_time_us`` of the frames and the freshness check of the commands), as a
      rebooting FC's would; it keeps sending.

    A negative time switches its fault off; ``mocap_outage_s = []`` is no outage.
    :func:`write_fault_overlay` writes a file that layers faults over a shipped set.
    """

    _section: ClassVar[str] = "faults"
    mocap_outage_s: np.ndarray = spec("array", ge=0.0, unit="s", doc="[start, end] or [] (none)")
    mocap_future_stamp_at_s: float = spec("float", unit="s", doc="negative = off")
    torque_pulse_body_nm: np.ndarray = spec("array", shape=(3,), unit="N m", doc="torque on the base, in B")
    torque_pulse_at_s: float = spec("float", unit="s", doc="start of the torque pulse; negative = off")
    torque_pulse_duration_s: float = spec("float", ge=0.0, unit="s")
    fc_clock_reset_at_s: float = spec("float", unit="s", doc="negative = off")

    def check(self) -> None:
        w = self.mocap_outage_s
        if w.size == 0:
            w = np.zeros(0)
            w.setflags(write=False)
            object.__setattr__(self, "mocap_outage_s", w)
        elif w.shape != (2,):
            raise param_error(self.key("mocap_outage_s"), "must be [start, end] in s, or [] for none")
        elif w[1] <= w[0]:
            raise param_error(self.key("mocap_outage_s"), f"must end after it starts (got {list(w)})")
        if self.torque_pulse_at_s >= 0.0 and self.torque_pulse_duration_s <= 0.0:
            raise param_error(
                self.key("torque_pulse_duration_s"),
                f"must be > 0 s when torque_pulse_at_s is on (got {self.torque_pulse_duration_s:g})",
            )

    @property
    def mocap_outage(self) -> tuple[float, float] | None:
        """(start, end) of the mocap outage, None if there is none."""
        w = self.mocap_outage_s
        return (float(w[0]), float(w[1])) if w.size else None

    def torque_pulse(self) -> TorquePulseParams | None:
        """The torque pulse as a ``disturbances.torque_pulses`` entry, None if off."""
        if self.torque_pulse_at_s < 0.0:
            return None
        return TorquePulseParams(
            self.torque_pulse_at_s, self.torque_pulse_duration_s, self.torque_pulse_body_nm, "rect"
        )


MOCAP_FUTURE_STAMP_OFFSET_S = 1000.0
FAULT_DEFAULTS: dict[str, Any] = {
    "mocap_outage_s": [],
    "mocap_future_stamp_at_s": -1.0,
    "torque_pulse_body_nm": [0.0, 0.0, 0.0],
    "torque_pulse_at_s": -1.0,
    "torque_pulse_duration_s": 0.0,
    "fc_clock_reset_at_s": -1.0,
}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, np.integer, np.floating)):
        return repr(float(v))  # inf/nan are TOML too: the loader refuses them with the key
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml_value(x) for x in np.asarray(v, dtype=float).tolist()) + "]"


def write_fault_overlay(path: str | Path, base: str | Path = "ground", **faults: Any) -> Path:
    """Write a SITL parameter file at ``path`` that ``extends`` the shipped set (or file) ``base``
    and sets the given ``[faults]`` keys (:class:`FaultParams`), e.g.
    ``write_fault_overlay(tmp / "sitl.toml", "ground", mocap_outage_s=[4.0, 5.0])``. The file is
    loaded once before returning, so a bad key or value raises :class:`ParameterError` here.
    Pass the path wherever a SITL set is named (``dsam-sitl --sitl PATH``,
    ``run_loopback(sitl_params=str(path))``)."""
    known = {f.name for f in fields(FaultParams)}
    unknown = sorted(set(faults) - known)
    path = Path(path)
    if unknown:
        raise ParameterError(str(path), f"faults.{unknown[0]}", f"unknown key (known: {sorted(known)})")
    base_file = resolve_param_file("sitl", base).resolve()
    lines = [
        f"extends = {_toml_value(str(base_file))}",
        f"name = {_toml_value(base_file.stem + '_faults')}",
        f"description = {_toml_value(base_file.stem + ' with injected faults')}",
        "",
        "[faults]",
    ]
    lines += [f"{k} = {_toml_value(v)}" for k, v in faults.items()]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    load_sitl(path)
    return path


# ----------------------------------------------------------------------------------------------
# top level
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SitlParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    physics: PhysicsParams = section()
    servos: ServoParams = section()
    mismatch: MismatchParams = section()
    world: WorldParams = section()
    ground: GroundParams = section()
    disturbances: DisturbanceParams = section()
    imu: ImuParams = section()
    mocap: MocapParams = section()
    joint_encoders: JointEncoderParams = section()
    rotor_telemetry: RotorTelemetryParams = section()
    flight_controller: FlightControllerParams = section()
    faults: FaultParams = section()

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics.rate_hz

    def check(self) -> None:
        rate = self.physics.rate_hz
        for key, r in (
            ("imu.rate_hz", self.imu.rate_hz),
            ("mocap.rate_hz", self.mocap.rate_hz),
            ("joint_encoders.rate_hz", self.joint_encoders.rate_hz),
            ("rotor_telemetry.rate_hz", self.rotor_telemetry.rate_hz),
            ("servos.control_rate_hz", self.servos.control_rate_hz),
        ):
            if r > rate * (1.0 + 1e-12):
                raise param_error(key, f"must not exceed the physics rate {rate:g} Hz")
        ratio = rate / self.servos.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise param_error(
                "servos.control_rate_hz", f"the physics rate {rate:g} Hz must be a whole multiple of it"
            )
        ny = 0.5 * self.servos.control_rate_hz
        if self.servos.velocity_filter_cutoff_hz >= ny:
            raise param_error(
                "servos.velocity_filter_cutoff_hz",
                f"must be below the servo loop's Nyquist frequency {ny:g} Hz",
            )
        fr = self.flight_controller.sensor_rate_hz
        for key, r in (("physics.rate_hz", rate), ("imu.rate_hz", self.imu.rate_hz)):
            ratio = r / fr
            if ratio < 1.0 - 1e-12 or abs(ratio - round(ratio)) > 1e-9:
                raise param_error(
                    "flight_controller.sensor_rate_hz",
                    f"{key} ({r:g} Hz) must be a whole multiple of the sensor frame rate {fr:g} Hz",
                )
        if self.ground.enabled and self.physics.integrator != "semi_implicit":
            raise param_error("ground.enabled", "the ground needs physics.integrator = 'semi_implicit'")


def load_sitl(name_or_path: str | Path) -> SitlParams:
    """Load ``params/sitl/<name>.toml`` (or a path)."""
    return load_params(SitlParams, resolve_param_file("sitl", name_or_path))
