"""Sensor models: noise statistics, bias random walk, rates, delays, dropouts, calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.plant import Plant
from sitl.sensors import ImuModel, JointEncoderModel, MocapModel, RotorTelemetryModel

from .conftest import nominal_vehicle, random_rotation, sitl

G = 9.81


def rel(a, b):
    return abs(a - b) / abs(b)


def test_imu_white_noise_std_matches_density():
    p = sitl(
        **{"imu.gyro_bias_random_walk_rad_s2_sqrt_hz": 0.0, "imu.accel_bias_random_walk_mps3_sqrt_hz": 0.0}
    ).imu
    imu = ImuModel(p, np.random.default_rng(1))
    n = 20000
    g = np.empty((n, 3))
    a = np.empty((n, 3))
    R = random_rotation(np.random.default_rng(2))
    for k in range(n):
        s = imu.measure(k / p.rate_hz, R, np.zeros(3), np.zeros(3), G)
        g[k] = s.gyro_rad_s_body - imu.gyro_bias_rad_s
        a[k] = s.specific_force_mps2_body - imu.accel_bias_mps2
    sg = p.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(p.rate_hz)
    sa = p.accel_noise_density_mps2_sqrt_hz * math.sqrt(p.rate_hz)
    for i in range(3):
        assert rel(np.std(g[:, i]), sg) < 0.03
        assert rel(np.std(a[:, i]), sa) < 0.03
    assert np.allclose(np.mean(g, axis=0), 0.0, atol=4 * sg / math.sqrt(n))
    # at rest the accelerometer reads R^T [0, 0, g] (specific force, up)
    assert np.allclose(np.mean(a, axis=0), R.T @ [0, 0, G], atol=4 * sa / math.sqrt(n))
    # the biases are the configured initial biases (no random walk here)
    assert np.allclose(imu.gyro_bias_rad_s, p.gyro_bias_initial_rad_s)


def test_imu_bias_random_walk_and_bias_in_the_output():
    p = sitl(
        **{
            "imu.gyro_noise_density_rad_s_sqrt_hz": 0.0,
            "imu.accel_noise_density_mps2_sqrt_hz": 0.0,
            "imu.gyro_bias_random_walk_rad_s2_sqrt_hz": 1e-3,
            "imu.accel_bias_random_walk_mps3_sqrt_hz": 2e-2,
        }
    ).imu
    imu = ImuModel(p, np.random.default_rng(3))
    n = 20000
    bg = np.empty((n, 3))
    ba = np.empty((n, 3))
    w = np.array([0.1, -0.2, 0.3])
    for k in range(n):
        s = imu.measure(k / p.rate_hz, np.eye(3), w, np.zeros(3), G)
        bg[k] = imu.gyro_bias_rad_s
        ba[k] = imu.accel_bias_mps2
        assert np.allclose(s.gyro_rad_s_body, w + bg[k], atol=1e-15)
        assert np.allclose(s.specific_force_mps2_body, [0, 0, G] + ba[k], atol=1e-12)
    dt = 1.0 / p.rate_hz
    for i in range(3):
        assert rel(np.std(np.diff(bg[:, i])), 1e-3 * math.sqrt(dt)) < 0.03
        assert rel(np.std(np.diff(ba[:, i])), 2e-2 * math.sqrt(dt)) < 0.03
    assert np.allclose(bg[0], p.gyro_bias_initial_rad_s)  # the first sample does not walk


def test_imu_sample_is_stamped_after_its_delay_and_rejects_bad_input():
    p = sitl(**{"imu.delay_s": 0.004}).imu
    imu = ImuModel(p, np.random.default_rng(0))
    assert imu.measure(1.0, np.eye(3), np.zeros(3), np.zeros(3), G).t_s == pytest.approx(1.004)
    with pytest.raises(ValueError, match="backwards"):
        imu.measure(0.5, np.eye(3), np.zeros(3), np.zeros(3), G)
    with pytest.raises(ValueError, match="R_IB"):
        imu.measure(2.0, np.eye(2), np.zeros(3), np.zeros(3), G)
    with pytest.raises(ValueError, match="omega_b_body"):
        imu.measure(2.0, np.eye(3), np.zeros(2), np.zeros(3), G)


def mocap_run(params, t_end=20.0, dt=1e-4, p=None, q=None, seed=0):
    m = MocapModel(params, np.random.default_rng(seed))
    p = np.zeros(3) if p is None else p
    q = np.array([1.0, 0, 0, 0]) if q is None else q
    out = []
    for k in range(round(t_end / dt)):
        out += m.measure(k * dt, p, q)
    return m, out


def test_mocap_rate_latency_and_noise():
    params = sitl(**{"mocap.dropout_probability": 0.0}).mocap
    m, out = mocap_run(params, 10.0)
    tc = np.array([s.t_capture_s for s in out])
    ta = np.array([s.t_arrival_s for s in out])
    assert abs(np.mean(np.diff(tc)) - 1.0 / params.rate_hz) < 2e-4
    lat = ta - tc
    assert np.all(lat >= params.latency_s - 1e-12)
    assert (
        abs(np.mean(lat) - (params.latency_s + params.latency_jitter_std_s * math.sqrt(2 / math.pi))) < 1e-4
    )
    assert np.all(np.diff(ta) >= 0.0)  # delivered in order
    assert [s.frame_number for s in out] == list(range(1, len(out) + 1))
    pos = np.array([s.p_world_m for s in out])
    for i in range(3):
        assert rel(np.std(pos[:, i]), params.position_noise_std_m) < 0.06
    # attitude noise: rotation vector of q_true^-1 q_meas (q_true = identity here)
    qs = np.array([s.q_wxyz for s in out])
    rv = 2.0 * qs[:, 1:4] * np.sign(qs[:, :1])
    for i in range(3):
        assert rel(np.std(rv[:, i]), params.attitude_noise_std_rad) < 0.06
    assert np.allclose(np.linalg.norm(qs, axis=1), 1.0)


def test_mocap_latency_is_exact_without_jitter():
    params = sitl(**{"mocap.latency_jitter_std_s": 0.0, "mocap.dropout_probability": 0.0}).mocap
    m = MocapModel(params, np.random.default_rng(0))
    got = m.measure(0.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert got == []
    assert m.measure(params.latency_s - 1e-6, np.zeros(3), np.array([1.0, 0, 0, 0])) == []
    got = m.measure(params.latency_s, np.zeros(3), np.array([1.0, 0, 0, 0]))
    assert (
        len(got) == 1 and got[0].t_capture_s == 0.0 and got[0].t_arrival_s == pytest.approx(params.latency_s)
    )


def test_mocap_dropouts_and_occlusion_windows():
    params = sitl(**{"mocap.dropout_probability": 0.2, "mocap.occlusion_windows_s": [[2.0, 3.0]]}).mocap
    m, out = mocap_run(params, 10.0, dt=1e-3)
    frac = m.frames_dropped / m.frames_captured
    n = m.frames_captured
    assert abs(frac - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    assert len(out) + m.frames_dropped + m.frames_in_flight == n
    assert m.frames_in_flight <= 2  # latency 10 ms at 120 Hz
    frames = np.array([s.frame_number for s in out])
    assert np.all(np.diff(frames) >= 1) and np.any(np.diff(frames) > 1)  # gaps show lost frames
    occ = [s for s in out if s.occluded]
    assert occ and all(2.0 <= s.t_capture_s < 3.0 for s in occ)
    assert all(np.all(np.isnan(s.p_world_m)) and np.all(np.isnan(s.q_wxyz)) for s in occ)
    assert all(not s.occluded for s in out if not (2.0 <= s.t_capture_s < 3.0))
    assert all(np.all(np.isfinite(s.p_world_m)) for s in out if not s.occluded)


def euler_rp_deg(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return math.degrees(roll), math.degrees(pitch)


@pytest.mark.parametrize("yaw", [0.0, 1.2])
def test_mocap_calibration_offset_reads_as_roll_pitch_of_a_level_vehicle(yaw):
    params = sitl(
        "physical_like", **{"mocap.attitude_noise_std_rad": 0.0, "mocap.position_noise_std_m": 0.0}
    ).mocap
    q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    _, out = mocap_run(params, 0.2, dt=1e-3, q=q)
    roll, pitch = euler_rp_deg(out[0].q_wxyz)
    assert roll == pytest.approx(-1.8, abs=1e-9)
    assert pitch == pytest.approx(1.3, abs=1e-9)
    assert np.allclose(out[0].p_world_m, 0.0)


def test_joint_encoder_quantises_and_delays():
    p = sitl(**{"joint_encoders.delay_s": 0.005}).joint_encoders
    tick = 2 * math.pi / 4096
    enc = JointEncoderModel(p, tick, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for _ in range(200):
        eta = rng.uniform(-2, 2, size=2)
        s = enc.measure(0.3, eta)
        ticks = s.eta_rad / tick
        assert np.allclose(ticks, np.round(ticks), atol=1e-9)
        assert np.all(np.abs(s.eta_rad - eta) <= tick / 2 + 1e-12)
        assert s.t_s == pytest.approx(0.305)


def test_rotor_telemetry_noise_resolution_delay():
    p = sitl(
        **{"rotor_telemetry.noise_std_rad_s": 5.0, "rotor_telemetry.resolution_rad_s": 0.5}
    ).rotor_telemetry
    tel = RotorTelemetryModel(p, np.random.default_rng(0))
    w = np.array([900.0, 1000.0, 1100.0, 1200.0])
    x = np.array([tel.measure(0.1, w).omega_rad_s for _ in range(20000)])
    assert np.allclose(x / 0.5, np.round(x / 0.5))
    for i in range(4):
        assert rel(np.std(x[:, i]), math.sqrt(25.0 + 0.5**2 / 12)) < 0.03
        assert abs(np.mean(x[:, i]) - w[i]) < 0.2
    assert tel.measure(0.1, w).t_s == pytest.approx(0.1 + p.delay_s)


def test_plant_delivers_each_sample_once_at_its_rate_with_truth_beside_it():
    params = sitl(**{"mocap.dropout_probability": 0.0})
    plant = Plant(nominal_vehicle(), params, seed=4)
    plant.reset(np.array([0, 0, 1.0, 1, 0, 0, 0, 0.3, 0.0]))
    w = plant.hover_rotor_speeds()
    imu, moc, joints, rot, truth_t, truth_w = [], [], [], [], [], []
    for _ in range(500):
        plant.step(w, (0.3, 0.0), 0.002)
        b = plant.sensors()
        imu += b.imu
        moc += b.mocap
        joints += b.joints
        rot += b.rotors
        truth_t += list(b.truth.t_s)
        truth_w += list(b.truth.v[:, 3:6])
        assert all(s.t_s <= plant.t_s + 1e-12 for s in b.imu)
        assert all(s.t_arrival_s <= plant.t_s + 1e-12 for s in b.mocap)
    T = plant.t_s
    p = params
    assert abs(len(imu) - p.imu.rate_hz * (T - p.imu.delay_s)) <= 2
    assert abs(len(joints) - p.joint_encoders.rate_hz * (T - p.joint_encoders.delay_s)) <= 2
    assert abs(len(rot) - p.rotor_telemetry.rate_hz * (T - p.rotor_telemetry.delay_s)) <= 2
    assert abs(len(moc) - p.mocap.rate_hz * (T - p.mocap.latency_s)) <= 3
    stamps = np.array([s.t_s for s in imu])
    assert np.all(np.diff(stamps) > 0.0)  # each once, in order
    # truth rows are recorded at each IMU sample's physical time: stamp = truth time + delay
    assert np.allclose(stamps, np.array(truth_t[: len(stamps)]) + p.imu.delay_s)
    # the gyro minus truth minus the true bias is white noise of the configured std
    gyro = np.array([s.gyro_rad_s_body for s in imu])
    truth_w = np.array(truth_w[: len(imu)])
    resid = gyro - truth_w - np.array(p.imu.gyro_bias_initial_rad_s)
    sg = p.imu.gyro_noise_std_rad_s
    assert np.all(np.abs(np.std(resid, axis=0) - sg) < 0.1 * sg)
    # joint samples are the servo encoder readings
    eta = np.array([s.eta_rad for s in joints])
    assert np.all(np.abs(eta[:, 0] - 0.3) < 3 * p.servos.tick_rad)
    # nothing is delivered twice
    assert plant.sensors().imu == []


def test_sensor_delay_in_the_plant_shows_older_physics():
    """A sample stamped t measures the state at t - delay (detectable on a fast manoeuvre)."""
    params = sitl(
        **{
            "imu.gyro_noise_density_rad_s_sqrt_hz": 0.0,
            "imu.gyro_bias_random_walk_rad_s2_sqrt_hz": 0.0,
            "imu.delay_s": 0.005,
        }
    )
    plant = Plant(nominal_vehicle(), params, seed=0)
    w = plant.hover_rotor_speeds()
    w_roll = w * np.array([1.05, 0.95, 0.95, 1.05])  # spin up a rate
    plant.step(w_roll, None, 0.2)
    b = plant.sensors()
    t_true = b.truth.t_s
    for s in b.imu[-20:]:
        k = int(np.argmin(np.abs(t_true - (s.t_s - 0.005))))
        assert abs(t_true[k] - (s.t_s - 0.005)) < 1e-9
        assert np.allclose(
            s.gyro_rad_s_body - params.imu.gyro_bias_initial_rad_s, b.truth.v[k, 3:6], atol=1e-12
        )


def test_a_plant_without_sensors_flies_the_same_and_says_so():
    """sample_sensors=False (the in-process runner's truth feedback): the same physics, and a
    clear error instead of an empty sensor batch."""
    params = sitl("hover_disturbance")
    runs = []
    for sample in (True, False):
        plant = Plant(nominal_vehicle(), params, seed=3, sample_sensors=sample)
        q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.3, 0.0])
        plant.reset(q0)
        w = plant.hover_rotor_speeds(q0)
        for _ in range(400):
            plant.step(w * 1.01, (0.5, -0.2), 0.002)
        runs.append((plant.state.q.copy(), plant.state.v.copy()))
        if not sample:
            with pytest.raises(RuntimeError, match="sample_sensors=False"):
                plant.sensors()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
