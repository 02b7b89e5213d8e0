"""SITL parameter set: physics rate and integrator, rotor/servo models, world (surfaces, contact,
friction), disturbances, model mismatch and sensors (IMU, motion capture, joint encoders, rotor
telemetry). Loaded from ``params/sitl/<name>.toml``; ``default.toml`` documents every value the
thesis does not give in its ``[assumptions]`` table.

Frames and signs (see ``config/vehicle.py``): world I is z up; a surface's ``normal`` e_n points
out of the surface towards the vehicle; penetration d = (p_c - p_e)^T e_n is positive behind the
surface (docs/thesis-deviations.md). Forces of disturbances are world vectors on the base CoG; torques are in B.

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
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .core import ParameterError, ParamsBase, load_params, param_error, section, spec
from .search import resolve_param_file
from .sitl_world import (  # noqa: F401  (the world's sections, importable from here as before)
    DisturbanceParams,
    ForcePulseParams,
    GroundParams,
    MismatchParams,
    PhysicsParams,
    ServoParams,
    SurfaceParams,
    TorquePulseParams,
    WorldParams,
    _check_list,
    _from_mapping_with_lists,
    _mapping_with_lists,
    _parse_table_list,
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
    ``occluded=True`` and NaN pose. The calibration offset is a fixed rotation on the body side
    (the marker frame mounted off the body frame), q_meas = q_IB * q_off with
    R_off = R_z(yaw) R_y(pitch) R_x(roll) (a rigid-body definition made while the vehicle was not
    quite level): a level vehicle reads roll/pitch = the offset."""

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
    calibration_yaw_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")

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


SENSOR_SECTIONS = ("imu", "mocap", "joint_encoders", "rotor_telemetry")
"""The SITL's sensor sections: what a controller fed back the plant's true state never sees."""
SENSOR_FRAME_KEYS = ("sensor_rate_hz", "imu_output", "gyro_range_rad_s", "accel_range_mps2")
"""The ``[flight_controller]`` keys that shape the sensor frame (the rest is the FC's failsafe)."""


def sensor_settings_changed(sitl: SitlParams, reference: SitlParams | None = None) -> list[str]:
    """The dotted keys of ``sitl``'s sensor settings (:data:`SENSOR_SECTIONS` and the
    ``flight_controller`` keys :data:`SENSOR_FRAME_KEYS`) whose values differ from
    ``reference``'s (default: the shipped ``params/sitl/default.toml``), in file order.

    Used by the experiments' rule that a sensor setting must take effect: only a run fed back
    the estimate (``[scheme] state_feedback = "estimate"``) flies on the sensors."""
    ref = load_sitl("default") if reference is None else reference
    keys = [(name, f.name) for name in SENSOR_SECTIONS for f in fields(getattr(sitl, name))]
    keys += [("flight_controller", k) for k in SENSOR_FRAME_KEYS]
    out = []
    for sec, key in keys:
        a, b = getattr(getattr(sitl, sec), key), getattr(getattr(ref, sec), key)
        same = np.array_equal(a, b) if isinstance(a, np.ndarray) or isinstance(b, np.ndarray) else a == b
        if not same:
            out.append(f"{sec}.{key}")
    return out
