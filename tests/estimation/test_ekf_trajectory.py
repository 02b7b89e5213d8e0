"""An analytic 6-DoF test trajectory for the EKF tests, its self-consistency tests, and the
closed-loop-free simulation that feeds the SITL sensor models (sitl/sensors.py) into the EKF.

Trajectory: a figure eight in x-y (the thesis' eq. 5-1 shape, 0.2 Hz, peak speed about 1.4 m/s)
with a vertical oscillation, and an attitude given as ZYX Euler angles (yaw, pitch, roll) that
are sums of sinusoids. Velocity and acceleration are the analytic derivatives of the position;
the body rate is omega_b = 2 Im(q^* ⊗ dq/dt) from the analytic quaternion derivative.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsam_companion.config.core import vary
from dsam_companion.config.estimation import EstimationParams, load_estimation
from dsam_companion.config.sitl import SitlParams, load_sitl
from dsam_companion.estimation.ekf import ErrorStateEkf
from sitl.sensors import ImuModel, MocapModel

GRAVITY = 9.81
W_EIGHT = 2.0 * np.pi * 0.2  # rad/s
A_X, A_Y, Z0, A_Z, W_Z = 1.0, 1.0, 1.0, 0.2, 0.9
# Euler angle sinusoids: angle(t) = sum a sin(w t + phase)
YAW = ((0.5, 0.5, 0.0), (0.1, 2.1, 1.0))
PITCH = ((0.15, 1.3, 0.4), (0.05, 3.1, 0.0))
ROLL = ((0.2, 1.7, 0.0), (0.05, 2.9, 0.3))


def _angle(terms, t):
    val = sum(a * np.sin(w * t + ph) for a, w, ph in terms)
    rate = sum(a * w * np.cos(w * t + ph) for a, w, ph in terms)
    return val, rate


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, broadcasting over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotmat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _axis_quat(angle, rate, axis):
    """Quaternion of a rotation by ``angle`` about a coordinate axis, and its time derivative."""
    c, s = np.cos(0.5 * angle), np.sin(0.5 * angle)
    q = np.zeros(np.shape(angle) + (4,))
    dq = np.zeros_like(q)
    q[..., 0], q[..., 1 + axis] = c, s
    dq[..., 0], dq[..., 1 + axis] = -0.5 * rate * s, 0.5 * rate * c
    return q, dq


@dataclass
class Truth:
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    omega_body: np.ndarray
    euler: np.ndarray  # yaw, pitch, roll
    euler_rate: np.ndarray


def truth(t) -> Truth:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    w, wz = W_EIGHT, W_Z
    p = np.stack([A_X * np.sin(w * t), 0.5 * A_Y * np.sin(2 * w * t), Z0 + A_Z * np.sin(wz * t)], -1)
    v = np.stack([A_X * w * np.cos(w * t), A_Y * w * np.cos(2 * w * t), A_Z * wz * np.cos(wz * t)], -1)
    a = np.stack(
        [-A_X * w**2 * np.sin(w * t), -2 * A_Y * w**2 * np.sin(2 * w * t), -A_Z * wz**2 * np.sin(wz * t)], -1
    )
    yaw, yaw_d = _angle(YAW, t)
    pitch, pitch_d = _angle(PITCH, t)
    roll, roll_d = _angle(ROLL, t)
    qz, dqz = _axis_quat(yaw, yaw_d, 2)
    qy, dqy = _axis_quat(pitch, pitch_d, 1)
    qx, dqx = _axis_quat(roll, roll_d, 0)
    q = qmul(qmul(qz, qy), qx)
    dq = qmul(qmul(dqz, qy), qx) + qmul(qmul(qz, dqy), qx) + qmul(qmul(qz, qy), dqx)
    omega = 2.0 * qmul(qconj(q), dq)[..., 1:]
    return Truth(
        t, p, v, a, q, dq, omega, np.stack([yaw, pitch, roll], -1), np.stack([yaw_d, pitch_d, roll_d], -1)
    )


# ------------------------------------------------------------------------------------------
# The trajectory is what it claims to be
# ------------------------------------------------------------------------------------------
def test_derivatives_match_finite_differences():
    t = np.linspace(0.0, 20.0, 401)
    h = 1e-5
    tr, tp, tm = truth(t), truth(t + h), truth(t - h)
    np.testing.assert_allclose((tp.p - tm.p) / (2 * h), tr.v, atol=1e-8)
    np.testing.assert_allclose((tp.v - tm.v) / (2 * h), tr.a, atol=1e-8)
    np.testing.assert_allclose((tp.q - tm.q) / (2 * h), tr.dq, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(tr.q, axis=-1), 1.0, atol=1e-14)
    # Body rate from the rotation itself: R^T dR/dt = [omega]x.
    dR = (rotmat(tp.q) - rotmat(tm.q)) / (2 * h)
    W = np.swapaxes(rotmat(tr.q), -1, -2) @ dR
    np.testing.assert_allclose(np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1), tr.omega_body, atol=1e-7)


def test_body_rate_matches_the_zyx_euler_kinematics():
    tr = truth(np.linspace(0.0, 20.0, 201))
    _, th, ph = tr.euler.T
    yd, thd, phd = tr.euler_rate.T
    omega = np.stack(
        [
            phd - yd * np.sin(th),
            thd * np.cos(ph) + yd * np.sin(ph) * np.cos(th),
            -thd * np.sin(ph) + yd * np.cos(ph) * np.cos(th),
        ],
        -1,
    )
    np.testing.assert_allclose(tr.omega_body, omega, atol=1e-12)


def test_trajectory_is_a_demanding_six_dof_flight():
    tr = truth(np.linspace(0.0, 20.0, 2001))
    speed = np.linalg.norm(tr.v, axis=-1)
    assert 1.2 < speed.max() < 2.0
    assert np.abs(tr.omega_body).max(axis=0).min() > 0.3  # every axis rotates
    tilt = np.degrees(np.arccos(rotmat(tr.q)[:, 2, 2]))
    assert 10.0 < tilt.max() < 30.0


# ------------------------------------------------------------------------------------------
# The simulation: SITL sensor models -> EKF, in the order the data would arrive
# ------------------------------------------------------------------------------------------
@dataclass
class SimResult:
    t: np.ndarray  # estimate times (IMU stamps)
    x: np.ndarray  # (n, 16) EKF state after each IMU sample
    P_diag: np.ndarray  # (n, 15)
    stale: np.ndarray
    accel_bias_true: np.ndarray
    gyro_bias_true: np.ndarray
    truth: Truth
    ekf: ErrorStateEkf
    mocap_results: list = field(default_factory=list)  # (t_capture, result)
    nees: np.ndarray | None = None

    def errors(self):
        tr = self.truth
        pos = np.linalg.norm(self.x[:, 0:3] - tr.p, axis=-1)
        vel = np.linalg.norm(self.x[:, 3:6] - tr.v, axis=-1)
        dq = qmul(qconj(tr.q), self.x[:, 6:10])
        att = 2.0 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=-1), np.abs(dq[:, 0]))
        return pos, vel, np.degrees(att)

    def window(self, t0, t1=np.inf):
        return (self.t >= t0) & (self.t < t1)


def default_sitl(**changes) -> SitlParams:
    return vary(load_sitl("default"), **changes) if changes else load_sitl("default")


def default_estimation(**changes) -> EstimationParams:
    """The default set, its IMU delay the SITL IMU's: :func:`sensor_events` delivers each 1 kHz
    sample as measured, stamped ``imu.delay_s`` late (the default set's delay also covers the
    averaging of two samples into a 500 Hz frame)."""
    return vary(load_estimation("default"), **{"imu.delay_s": default_sitl().imu.delay_s, **changes})


@dataclass
class Event:
    """One sensor event in arrival order: an IMU sample (with the true biases at its time) or a
    mocap frame."""

    t_s: float
    imu: object | None = None
    accel_bias: np.ndarray | None = None
    gyro_bias: np.ndarray | None = None
    mocap: object | None = None


def sensor_events(duration_s: float, seed: int, sitl: SitlParams | None = None) -> list[Event]:
    """The SITL IMU and mocap models on the analytic trajectory, as the companion would receive
    them. The IMU is measured at every physics step t_k (stamped t_k + delay, delivered then);
    the mocap model is asked at its exact capture times (so a frame's pose is the true pose at
    its capture time) and at every physics step (to deliver the frames that have arrived)."""
    sitl = sitl or default_sitl()
    rng = np.random.default_rng(seed)
    imu = ImuModel(sitl.imu, np.random.default_rng(rng.integers(2**63)))
    moc = MocapModel(sitl.mocap, np.random.default_rng(rng.integers(2**63)))
    dt = 1.0 / sitl.imu.rate_hz
    n = int(round(duration_s / dt))
    t_phys = np.arange(n) * dt
    tr = truth(t_phys)
    R = rotmat(tr.q)
    period = 1.0 / sitl.mocap.rate_hz
    t_caps = np.arange(int(duration_s / period) + 2) * period
    tc_truth = truth(t_caps)
    events: list[Event] = []
    imu_queue: list[Event] = []
    j_cap = 0
    for k in range(n):
        now = t_phys[k]
        arrived = []
        while j_cap < len(t_caps) and t_caps[j_cap] <= now + 1e-12:
            arrived += moc.measure(t_caps[j_cap], tc_truth.p[j_cap], tc_truth.q[j_cap])
            j_cap += 1
        arrived += moc.measure(now, tr.p[k], tr.q[k])
        s = imu.measure(now, R[k], tr.omega_body[k], tr.a[k], GRAVITY)
        imu_queue.append(Event(s.t_s, s, imu.accel_bias_mps2.copy(), imu.gyro_bias_rad_s.copy()))
        due = [Event(m.t_arrival_s, mocap=m) for m in arrived]
        while imu_queue and imu_queue[0].t_s <= now + 1e-12:
            due.append(imu_queue.pop(0))
        due.sort(key=lambda e: (e.t_s, e.mocap is not None))
        events += due
    return events


def simulate(
    duration_s: float = 20.0,
    seed: int = 1,
    sitl: SitlParams | None = None,
    est: EstimationParams | None = None,
    ignore_latency: bool = False,
    corrupt: dict | None = None,
    events: list[Event] | None = None,
) -> SimResult:
    """Feed :func:`sensor_events` to a fresh EKF and record its state after every IMU sample.

    ``ignore_latency`` stamps each pose with its arrival time instead of its capture time.
    ``corrupt`` maps a frame number to a function (p, q) -> (p, q) applied before the EKF.
    """
    est = est or default_estimation()
    events = events if events is not None else sensor_events(duration_s, seed, sitl)
    corrupt = corrupt or {}
    ekf = ErrorStateEkf(est, GRAVITY)
    n = sum(1 for e in events if e.imu is not None)
    xs = np.empty((n, 16))
    Pd = np.empty((n, 15))
    stale = np.empty(n, dtype=bool)
    ts = np.empty(n)
    ba_true = np.empty((n, 3))
    bg_true = np.empty((n, 3))
    results = []
    k = 0
    for e in events:
        if e.imu is not None:
            ekf.predict_imu(e.imu)
            if ekf.initialized:
                ts[k] = ekf.t_s  # the estimate's time: the sample's measurement time
                xs[k] = ekf.state
                Pd[k] = np.diagonal(ekf.kf.P)
                stale[k] = ekf.stale
                ba_true[k] = e.accel_bias
                bg_true[k] = e.gyro_bias
                k += 1
            continue
        m = e.mocap
        if m.occluded:
            results.append((m.t_capture_s, ekf.update_mocap_sample(m)))
            continue
        p, q = m.p_world_m, m.q_wxyz
        if m.frame_number in corrupt:
            p, q = corrupt[m.frame_number](p, q)
        t_stamp = m.t_arrival_s if ignore_latency else m.t_capture_s
        results.append((m.t_capture_s, ekf.update_mocap(t_stamp, p, q)))
    ts, xs, Pd, stale = ts[:k], xs[:k], Pd[:k], stale[:k]
    return SimResult(ts, xs, Pd, stale, ba_true[:k], bg_true[:k], truth(ts), ekf, results)
