"""The arm servos behave like Dynamixel position servos with their limits, not like the PD
model (4-13) the NMPC assumes."""

from __future__ import annotations

import numpy as np

from sitl.plant import Plant
from sitl.stabiliser import HoldStabiliser

from .conftest import nominal_vehicle, sitl


def held_plant(params):
    plant = Plant(nominal_vehicle(), params, seed=0)
    q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    plant.reset(q0)
    return plant, HoldStabiliser(plant, q0[0:3])


def fly(plant, st, goal, t_s, dt=0.002):
    log = []
    for _ in range(round(t_s / dt)):
        plant.step(st.command(), goal, dt)
        s = plant.state
        log.append((s.t_s, *s.q[7:9], *s.v[6:8], *s.servo["torque_nm"], *s.servo["velocity_command_rad_s"]))
    return np.array(log)


def test_step_response_respects_velocity_and_torque_limits_and_settles():
    params = sitl()
    sp = params.servos
    plant, st = held_plant(params)
    goal = (0.6, -0.4)
    log = fly(plant, st, goal, 1.5)
    eta = log[:, 1:3]
    eta_dot = log[:, 3:5]
    tau = log[:, 5:7]
    assert np.max(np.abs(log[:, 7:9])) <= sp.velocity_limit_rad_s + 1e-12  # commanded velocity limit
    assert np.max(np.abs(eta_dot)) <= 1.1 * sp.velocity_limit_rad_s  # the velocity loop tracks it
    assert np.all(np.abs(tau) <= np.asarray(sp.torque_limit_nm) + 1e-12)
    # settles within two encoder ticks
    assert np.all(np.abs(eta[-1] - goal) <= 2 * sp.tick_rad)
    # velocity-limited: the first joint cannot cover 0.6 rad faster than at the limit speed
    t90 = log[np.argmax(eta[:, 0] >= 0.9 * 0.6), 0]
    assert t90 >= 0.9 * 0.6 / sp.velocity_limit_rad_s


def test_servo_differs_from_the_pd_arm_model_4_13():
    """The NMPC's arm model eta_ddot = kp (eta_ref - eta) - kd eta_dot (kp 100, kd 20, Table 5-4)
    is not what the plant does: the responses differ clearly."""
    params = sitl()
    plant, st = held_plant(params)
    log = fly(plant, st, (0.6, 0.0), 0.6, dt=0.001)
    t = log[:, 0]
    # PD model, integrated finely
    kp, kd = 100.0, 20.0
    x, xd, h = 0.0, 0.0, 1e-4
    pd = []
    k = 0
    for tk in t:
        while k * h < tk - 1e-12:
            xdd = kp * (0.6 - x) - kd * xd
            xd += h * xdd
            x += h * xd
            k += 1
        pd.append(x)
    assert np.max(np.abs(np.array(pd) - log[:, 1])) > 0.05


def test_torque_limit_below_the_gravity_load_cannot_hold_the_arm():
    params = sitl(**{"servos.torque_limit_nm": [0.05, 0.05]})
    plant, st = held_plant(params)
    g_joint = abs(plant.gravity(plant.state.q)[6])
    assert g_joint > 0.05  # the nominal arm needs about 0.15 N m
    log = fly(plant, st, (0.0, 0.0), 0.5)
    assert abs(log[-1, 1]) > 0.3  # it sags far from the goal
    assert np.all(np.abs(log[:, 5]) <= 0.05 + 1e-12)


def test_goal_outside_the_joint_limits_is_clipped():
    params = sitl()
    plant, st = held_plant(params)
    lim = plant.vehicle.arm.joint_max_rad[0]
    plant.step(st.command(), (10.0, 0.0), 0.002)
    goal = plant.state.servo["goal_rad"][0]
    tick = params.servos.tick_rad
    assert lim - tick < goal <= lim  # the last tick inside the limit
    assert goal == tick * round(goal / tick)


def test_goal_register_holds_the_goal_on_the_tick_grid():
    """A goal between two ticks is held as the nearest tick, as a Dynamixel's goal-position
    register (in ticks) holds it."""
    params = sitl()
    tick = params.servos.tick_rad
    plant, st = held_plant(params)
    plant.step(st.command(), (100.3 * tick, -50.6 * tick), 0.002)
    np.testing.assert_array_equal(plant.state.servo["goal_rad"], [100 * tick, -51 * tick])


def test_reset_between_ticks_is_at_rest():
    """Reset with joint angles between ticks: goal and set point are the tick the encoder reads,
    so the servos hold the gravity torque with no position error and the joints stay at rest
    (without the rounding they hunt about 0.16 rad/s)."""
    params = sitl()
    tick = params.servos.tick_rad
    plant = Plant(nominal_vehicle(), params, seed=0)
    q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 100.4 * tick, -60.3 * tick])
    plant.reset(q0)
    st = HoldStabiliser(plant, q0[0:3])
    log = fly(plant, st, None, 1.0, dt=0.001)
    assert np.max(np.abs(log[:, 3:5])) < 1e-9  # joint rates
    assert np.max(np.abs(log[:, 1:3] - q0[7:9])) < 1e-9


def test_torque_disabled_leaves_the_joint_limp():
    params = sitl()
    plant, st = held_plant(params)
    plant.set_servo_torque_enabled(False)
    log = fly(plant, st, (0.0, 0.0), 0.3)
    assert np.all(log[:, 5:7] == 0.0)
    assert abs(log[-1, 1]) > 0.1  # the arm falls


def test_pd_model_servo_follows_4_13_exactly_while_the_base_moves():
    """servos.model = 'pd_model' (the thesis's simulated arm): every step's joint acceleration is
    kp (goal - eta) - kd eta_dot of the step's start, although the base reacts to the arm; the
    joint angle matches the PD model integrated the same way (symplectic Euler)."""
    params = sitl(**{"servos.model": "pd_model"})
    kp, kd = params.servos.pd_model_kp_per_s2, params.servos.pd_model_kd_per_s
    plant, st = held_plant(params)
    goal = (0.6, -0.3)
    h = 1.0 / params.physics.rate_hz
    x, xd = np.zeros(2), np.zeros(2)
    base_moved = 0.0
    for _ in range(round(0.6 / h)):
        q0, v0 = plant.state.q.copy(), plant.state.v.copy()
        plant.step(st.command(), goal)
        s = plant.state
        np.testing.assert_allclose(s.v_dot[6:8], kp * (np.array(goal) - q0[7:9]) - kd * v0[6:8], atol=1e-9)
        xdd = kp * (np.array(goal) - x) - kd * xd
        xd = xd + h * xdd
        x = x + h * xd
        base_moved = max(base_moved, float(np.max(np.abs(s.v[3:6]))))
    np.testing.assert_allclose(plant.state.q[7:9], x, atol=1e-9)
    assert base_moved > 1e-3  # the arm's reaction turned the base: the joint torque is not trivial
