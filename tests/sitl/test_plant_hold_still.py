"""``Plant.hold_still``: the vehicle held at its pose (a stand) while the clock and the sensors
run, so that an estimator can settle before an experiment that starts in the air."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.model.so3 import quat_to_rot_np
from sitl.plant import Plant

from .conftest import nominal_vehicle, sitl


def _tilted_plant(t0_s: float) -> tuple[Plant, np.ndarray]:
    p = Plant(nominal_vehicle(), sitl(), seed=3)
    half = 0.5 * np.deg2rad(20.0)
    q0 = np.array([0.3, -0.2, 1.1, np.cos(half), np.sin(half), 0.0, 0.0, 0.4, -0.3])
    p.reset(q0, np.zeros(8), None, t0_s=t0_s)
    return p, p.state.q.copy()  # (the quaternion normalised by the reset)


def test_held_still_the_pose_stays_and_the_sensors_see_a_vehicle_at_rest():
    p, q0 = _tilted_plant(-2.0)
    s = p.params
    got = {"imu": [], "mocap": [], "joints": [], "rotors": []}
    for _ in range(1000):  # 2 s in 2 ms steps
        p.hold_still(0.002)
        b = p.sensors()
        for k in got:
            got[k] += getattr(b, k)
    assert p.t_s == pytest.approx(0.0, abs=1e-9)
    assert np.array_equal(p.state.q, q0) and not p.state.v.any()
    # the IMU: gravity's reaction in B plus the bias (the rotor speeds make no force here)
    R = quat_to_rot_np(q0[3:7])
    f = np.array([x.specific_force_mps2_body for x in got["imu"]])
    w = np.array([x.gyro_rad_s_body for x in got["imu"]])
    assert len(f) == pytest.approx(2.0 * s.imu.rate_hz, abs=2)
    assert np.allclose(f.mean(axis=0), R.T @ [0.0, 0.0, 9.81] + s.imu.accel_bias_initial_mps2, atol=0.005)
    assert np.allclose(w.mean(axis=0), s.imu.gyro_bias_initial_rad_s, atol=0.0005)
    # the mocap: the pose with its noise, at its rate
    pm = np.array([m.p_world_m for m in got["mocap"]])
    assert len(pm) == pytest.approx(2.0 * s.mocap.rate_hz * (1 - s.mocap.dropout_probability), rel=0.03)
    assert np.allclose(
        pm.mean(axis=0), q0[0:3], atol=3 * s.mocap.position_noise_std_m / np.sqrt(len(pm)) + 1e-5
    )
    assert pm.std(axis=0) == pytest.approx([s.mocap.position_noise_std_m] * 3, rel=0.2)
    assert np.allclose(got["joints"][-1].eta_rad, q0[7:9], atol=0.002)
    assert got["rotors"] and np.allclose(got["rotors"][-1].omega_rad_s, p.state.rotor_speed_rad_s, atol=25.0)


def test_hold_still_takes_whole_physics_steps_only():
    p, _ = _tilted_plant(0.0)
    for bad in (0.0, -0.002, 0.0015):
        with pytest.raises(ValueError, match="whole multiple of the physics step"):
            p.hold_still(bad)
