"""Sensor models of the SITL plant: IMU, motion capture, joint encoders, rotor-speed telemetry.

Every model takes its parameter section (``dsam_companion.config.sitl``) and its own
``np.random.Generator``. Conventions:

* ``ImuModel.measure`` is called by the plant at the IMU rate with the *true* state at physical
  time ``t``; the sample it returns is stamped ``t_s = t + delay_s`` and the plant hands it out
  once its clock reaches ``t_s`` -- so a sample stamped ``t_s`` shows the physics at
  ``t_s - delay_s`` (the group delay a flight controller does not know about).
  Specific force = R_IB^T (a_b_world - [0, 0, -g]); white noise of std ``density * sqrt(rate)``
  per sample; biases follow a random walk growing by ``rw * sqrt(dt)`` per sample;
  ``gyro_bias_rad_s`` / ``accel_bias_mps2`` are the true current biases (ground truth).
* ``MocapModel.measure`` is called at *every* physics step with the true pose; it captures at its
  own rate, delays each frame by ``latency_s`` (+ jitter) and returns the frames that have
  arrived by ``t_s`` (possibly none). Random dropouts lose a frame (no sample; ``frame_number``
  still advances, so gaps are visible); frames captured in an occlusion window arrive with
  ``occluded=True`` and NaN pose -- check the flag.
* ``JointEncoderModel`` / ``RotorTelemetryModel`` behave like the IMU (stamp = t + delay).

Quaternions are [w, x, y, z], q_IB maps body vectors to world.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dsam_companion.config.sitl import (
    ImuParams,
    JointEncoderParams,
    MocapParams,
    RotorTelemetryParams,
)

_NOISE_BLOCK = 2048


@dataclass(frozen=True)
class ImuSample:
    t_s: float
    gyro_rad_s_body: np.ndarray  # (3,)
    specific_force_mps2_body: np.ndarray  # (3,)


@dataclass(frozen=True)
class MocapSample:
    t_capture_s: float
    t_arrival_s: float
    frame_number: int
    occluded: bool
    p_world_m: np.ndarray  # (3,), NaN when occluded
    q_wxyz: np.ndarray  # (4,), NaN when occluded


@dataclass(frozen=True)
class JointSample:
    t_s: float
    eta_rad: np.ndarray  # (2,)
    eta_dot_rad_s: np.ndarray | None = None  # (2,) the servo's own velocity estimate, if known


@dataclass(frozen=True)
class RotorSample:
    t_s: float
    omega_rad_s: np.ndarray  # (4,)


class _NormalStream:
    """Standard normal numbers drawn in blocks (one generator call per block, not per sample)."""

    def __init__(self, rng: np.random.Generator, width: int):
        self._rng = rng
        self._width = width
        self._block = np.empty((0, width))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= self._block.shape[0]:
            self._block = self._rng.standard_normal((_NOISE_BLOCK, self._width))
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row


def _check_vec(name: str, x: np.ndarray, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a


class ImuModel:
    """Gyro + accelerometer in body axes with white noise and bias random walk (see module doc)."""

    def __init__(self, params: ImuParams, rng: np.random.Generator):
        self.params = params
        self._normal = _NormalStream(rng, 12)
        self.gyro_bias_rad_s = np.array(params.gyro_bias_initial_rad_s, dtype=float)
        self.accel_bias_mps2 = np.array(params.accel_bias_initial_mps2, dtype=float)
        self._gyro_std = params.gyro_noise_std_rad_s
        self._accel_std = params.accel_noise_std_mps2
        self._t_last: float | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    def measure(
        self,
        t_s: float,
        R_IB: np.ndarray,
        omega_b_body: np.ndarray,
        a_b_world: np.ndarray,
        gravity_mps2: float,
    ) -> ImuSample:
        """One sample of the true state at physical time ``t_s``; stamped ``t_s + delay_s``."""
        p = self.params
        z = self._normal.next()
        if self._t_last is not None:
            dt = t_s - self._t_last
            if dt < 0.0:
                raise ValueError(f"IMU time went backwards: {t_s} after {self._t_last}")
            sq = math.sqrt(dt)
            self.gyro_bias_rad_s += (p.gyro_bias_random_walk_rad_s2_sqrt_hz * sq) * z[6:9]
            self.accel_bias_mps2 += (p.accel_bias_random_walk_mps3_sqrt_hz * sq) * z[9:12]
        self._t_last = t_s
        R = np.asarray(R_IB, dtype=float)
        a = np.asarray(a_b_world, dtype=float)
        f_world = np.array([a[0], a[1], a[2] + gravity_mps2])
        f_body = R.T @ f_world
        gyro = np.asarray(omega_b_body, dtype=float) + self.gyro_bias_rad_s + self._gyro_std * z[0:3]
        acc = f_body + self.accel_bias_mps2 + self._accel_std * z[3:6]
        return ImuSample(t_s + p.delay_s, gyro, acc)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _quat_exp(rv: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``rv`` (rad)."""
    th = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    if th < 1e-12:
        return np.array([1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2]])
    s = math.sin(0.5 * th) / th
    return np.array([math.cos(0.5 * th), s * rv[0], s * rv[1], s * rv[2]])


def calibration_offset_quat(roll_deg: float, pitch_deg: float) -> np.ndarray:
    """q_off with R_off = R_y(pitch) R_x(roll) ([w, x, y, z])."""
    r = math.radians(roll_deg)
    p = math.radians(pitch_deg)
    qx = np.array([math.cos(0.5 * r), math.sin(0.5 * r), 0.0, 0.0])
    qy = np.array([math.cos(0.5 * p), 0.0, math.sin(0.5 * p), 0.0])
    return _quat_mul(qy, qx)


class MocapModel:
    """Motion-capture pose of the base at ``rate_hz`` with noise, latency, dropouts, occlusion
    windows and an optional body-side orientation calibration offset (see module doc)."""

    def __init__(self, params: MocapParams, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        self._normal = _NormalStream(rng, 8)
        self._q_off = calibration_offset_quat(
            params.calibration_roll_offset_deg, params.calibration_pitch_offset_deg
        )
        self._has_offset = (
            params.calibration_roll_offset_deg != 0.0 or params.calibration_pitch_offset_deg != 0.0
        )
        self._period = 1.0 / params.rate_hz
        self._next_capture_s: float | None = None
        self._frame = 0
        self._pending: deque[MocapSample] = deque()
        self._last_arrival = -math.inf
        self.frames_captured = 0
        self.frames_dropped = 0
        self.frames_occluded = 0

    @property
    def period_s(self) -> float:
        return self._period

    def _occluded(self, t: float) -> bool:
        for t0, t1 in self.params.occlusion_windows_s:
            if t0 <= t < t1:
                return True
        return False

    def measure(self, t_s: float, p_b_world: np.ndarray, q_IB_wxyz: np.ndarray) -> list[MocapSample]:
        """Capture if a frame is due at ``t_s``; return the frames that have arrived by ``t_s``."""
        if self._next_capture_s is None:
            self._next_capture_s = t_s
        if t_s >= self._next_capture_s - 1e-9:
            t_cap = self._next_capture_s
            # next capture on the fixed grid (skip frames if called too rarely)
            k = math.floor((t_s - t_cap) / self._period + 1e-9) + 1
            self._next_capture_s = t_cap + k * self._period
            self._capture(t_cap, p_b_world, q_IB_wxyz)
        out: list[MocapSample] = []
        while self._pending and self._pending[0].t_arrival_s <= t_s + 1e-12:
            out.append(self._pending.popleft())
        return out

    def _capture(self, t_cap: float, p_b_world: np.ndarray, q_IB_wxyz: np.ndarray) -> None:
        p = self.params
        self._frame += 1
        self.frames_captured += 1
        z = self._normal.next()
        if p.dropout_probability > 0.0 and self._rng.random() < p.dropout_probability:
            self.frames_dropped += 1
            return
        lat = p.latency_s + abs(float(z[6])) * p.latency_jitter_std_s
        t_arr = max(t_cap + lat, self._last_arrival)  # a stream arrives in order
        self._last_arrival = t_arr
        if self._occluded(t_cap):
            self.frames_occluded += 1
            nan3 = np.full(3, np.nan)
            self._pending.append(MocapSample(t_cap, t_arr, self._frame, True, nan3, np.full(4, np.nan)))
            return
        pos = _check_vec("p_b_world", p_b_world, 3) + p.position_noise_std_m * z[0:3]
        q = _check_vec("q_IB_wxyz", q_IB_wxyz, 4)
        if self._has_offset:
            q = _quat_mul(q, self._q_off)
        if p.attitude_noise_std_rad > 0.0:
            q = _quat_mul(q, _quat_exp(p.attitude_noise_std_rad * z[3:6]))
        q = q / np.linalg.norm(q)
        if q[0] < 0.0:
            q = -q
        self._pending.append(MocapSample(t_cap, t_arr, self._frame, False, pos, q))


class JointEncoderModel:
    """Joint angles quantised to the servo encoder (``tick_rad``), optional noise before
    quantisation; stamped ``t + delay_s``."""

    def __init__(self, params: JointEncoderParams, tick_rad: float, rng: np.random.Generator):
        self.params = params
        self.tick_rad = float(tick_rad)
        self._normal = _NormalStream(rng, 2)

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    def measure(
        self, t_s: float, eta_rad: np.ndarray, eta_dot_rad_s: np.ndarray | None = None
    ) -> JointSample:
        eta = np.asarray(eta_rad, dtype=float)
        if self.params.noise_std_rad > 0.0:
            eta = eta + self.params.noise_std_rad * self._normal.next()
        q = self.tick_rad * np.round(eta / self.tick_rad)
        etad = None if eta_dot_rad_s is None else np.array(eta_dot_rad_s, dtype=float)
        return JointSample(t_s + self.params.delay_s, q, etad)


class RotorTelemetryModel:
    """Rotor speeds with white noise and reporting resolution; stamped ``t + delay_s``."""

    def __init__(self, params: RotorTelemetryParams, rng: np.random.Generator):
        self.params = params
        self._normal = _NormalStream(rng, 4)

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    def measure(self, t_s: float, omega_rad_s: np.ndarray) -> RotorSample:
        p = self.params
        w = np.array(omega_rad_s, dtype=float)
        if p.noise_std_rad_s > 0.0:
            w = w + p.noise_std_rad_s * self._normal.next()
        if p.resolution_rad_s > 0.0:
            w = p.resolution_rad_s * np.round(w / p.resolution_rad_s)
        return RotorSample(t_s + p.delay_s, w)
