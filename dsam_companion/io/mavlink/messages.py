"""DSAM message construction and decoding (pure functions) and the wire's unit conventions.

Body frame B is FLU; rotor speeds travel as unsigned 16-bit values in 0.1 rad/s (65535 is
reserved for "invalid"); times on the flight controller's clock are ``uint32`` us and wrap
(:class:`SampleTimeUnwrapper`). Commands holding NaN or Inf are refused
(:class:`NonFiniteCommandError`) before anything is sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..dialect.generated import dsam as dialect

MAVLink_message = dialect.MAVLink_message

DECIRAD_PER_RAD = 10.0
ROTOR_SPEED_MAX_RAD_S = 65534 / DECIRAD_PER_RAD  # 65535 (UINT16_MAX) is reserved for "invalid"
ROTOR_SPEED_INVALID = 65535
UINT32_WRAP = 1 << 32

MSG_ID_ROTOR_SPEED_CMD = dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD
MSG_ID_JOINT_POSITION_CMD = dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD
MSG_ID_SENSOR = dialect.MAVLINK_MSG_ID_DSAM_SENSOR
MSG_ID_CONTROLLER_STATUS = dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS


class NonFiniteCommandError(ValueError):
    """A command holds NaN or Inf; nothing was sent."""


def _finite(name: str, values: Any, n: int) -> list[float]:
    """``values`` as ``n`` finite Python floats (plain lists, fast for these tiny vectors)."""
    if isinstance(values, np.ndarray):
        if values.shape != (n,):
            raise ValueError(f"{name} must have {n} elements, got shape {values.shape}")
        vals = values.tolist()
    else:
        try:
            vals = [float(v) for v in values]
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be {n} numbers, got {values!r}") from None
        if len(vals) != n:
            raise ValueError(f"{name} must have {n} elements, got {len(vals)}")
    for v in vals:
        if not math.isfinite(v):
            raise NonFiniteCommandError(f"{name} holds a non-finite value: {vals}")
    return vals


def rad_s_to_decirad_s(rotor_speed_rad_s: Any) -> list[int]:
    """Rotor speeds rad/s -> wire units (0.1 rad/s), rounded and clipped to [0, 6553.4 rad/s].
    Raises :class:`NonFiniteCommandError` on NaN/Inf."""
    return [
        min(max(round(v * DECIRAD_PER_RAD), 0), 65534)
        for v in _finite("rotor_speed_rad_s", rotor_speed_rad_s, 4)
    ]


def decirad_s_to_rad_s(values: Sequence[int]) -> np.ndarray:
    """Wire units (0.1 rad/s) -> rad/s; the reserved value 65535 becomes NaN."""
    return np.array([math.nan if v == ROTOR_SPEED_INVALID else v / DECIRAD_PER_RAD for v in values])


def rotor_speed_cmd(
    target_system: int, target_component: int, sample_time_us: int, rotor_speed_rad_s: Any
) -> MAVLink_message:
    return dialect.MAVLink_dsam_rotor_speed_cmd_message(
        target_system,
        target_component,
        int(sample_time_us) % UINT32_WRAP,
        rad_s_to_decirad_s(rotor_speed_rad_s),
    )


def joint_position_cmd(
    target_system: int, target_component: int, sample_time_us: int, joint_pos_rad: Any
) -> MAVLink_message:
    q = _finite("joint_pos_rad", joint_pos_rad, 2)
    return dialect.MAVLink_dsam_joint_position_cmd_message(
        target_system, target_component, int(sample_time_us) % UINT32_WRAP, q
    )


def sensor_msg(
    sample_time_us: int,
    gyro_body_rad_s: Any,
    specific_force_body_mps2: Any,
    rotor_speed_rad_s: Any,
    joint_angle_rad: Any,
    status_flags: int = 0,
) -> MAVLink_message:
    """A DSAM_SENSOR frame (flight controller / SITL side). Non-finite rotor speeds are sent as
    the reserved 'invalid' value; non-finite IMU or joint values are refused."""
    w = np.asarray(rotor_speed_rad_s, dtype=float).reshape(-1)
    if w.shape != (4,):
        raise ValueError(f"rotor_speed_rad_s must have 4 elements, got shape {np.shape(rotor_speed_rad_s)}")
    wire_w = [
        ROTOR_SPEED_INVALID if not math.isfinite(v) else int(min(max(round(v * DECIRAD_PER_RAD), 0), 65534))
        for v in w.tolist()
    ]
    return dialect.MAVLink_dsam_sensor_message(
        int(sample_time_us) % UINT32_WRAP,
        _finite("gyro_body_rad_s", gyro_body_rad_s, 3),
        _finite("specific_force_body_mps2", specific_force_body_mps2, 3),
        wire_w,
        _finite("joint_angle_rad", joint_angle_rad, 2),
        int(status_flags),
    )


def controller_status_msg(
    time_boot_ms: int,
    state: int,
    failsafe_flags: int,
    ee_pos_err_m: float,
    tick_latency_ms: float,
    nmpc_solve_ms: float,
    deadline_misses: int,
    ekf_rejected_poses: int = 0,
    ekf_reanchors: int = 0,
    ekf_nis_mean: float = math.nan,
) -> MAVLink_message:
    """DSAM_CONTROLLER_STATUS; the estimator's counts (MAVLink 2 extension fields) saturate at 65535."""
    return dialect.MAVLink_dsam_controller_status_message(
        int(time_boot_ms) % UINT32_WRAP,
        int(state),
        int(failsafe_flags),
        float(ee_pos_err_m),
        float(tick_latency_ms),
        float(nmpc_solve_ms),
        min(int(deadline_misses), 65535),
        min(int(ekf_rejected_poses), 65535),
        min(int(ekf_reanchors), 65535),
        float(ekf_nis_mean),
    )


@dataclass(slots=True)
class SensorSample:
    """One flight-controller sensor frame (DSAM_SENSOR) in SI units, body frame B (FLU): the one
    FC frame type, from the wire to the companion core. ``sample_time_us`` and ``status_flags``
    are the frame's own; ``t_s`` is its time on the core's FC clock in seconds (the runtime
    unwraps and checks the stamp, :mod:`dsam_companion.runtime.fc_clock`, and sets it; NaN until
    then), ``fc_armed`` the FC's ARMED flag (None: not known, e.g. an in-process frame)."""

    sample_time_us: int  # flight controller clock, wraps at 2^32 (see SampleTimeUnwrapper)
    gyro_body_rad_s: np.ndarray  # (3,)
    specific_force_body_mps2: np.ndarray  # (3,); the wire field is specific_force_body_m_s2 (dsam.xml)
    rotor_speed_rad_s: np.ndarray  # (4,), NaN where the FC reported 'invalid'
    joint_angle_rad: np.ndarray  # (2,)
    status_flags: int
    t_s: float = math.nan
    fc_armed: bool | None = None

    @classmethod
    def at(cls, t_s: float, gyro_body_rad_s, specific_force_body_mps2, rotor_speed_rad_s, joint_angle_rad,
           fc_armed: bool | None = None) -> SensorSample:  # fmt: skip
        """A frame already on the core's clock at ``t_s`` (in-process callers: the SITL loop,
        tests); its stamp is ``t_s`` in microseconds, its status flags say ``fc_armed``."""
        flags = dialect.DSAM_SENSOR_FLAGS_ARMED if fc_armed else 0
        stamp = int(round(t_s * 1e6)) % UINT32_WRAP
        return cls(stamp, gyro_body_rad_s, specific_force_body_mps2, rotor_speed_rad_s, joint_angle_rad, flags,
                   t_s, fc_armed)  # fmt: skip


def decode_sensor(msg: MAVLink_message) -> SensorSample:
    return SensorSample(
        msg.sample_time_us,
        np.array(msg.gyro_body_rad_s, dtype=float),
        np.array(msg.specific_force_body_m_s2, dtype=float),
        decirad_s_to_rad_s(msg.rotor_speed_decirad_s),
        np.array(msg.joint_angle_rad, dtype=float),
        msg.status_flags,
        math.nan,
        bool(msg.status_flags & dialect.DSAM_SENSOR_FLAGS_ARMED),
    )


@dataclass(frozen=True)
class RotorCommand:
    sample_time_us: int
    rotor_speed_rad_s: np.ndarray  # (4,)
    target_system: int
    target_component: int


def decode_rotor_cmd(msg: MAVLink_message) -> RotorCommand:
    return RotorCommand(
        msg.sample_time_us,
        np.asarray(msg.rotor_speed_cmd_decirad_s, dtype=float) / DECIRAD_PER_RAD,
        msg.target_system,
        msg.target_component,
    )


@dataclass(frozen=True)
class JointCommand:
    sample_time_us: int
    joint_pos_rad: np.ndarray  # (2,)
    target_system: int
    target_component: int


def decode_joint_cmd(msg: MAVLink_message) -> JointCommand:
    return JointCommand(
        msg.sample_time_us,
        np.array(msg.joint_pos_cmd_rad, dtype=float),
        msg.target_system,
        msg.target_component,
    )


class SampleTimeUnwrapper:
    """Unwraps the flight controller's ``uint32`` microsecond clock into a monotonic int.

    A step back of less than half the range is taken as a late sample (returned as it is, not
    unwrapped); a step back of more than half the range is a wrap.
    """

    def __init__(self) -> None:
        self._epoch = 0
        self._last: int | None = None

    def unwrap(self, t_us: int) -> int:
        t_us = int(t_us) % UINT32_WRAP
        if self._last is None:
            self._last = t_us
            return t_us
        d = (t_us - self._last) % UINT32_WRAP
        if d < UINT32_WRAP // 2:  # forward (possibly across a wrap)
            if t_us < self._last:
                self._epoch += UINT32_WRAP
            self._last = t_us
            return self._epoch + t_us
        return self._epoch + self._last - (UINT32_WRAP - d)  # a late sample: behind the newest
