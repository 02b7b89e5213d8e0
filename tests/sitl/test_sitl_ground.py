"""The floor and the landing gear: rest, lift-off, touchdown, friction; off by default."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, vary
from sitl.plant import Plant

from .conftest import sitl


@pytest.fixture(scope="module")
def ground_params():
    return sitl("ground")


def _plant(nominal, params, seed=0):
    return Plant(nominal, params, seed=seed)


def test_ground_is_off_by_default(nominal):
    p = Plant(nominal, sitl("default"))
    assert p.ground is None
    p.step(p.hover_rotor_speeds(), None, 0.01)
    assert np.all(p.state.ground_force_world_n == 0.0)
    assert np.all(p.sensors().truth.ground_force_world_n == 0.0)
    with pytest.raises(ValueError, match="no ground"):
        p.ground_rest_pose()


def test_ground_needs_the_semi_implicit_integrator(ground_params):
    with pytest.raises(ParameterError, match="ground.enabled"):
        vary(ground_params, **{"physics.integrator": "rk4"})


def test_rest_with_zero_thrust_is_stationary(nominal, ground_params):
    p = _plant(nominal, ground_params)
    q0 = p.ground_rest_pose(0.3, -0.2, 0.7)
    p.reset(q0, omega_rotor0=np.zeros(4))
    p.step(np.zeros(4), None, 0.5)  # settle the arm's off-centre weight onto the feet
    qa = p.state.q.copy()
    qs = []
    for _ in range(1500):
        p.step(np.zeros(4), None)
        qs.append(p.state.q.copy())
    qs = np.array(qs)
    st = p.state
    # the base does not move (the arm's servo limit cycle of one encoder tick is the only motion)
    assert np.ptp(qs[:, 0:3], axis=0).max() < 2e-5
    assert np.ptp(qs[:, 3:7], axis=0).max() < 2e-4
    assert np.linalg.norm(qs[-1, 0:2] - q0[0:2]) < 2e-3  # settled where it was put
    assert np.abs(st.v[0:6]).max() < 2e-3
    # the feet carry the weight, friction nothing
    assert st.ground_feet_in_contact == 4
    np.testing.assert_allclose(st.ground_force_world_n[2], p.dyn.m * p.dyn.g, rtol=2e-3)
    assert np.linalg.norm(st.ground_force_world_n[0:2]) < 1e-3
    # the rest height helper is the static equilibrium (to the arm's small pitch)
    assert abs(qa[2] - q0[2]) < 2e-4


def test_lift_off_when_thrust_exceeds_weight(nominal, ground_params):
    p = _plant(nominal, ground_params)
    q0 = p.ground_rest_pose()
    w_hover = p.hover_rotor_speeds(q0)
    sink = p.dyn.m * p.dyn.g / (4 * ground_params.ground.stiffness_n_per_m)
    # below the weight the vehicle stays down (the gear only unloads)
    p.reset(q0, omega_rotor0=np.zeros(4))
    p.step(0.97 * w_hover, None, 0.5)
    assert p.state.ground_feet_in_contact == 4
    assert -1e-4 < p.state.q[2] - q0[2] < sink
    # above it (rotors spinning up from rest), it leaves the floor and climbs at (T - W) / m
    p.reset(q0, omega_rotor0=np.zeros(4))
    t, vz = [], []
    for _ in range(1000):
        p.step(1.03 * w_hover, None)
        t.append(p.t_s)
        vz.append(p.state.v[2])
    st = p.state
    assert st.ground_feet_in_contact == 0 and np.all(st.ground_force_world_n == 0.0)
    assert st.q[2] - q0[2] > 0.2
    t, vz = np.array(t), np.array(vz)
    late = t > 0.4
    a_fit = np.polyfit(t[late], vz[late], 1)[0]
    assert a_fit == pytest.approx((1.03**2 - 1.0) * p.dyn.g, rel=0.05)


def test_touchdown_at_0_4_m_s_settles_without_bouncing(nominal, ground_params):
    p = _plant(nominal, ground_params)
    q_rest = p.ground_rest_pose()
    w_hover = p.hover_rotor_speeds(q_rest)
    q0 = q_rest.copy()
    q0[2] += 0.002  # 2 mm above the rest height: the feet are just above the floor
    p.reset(q0, v0=np.r_[0.0, 0.0, -0.4, np.zeros(5)], omega_rotor0=w_hover)
    zs, vz, contact = [], [], []
    for k in range(1500):
        p.step(w_hover if k < 20 else np.zeros(4), None)  # motors off right after touchdown
        st = p.state
        zs.append(st.q[2])
        vz.append(st.v[2])
        contact.append(st.ground_feet_in_contact)
    zs, vz, contact = np.array(zs), np.array(vz), np.array(contact)
    first = int(np.argmax(contact > 0))
    assert first > 0 and vz[first - 1] == pytest.approx(-0.4, abs=0.01)  # it arrived at 0.4 m/s
    # no bounce: once down, the feet never all leave the floor and the base never rises
    # more than a millimetre above its rest height
    assert np.all(contact[first:] > 0)
    assert zs[first:].max() - q_rest[2] < 1e-3
    assert q_rest[2] - zs.min() < 0.01  # the gear stops it within a centimetre
    st = p.state
    assert np.abs(st.v[0:6]).max() < 1e-3
    assert abs(st.q[2] - q_rest[2]) < 5e-4


def test_feet_stick_below_mu_w_and_slide_above(nominal, ground_params):
    out = {}
    # a push at the base CoG along -x (the arm points to +x: pushed forwards at 6.5 N the vehicle
    # would tip over its front feet before sliding)
    for push in (-3.0, -6.5):
        params = vary(ground_params, **{"disturbances.wind_force_world_n": np.array([push, 0.0, 0.0])})
        p = _plant(nominal, params)
        weight, mass = p.dyn.m * p.dyn.g, p.dyn.m
        q0 = p.ground_rest_pose()
        p.reset(q0, omega_rotor0=np.zeros(4))
        p.step(np.zeros(4), None, 0.5)
        x0, v0 = p.state.q[0], p.state.v[0]
        p.step(np.zeros(4), None, 0.5)
        out[push] = (p.state.q[0] - x0, p.state.v[0] - v0, p.state)
    mu = ground_params.ground.friction_mu
    assert 3.0 < mu * weight < 6.5
    dx, dv, st = out[-3.0]
    assert abs(dx) < 1e-5 and abs(st.v[0]) < 1e-4  # sticks: no creep
    assert st.ground_force_world_n[0] == pytest.approx(3.0, abs=0.01)
    dx, dv, st = out[-6.5]
    assert st.ground_feet_in_contact == 4  # slides upright
    a = -(6.5 - mu * weight) / mass
    assert dv / 0.5 == pytest.approx(a, rel=0.1)  # slides at Coulomb friction
    assert st.ground_force_world_n[0] == pytest.approx(mu * st.ground_force_world_n[2], rel=2e-2)


def test_rest_pose_refuses_a_tool_tip_under_the_floor(nominal):
    """Arm down and forward, (1.0, 0.5) rad, puts the tool tip about 9 cm under the floor: refused,
    naming the pose, the tip's depth and the rule. A pose with the tip above the floor is kept."""
    p = _plant(nominal, sitl("ground"))
    with pytest.raises(ValueError, match=r"eta = \(1, 0.5\) rad .* 9\.\d cm under the floor .* at or above"):
        p.ground_rest_pose(eta_rad=(1.0, 0.5))
    q = p.ground_rest_pose(eta_rad=(0.3, 0.0))
    np.testing.assert_array_equal(q[7:9], [0.3, 0.0])
    p.reset(q, omega_rotor0=np.zeros(4))
    assert p.state.contact.p_ee_world_m[2] >= p.ground.height
