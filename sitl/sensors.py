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
  ``occluded=True`` and NaN pose -- check the flag. Injected faults (``[faults]``,
  :class:`~dsam_companion.config.sitl.FaultParams`): frames captured in the mocap outage are
  lost like dropouts (counted in ``frames_outage``), and the first visible frame captured at or
  after ``mocap_future_stamp_at_s`` is stamped ``MOCAP_FUTURE_STAMP_OFFSET_S`` (1000 s) in the
  future (its arrival time is the true one). Both leave the random streams as without them.
* ``JointEncoderModel`` / ``RotorTelemetryModel`` behave like the IMU (stamp = t + delay).

Quaternions are [w, x, y, z], q_IB maps body vectors to world.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from dsam_companion.config.sitl import (
    MOCAP_FUTURE_STAMP_OFFSET_S,
    FaultParams,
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
    """Standard normal numbers drawn in blocks (one generator call per block, not per sample);
    rows come back as Python lists of floats for cheap scalar use."""

    def __init__(self, rng: np.random.Generator, width: int):
        self._rng = rng
        self._width = width
        self._block: list = []
        self._i = 0

    def next(self) -> list:
        if self._i >= len(self._block):
            self._block = self._rng.standard_normal((_NOISE_BLOCK, self._width)).tolist()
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
        self._bg = [float(x) for x in params.gyro_bias_initial_rad_s]
        self._ba = [float(x) for x in params.accel_bias_initial_mps2]
        self._gyro_std = params.gyro_noise_std_rad_s
        self._accel_std = params.accel_noise_std_mps2
        self._rw_g = params.gyro_bias_random_walk_rad_s2_sqrt_hz
        self._rw_a = params.accel_bias_random_walk_mps3_sqrt_hz
        self._delay = params.delay_s
        self._t_last: float | None = None

    @property
    def period_s(self) -> float:
        return 1.0 / self.params.rate_hz

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        """The true current gyro bias (ground truth)."""
        return np.array(self._bg)

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """The true current accelerometer bias (ground truth)."""
        return np.array(self._ba)

    def measure(
        self,
        t_s: float,
        R_IB: np.ndarray,
        omega_b_body: np.ndarray,
        a_b_world: np.ndarray,
        gravity_mps2: float,
    ) -> ImuSample:
        """One sample of the true state at physical time ``t_s``; stamped ``t_s + delay_s``."""
        R = np.asarray(R_IB, dtype=float)
        if R.shape != (3, 3):
            raise ValueError(f"R_IB must be 3x3, got {R.shape}")
        w = _check_vec("omega_b_body", omega_b_body, 3)
        a = _check_vec("a_b_world", a_b_world, 3)
        return self.measure_floats(
            float(t_s),
            tuple(float(x) for x in R.ravel()),
            w[0],
            w[1],
            w[2],
            a[0],
            a[1],
            a[2],
            float(gravity_mps2),
        )

    def measure_floats(self, t_s, R, wx, wy, wz, ax, ay, az, g) -> ImuSample:
        """:meth:`measure` with R_IB as 9 floats (row major) and scalar vectors (the plant's path)."""
        z = self._normal.next()
        bg = self._bg
        ba = self._ba
        if self._t_last is not None:
            dt = t_s - self._t_last
            if dt < 0.0:
                raise ValueError(f"IMU time went backwards: {t_s} after {self._t_last}")
            sq = math.sqrt(dt)
            kg = self._rw_g * sq
            ka = self._rw_a * sq
            bg[0] += kg * z[6]
            bg[1] += kg * z[7]
            bg[2] += kg * z[8]
            ba[0] += ka * z[9]
            ba[1] += ka * z[10]
            ba[2] += ka * z[11]
        self._t_last = t_s
        az = az + g
        sg = self._gyro_std
        sa = self._accel_std
        gyro = np.array([wx + bg[0] + sg * z[0], wy + bg[1] + sg * z[1], wz + bg[2] + sg * z[2]])
        acc = np.array(
            [
                R[0] * ax + R[3] * ay + R[6] * az + ba[0] + sa * z[3],
                R[1] * ax + R[4] * ay + R[7] * az + ba[1] + sa * z[4],
                R[2] * ax + R[5] * ay + R[8] * az + ba[2] + sa * z[5],
            ]
        )
        return ImuSample(t_s + self._delay, gyro, acc)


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


def calibration_offset_quat(roll_deg: float, pitch_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """q_off with R_off = R_z(yaw) R_y(pitch) R_x(roll) ([w, x, y, z])."""
    r = math.radians(roll_deg)
    p = math.radians(pitch_deg)
    y = math.radians(yaw_deg)
    qx = np.array([math.cos(0.5 * r), math.sin(0.5 * r), 0.0, 0.0])
    qy = np.array([math.cos(0.5 * p), 0.0, math.sin(0.5 * p), 0.0])
    qz = np.array([math.cos(0.5 * y), 0.0, 0.0, math.sin(0.5 * y)])
    return _quat_mul(qz, _quat_mul(qy, qx))


class MocapModel:
    """Motion-capture pose of the base at ``rate_hz`` with noise, latency, dropouts, occlusion
    windows and an optional body-side orientation calibration offset (see module doc)."""

    def __init__(self, params: MocapParams, rng: np.random.Generator, faults: FaultParams | None = None):
        self.params = params
        self._rng = rng
        self._outage = faults.mocap_outage if faults is not None else None
        t_future = faults.mocap_future_stamp_at_s if faults is not None else -1.0
        self._future_at_s = t_future if t_future >= 0.0 else None  # None: off or done
        self._normal = _NormalStream(rng, 8)
        offset_deg = (
            params.calibration_roll_offset_deg,
            params.calibration_pitch_offset_deg,
            params.calibration_yaw_offset_deg,
        )
        self._q_off = calibration_offset_quat(*offset_deg)
        self._has_offset = any(a != 0.0 for a in offset_deg)
        self._period = 1.0 / params.rate_hz
        self._next_capture_s: float | None = None
        self._frame = 0
        self._pending: deque[MocapSample] = deque()
        self._last_arrival = -math.inf
        self.frames_captured = 0
        self.frames_dropped = 0
        self.frames_occluded = 0
        self.frames_outage = 0
        self.frames_future_stamped = 0

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def frames_in_flight(self) -> int:
        """Frames captured but not yet arrived."""
        return len(self._pending)

    @property
    def next_event_s(self) -> float:
        """Earliest time at which :meth:`measure` can capture or deliver something."""
        t = -math.inf if self._next_capture_s is None else self._next_capture_s - 1e-9
        if self._pending:
            t = min(t, self._pending[0].t_arrival_s)
        return t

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
            grid = self._next_capture_s
            # next capture on the fixed grid (skip frames if called too rarely); the frame is
            # stamped with the time of the pose it was given (the call time)
            k = math.floor((t_s - grid) / self._period + 1e-9) + 1
            self._next_capture_s = grid + k * self._period
            self._capture(float(t_s), p_b_world, q_IB_wxyz)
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
        if self._outage is not None and self._outage[0] <= t_cap < self._outage[1]:
            self.frames_outage += 1
            return
        lat = p.latency_s + abs(float(z[6])) * p.latency_jitter_std_s
        t_arr = max(t_cap + lat, self._last_arrival)  # a stream arrives in order
        self._last_arrival = t_arr
        if self._occluded(t_cap):
            self.frames_occluded += 1
            nan3 = np.full(3, np.nan)
            self._pending.append(MocapSample(t_cap, t_arr, self._frame, True, nan3, np.full(4, np.nan)))
            return
        pos = _check_vec("p_b_world", p_b_world, 3) + p.position_noise_std_m * np.array(z[0:3])
        q = _check_vec("q_IB_wxyz", q_IB_wxyz, 4)
        if self._has_offset:
            q = _quat_mul(q, self._q_off)
        if p.attitude_noise_std_rad > 0.0:
            q = _quat_mul(q, _quat_exp(p.attitude_noise_std_rad * np.array(z[3:6])))
        q = q / np.linalg.norm(q)
        if q[0] < 0.0:
            q = -q
        t_stamp = t_cap
        if self._future_at_s is not None and t_cap >= self._future_at_s - 1e-9:
            self._future_at_s = None  # one pose only
            self.frames_future_stamped += 1
            t_stamp = t_cap + MOCAP_FUTURE_STAMP_OFFSET_S
        self._pending.append(MocapSample(t_stamp, t_arr, self._frame, False, pos, q))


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

    def measure(self, t_s: float, eta_rad, eta_dot_rad_s=None) -> JointSample:
        e0, e1 = (float(x) for x in eta_rad)
        if self.params.noise_std_rad > 0.0:
            z = self._normal.next()
            e0 += self.params.noise_std_rad * z[0]
            e1 += self.params.noise_std_rad * z[1]
        tick = self.tick_rad
        q = np.array([tick * round(e0 / tick), tick * round(e1 / tick)])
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

    def measure(self, t_s: float, omega_rad_s) -> RotorSample:
        p = self.params
        w = [float(x) for x in omega_rad_s]
        if len(w) != 4:
            raise ValueError(f"omega_rad_s must have 4 entries, got {len(w)}")
        if p.noise_std_rad_s > 0.0:
            z = self._normal.next()
            s = p.noise_std_rad_s
            w = [w[i] + s * z[i] for i in range(4)]
        r = p.resolution_rad_s
        if r > 0.0:
            w = [r * round(x / r) for x in w]
        return RotorSample(t_s + p.delay_s, np.array(w))
