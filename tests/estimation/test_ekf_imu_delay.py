"""The IMU's own delay in the EKF (``[imu] delay_s``): a sensor frame stamped t carries IMU data
measured ``delay_s`` earlier. Placed there, the estimate stays consistent with the mocap (whose
poses carry their capture times) through a fast attitude oscillation; stamped at the frame time,
the attitude lags by omega * delay, the innovations grow with the rate and the health
monitor's windowed NIS test fails, in flight a HOLD of a vehicle that rides the oscillation
out. The output is carried on to the frame time.

The vehicle hovers while pitching at 6 Hz with a 4 rad/s amplitude (the oscillation the
stick-slip at the start of the wall writing excites on NMPC-FF-INDI), sampled as the SITL's
flight controller sends it: 1 kHz IMU with the default noise, 1 ms sensor delay, two samples
averaged into each 500 Hz frame (the frame is 1.5 ms old on average); 120 Hz mocap with the
default noise and 10 ms latency."""

from __future__ import annotations

import math

import numpy as np

from dsam_companion.config.core import vary
from dsam_companion.config.estimation import load_estimation
from dsam_companion.estimation.ekf import ErrorStateEkf
from dsam_companion.estimation.ekf_health import HealthLevel
from dsam_companion.model.so3 import quat_conj_np, quat_exp_np, quat_log_np, quat_mul_np, quat_to_rot_np

G = 9.81
F_HZ, W_RAD_S = 6.0, 4.0  # the pitch oscillation: rate W sin(2 pi F t)
SENSOR_DELAY_S, FRAME_HZ, IMU_HZ = 0.001, 500.0, 1000.0
MOCAP_HZ, MOCAP_LATENCY_S = 120.0, 0.010
DURATION_S = 4.0


def _pitch(t):
    """Pitch angle (rad) and rate (rad/s) of the oscillation at t."""
    w = 2.0 * math.pi * F_HZ
    return (W_RAD_S / w) * (1.0 - math.cos(w * t)), W_RAD_S * math.sin(w * t)


def _q(theta: float) -> np.ndarray:
    return np.array([math.cos(theta / 2.0), 0.0, math.sin(theta / 2.0), 0.0])


def _fly(delay_s: float):
    """The oscillation through an EKF that believes ``delay_s``: (its health levels, the
    largest windowed NIS, the output's largest attitude error in rad after 1 s, the NIS bound)."""
    est = load_estimation("default")
    ekf = ErrorStateEkf(vary(est, **{"imu.delay_s": delay_s}), G)
    rng = np.random.default_rng(7)
    gyro_std = est.imu.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(IMU_HZ)
    accel_std = est.imu.accel_noise_density_mps2_sqrt_hz * math.sqrt(IMU_HZ)
    noise = np.array([gyro_std] * 3 + [accel_std] * 3)
    pos_std, att_std = est.mocap.position_std_m, est.mocap.attitude_std_rad
    p = np.array([0.0, 0.0, 1.0])
    pending: list[tuple[float, float, np.ndarray, np.ndarray]] = []  # (arrival, capture, p, q)
    levels, att_err, nis_max = set(), 0.0, 0.0
    n_cap = 0
    for k in range(1, int(DURATION_S * FRAME_HZ) + 1):
        t = k / FRAME_HZ
        while n_cap / MOCAP_HZ <= t:  # capture the poses of this period (true pose + noise)
            tc = n_cap / MOCAP_HZ
            q_m = quat_mul_np(_q(_pitch(tc)[0]), quat_exp_np(rng.normal(0.0, att_std, 3)))
            pending.append((tc + MOCAP_LATENCY_S, tc, p + rng.normal(0.0, pos_std, 3), q_m))
            n_cap += 1
        samples = []
        for j in (1, 0):  # the two 1 kHz samples delivered in this frame, measured 1 ms before
            tm = t - SENSOR_DELAY_S - j / IMU_HZ
            theta, rate = _pitch(tm)
            f = quat_to_rot_np(_q(theta)).T @ np.array([0.0, 0.0, G])  # hover: a = 0
            samples.append(np.r_[0.0, rate, 0.0, f] + rng.normal(0.0, 1.0, 6) * noise)
        u = np.mean(samples, axis=0)
        ekf.predict(t, u[0:3], u[3:6])
        while pending and pending[0][0] <= t:
            _, tc, p_m, q_m = pending.pop(0)
            ekf.update_mocap(tc, p_m, q_m)
        levels.add(ekf.monitor.level)
        if math.isfinite(ekf.monitor.nis_mean):
            nis_max = max(nis_max, ekf.monitor.nis_mean)
        if t > 1.0:
            out = ekf.output()
            err = quat_log_np(quat_mul_np(quat_conj_np(_q(_pitch(t)[0])), out.q_IB))
            att_err = max(att_err, float(np.linalg.norm(err)))
    return levels, nis_max, att_err, ekf.monitor.nis_upper


def test_the_imu_delay_keeps_the_filter_consistent_through_a_fast_oscillation():
    levels, nis, att_err, bound = _fly(0.0015)  # the frame's true age: 1 ms + half of 1 ms
    assert levels == {HealthLevel.OK}
    assert nis < bound
    assert att_err < 2.5e-3  # the output at the frame time: within about the mocap's noise


def test_without_the_imu_delay_the_attitude_lags_and_the_health_test_fails():
    levels, nis, att_err, bound = _fly(0.0)
    assert nis > bound
    assert HealthLevel.HOLD in levels  # (until the adaptation has raised the attitude noise)
    assert att_err > 4e-3  # about omega * 1.5 ms = 6 mrad at the peaks
