"""The flight-controller emulator's transport-free core: arming with ACKs, commands only when
armed, clipping and guards, the command-timeout failsafe (flag, STATUSTEXT, safe motors), the
failsafe landing, and the sensor frames (rate, units, flags) against the plant's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsam_companion.io.mavlink import (
    MavlinkCodec,
    decode_sensor,
    dialect,
    joint_position_cmd,
    rotor_speed_cmd,
)
from sitl.autopilot import (
    FLAG_ARMED,
    FLAG_CMD_TIMEOUT,
    FORCE_DISARM,
    MODE_FAILSAFE_LAND,
    FlightController,
)
from sitl.plant import Plant
from sitl.stabiliser import HoldStabiliser

from .conftest import sitl

GCS = (1, 191)  # the companion's system / component
_tx = MavlinkCodec(*GCS)
_rx = MavlinkCodec(1, 1)


def wire(msg):
    """``msg`` as the FC receives it: encoded by the companion, decoded by the FC's parser."""
    out = _rx.feed(_tx.encode(msg))
    assert len(out) == 1
    return out[0]


def arm_cmd(arm: bool = True, param2: float = 0.0):
    return wire(
        dialect.MAVLink_command_long_message(
            1, 1, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if arm else 0.0, param2, 0, 0, 0, 0, 0
        )
    )


def texts(msgs) -> list[str]:
    return [m.text for m in msgs if m.get_msgId() == dialect.MAVLINK_MSG_ID_STATUSTEXT]


def acks(msgs) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_ACK]


def make(nominal, name="ground", seed=0, in_air=False, **changes):
    p = Plant(nominal, sitl(name, **changes), seed=seed)
    if in_air:
        q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        p.reset(q0)
    else:
        p.reset(p.ground_rest_pose(), omega_rotor0=np.zeros(4))
    return p, FlightController(p)


class Runner:
    """Steps an FC and collects everything it emitted; ``feed(t) -> [messages]`` is called
    before every physics step (the companion's side)."""

    def __init__(self, fc):
        self.fc = fc
        self.frames = []
        self.events = []
        self.replies = []

    def handle(self, msg):
        r = self.fc.handle(msg)
        self.replies += r
        return r

    def run(self, duration_s, feed=None):
        n = round(duration_s / self.fc.plant.h)
        for _ in range(n):
            if feed is not None:
                for m in feed(self.fc.t_s) or ():
                    self.handle(m)
            out = self.fc.step()
            self.events += out.events
            if out.sensor is not None:
                self.frames.append((self.fc.t_s, decode_sensor(wire(out.sensor))))
        return self

    @property
    def last_sample_us(self):
        return self.frames[-1][1].sample_time_us if self.frames else 0


def test_arm_and_disarm_are_acknowledged_and_reported(nominal):
    _, fc = make(nominal)
    r = Runner(fc)
    assert fc.heartbeat_status() == (dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, dialect.MAV_STATE_STANDBY)
    r.run(0.05)
    assert all(not (s.status_flags & FLAG_ARMED) for _, s in r.frames)
    out = r.handle(arm_cmd(True))
    assert acks(out) == [(dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_RESULT_ACCEPTED)]
    assert texts(out) == ["Armed"] and fc.armed
    base, custom, status = fc.heartbeat_status()
    assert base & dialect.MAV_MODE_FLAG_SAFETY_ARMED and status == dialect.MAV_STATE_ACTIVE
    n = len(r.frames)
    r.run(0.02, lambda t: [wire(rotor_speed_cmd(1, 1, r.last_sample_us, [100.0] * 4))])
    assert all(s.status_flags & FLAG_ARMED for _, s in r.frames[n:])
    # the ACK goes back to whoever sent the command
    ack = [m for m in out if m.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_ACK][0]
    assert (ack.target_system, ack.target_component) == GCS
    out = r.handle(arm_cmd(False))
    assert acks(out) == [(dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_RESULT_ACCEPTED)]
    assert texts(out) == ["Disarmed"] and not fc.armed
    assert np.all(fc.rotor_command_rad_s == 0.0)
    # other commands are not supported, commands for another system are not ours
    out = r.handle(wire(dialect.MAVLink_command_long_message(1, 1, 520, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert acks(out) == [(520, dialect.MAV_RESULT_UNSUPPORTED)]
    assert r.handle(wire(dialect.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))) == []
    assert not fc.armed and fc.stats.wrong_target == 1


def test_disarm_in_flight_is_refused_unless_forced(nominal):
    p, fc = make(nominal, "default", in_air=True)
    w = p.hover_rotor_speeds()
    fc.arm_in_flight(w)
    out = fc.handle(arm_cmd(False))
    assert acks(out) == [(dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_RESULT_DENIED)]
    assert fc.armed and "Disarm refused" in texts(out)[0]
    out = fc.handle(arm_cmd(False, FORCE_DISARM))
    assert acks(out) == [(dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_RESULT_ACCEPTED)]
    assert not fc.armed and np.all(fc.rotor_command_rad_s == 0.0)


def test_commands_are_ignored_while_disarmed(nominal):
    p, fc = make(nominal)
    r = Runner(fc)
    goal0 = list(p.servos.goal)
    r.run(
        0.3,
        lambda t: [
            wire(rotor_speed_cmd(1, 1, r.last_sample_us, [1500.0] * 4)),
            wire(joint_position_cmd(1, 1, r.last_sample_us, [0.5, 0.3])),
        ],
    )
    assert np.all(p.state.rotor_speed_rad_s == 0.0)
    assert p.servos.goal == goal0
    assert fc.stats.rotor_cmds_applied == 0 and fc.stats.rotor_cmds_ignored == 300
    assert fc.stats.joint_cmds_ignored == 300
    assert texts(r.replies) == ["Rotor commands ignored: disarmed"]  # reported once, not 300 times
    assert p.state.ground_feet_in_contact == 4


def test_rotor_commands_are_clipped_and_stale_ones_dropped(nominal):
    p, fc = make(nominal)
    r = Runner(fc)
    r.run(0.01)
    r.handle(arm_cmd(True))
    w_max = nominal.rotors.speed_max_rad_s
    r.handle(wire(rotor_speed_cmd(1, 1, r.last_sample_us, [3000.0, 100.0, 0.0, 6553.4])))
    np.testing.assert_allclose(fc.rotor_command_rad_s, [w_max, 100.0, 0.0, w_max])
    assert fc.stats.rotor_cmds_clipped == 1
    # echoing a sample time from the FC's future, or older than the timeout: dropped
    now_us = fc.t_us
    for st in (now_us + 2000, now_us - 60_000):
        r.handle(wire(rotor_speed_cmd(1, 1, st % (1 << 32), [200.0] * 4)))
    assert fc.stats.rotor_cmds_stale == 2
    np.testing.assert_allclose(fc.rotor_command_rad_s, [w_max, 100.0, 0.0, w_max])
    # applied commands reach the motors: after 0.2 s (6.7 time constants) rotor 2 is at 100
    r.run(0.2, lambda t: [wire(rotor_speed_cmd(1, 1, r.last_sample_us, [150.0, 100.0, 0.0, 50.0]))])
    np.testing.assert_allclose(p.state.rotor_speed_rad_s, [150.0, 100.0, 0.0, 50.0], rtol=2e-3)
    assert fc.failsafe is None
    # ... and the telemetry in the frames reads them in rad/s (0.1 rad/s on the wire)
    w = np.array([s.rotor_speed_rad_s for _, s in r.frames[-40:]]).mean(axis=0)
    sd = p.params.rotor_telemetry.noise_std_rad_s
    np.testing.assert_allclose(w[[0, 1, 3]], [150.0, 100.0, 50.0], atol=5 * sd / math.sqrt(40) + 0.5)


def test_joint_commands_guarded_and_clipped(nominal):
    p, fc = make(nominal)
    fc.handle(arm_cmd(True))
    # our encoder refuses NaN; a foreign sender's float fields can carry it
    out = fc.handle(wire(dialect.MAVLink_dsam_joint_position_cmd_message(1, 1, 0, [math.nan, 0.1])))
    assert texts(out) == ["Joint command with NaN/Inf dropped"] and fc.stats.joint_cmds_nonfinite == 1
    assert fc.joint_goal_rad is None
    fc.handle(wire(joint_position_cmd(1, 1, 0, [5.0, -0.2])))
    np.testing.assert_allclose(fc.joint_goal_rad, [nominal.arm.joint_max_rad[0], -0.2], rtol=1e-6)
    fc.step()
    np.testing.assert_allclose(p.servos.goal, fc.joint_goal_rad, atol=p.servos.tick)


def test_stale_joint_commands_are_dropped_like_stale_rotor_commands(nominal):
    p, fc = make(nominal)
    r = Runner(fc)
    r.run(0.2)
    r.handle(arm_cmd(True))
    now_us = fc.t_us
    timeout_us = round(fc.p.command_timeout_s * 1e6)
    # from the FC's future, just older than the timeout, or from before a wrap: dropped
    for st in (now_us + 2000, now_us - timeout_us - 1, now_us - (1 << 31)):
        r.handle(wire(joint_position_cmd(1, 1, st % (1 << 32), [0.4, 0.2])))
    assert fc.stats.joint_cmds_stale == 3 and fc.stats.joint_cmds_applied == 0
    assert fc.joint_goal_rad is None
    goal0 = list(p.servos.goal)
    fc.step()
    assert p.servos.goal == goal0
    # exactly the timeout old, and the present sample time: applied
    now_us = fc.t_us
    r.handle(wire(joint_position_cmd(1, 1, now_us - timeout_us, [0.3, 0.1])))
    np.testing.assert_allclose(fc.joint_goal_rad, [0.3, 0.1], rtol=1e-6)
    r.handle(wire(joint_position_cmd(1, 1, now_us, [0.2, 0.1])))
    np.testing.assert_allclose(fc.joint_goal_rad, [0.2, 0.1], rtol=1e-6)
    assert fc.stats.joint_cmds_applied == 2 and fc.stats.joint_cmds_stale == 3


def test_sensor_frames_rate_units_and_flags(nominal):
    p, fc = make(nominal, seed=4)
    r = Runner(fc)
    r.run(1.0)
    t = np.array([ft for ft, _ in r.frames])
    st = np.array([s.sample_time_us for _, s in r.frames])
    assert len(r.frames) == 500  # 500 Hz
    np.testing.assert_allclose(t, 0.002 * np.arange(1, 501), atol=1e-9)
    assert np.all(np.diff(st) == 2000)
    # the stamp is the IMU sample's (1 ms delay = 1 IMU period: stamps on the frame grid)
    assert st[0] == 2000
    # flags: joints have no sample for the first 5 ms (encoder delay), rotors from 2 ms on
    flags = np.array([s.status_flags for _, s in r.frames])
    assert (
        flags[0] & dialect.DSAM_SENSOR_FLAGS_JOINT_STALE
        and not flags[0] & dialect.DSAM_SENSOR_FLAGS_ROTOR_STALE
    )
    assert np.all(flags[10:] == 0)
    # at rest on the floor: specific force = R^T (0, 0, g) + accelerometer bias, gyro = bias
    f = np.array([s.specific_force_body_mps2 for _, s in r.frames[250:]])
    g = np.array([s.gyro_body_rad_s for _, s in r.frames[250:]])
    q = p.state.q
    w_, x_, y_, z_ = q[3:7]
    up_body = np.array([2 * (x_ * z_ - w_ * y_), 2 * (y_ * z_ + w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)])
    f_true = nominal.gravity_mps2 * up_body + p.imu.accel_bias_mps2
    n = len(f)
    sa = p.params.imu.accel_noise_std_mps2
    sg = p.params.imu.gyro_noise_std_rad_s
    assert np.all(np.abs(f.mean(axis=0) - f_true) < 5 * sa / math.sqrt(n) + 2e-3)  # + bias walk
    assert np.all(np.abs(g.mean(axis=0) - p.imu.gyro_bias_rad_s) < 5 * sg / math.sqrt(n) + 2e-4)
    # the mean of the frame's two 1 kHz samples: the noise density is kept at 500 Hz
    assert np.std(f[:, 2]) == pytest.approx(sa / math.sqrt(2), rel=0.2)
    assert np.std(g[:, 0]) == pytest.approx(sg / math.sqrt(2), rel=0.2)
    # joint angles in rad, quantised to the encoder; rotors stopped read 0 (in 0.1 rad/s units)
    eta = np.array([s.joint_angle_rad for _, s in r.frames[250:]])
    assert np.all(np.abs(eta - q[7:9]) <= p.servos.tick)
    w = np.array([s.rotor_speed_rad_s for _, s in r.frames[250:]])
    assert np.all(w >= 0.0) and w.mean() < p.params.rotor_telemetry.noise_std_rad_s


def test_latest_imu_output_passes_one_sample_through(nominal):
    p, fc = make(nominal, seed=4, **{"flight_controller.imu_output": "latest"})
    r = Runner(fc).run(0.6)
    f = np.array([s.specific_force_body_mps2 for _, s in r.frames[50:]])
    assert np.std(f[:, 2]) == pytest.approx(p.params.imu.accel_noise_std_mps2, rel=0.2)


def test_saturation_flags_clip_the_values(nominal):
    p, fc = make(nominal, **{"flight_controller.accel_range_mps2": 5.0})
    r = Runner(fc).run(0.05)
    s = r.frames[-1][1]
    assert s.status_flags & dialect.DSAM_SENSOR_FLAGS_ACCEL_SATURATED
    assert s.specific_force_body_mps2[2] == pytest.approx(5.0)


def test_command_timeout_triggers_the_failsafe_flag_and_statustext(nominal):
    p, fc = make(nominal)
    r = Runner(fc)
    r.run(0.1)
    r.handle(arm_cmd(True))
    w = [300.0] * 4
    t_stop = 0.3
    r.run(0.2, lambda t: [wire(rotor_speed_cmd(1, 1, r.last_sample_us, w))] if t < t_stop else [])
    assert fc.failsafe is None and fc.stats.rotor_cmds_applied > 50
    t_last = fc.t_s - fc.command_age_s  # the last fresh command
    k0 = len(r.frames)
    r.run(0.7, lambda t: [])
    assert fc.stats.failsafes == 1
    crit = [m for m in r.events if m.get_msgId() == dialect.MAVLINK_MSG_ID_STATUSTEXT]
    assert crit[-2].severity == dialect.MAV_SEVERITY_CRITICAL and "no command" in crit[-2].text
    # the first frame flagged CMD_TIMEOUT comes 50 ms (one frame) after the last command
    later = r.frames[k0:]
    t_flag = next(t for t, s in later if s.status_flags & FLAG_CMD_TIMEOUT)
    assert t_last + 0.050 <= t_flag <= t_last + 0.050 + fc.frame_period_s + 1e-9
    assert all(not (s.status_flags & FLAG_CMD_TIMEOUT) for t, s in later if t < t_last + 0.05 - 1e-9)
    # on the floor at 300 rad/s the landing ends at once: landed, disarmed, motors stopped
    assert not fc.armed and fc.failsafe is None and fc.stats.failsafe_landings == 1
    assert "landed" in crit[-1].text
    assert np.all(fc.rotor_command_rad_s == 0.0)
    assert p.state.ground_feet_in_contact == 4


def test_failsafe_stop_cuts_the_motors_at_once(nominal):
    p, fc = make(nominal, **{"flight_controller.failsafe_action": "stop"})
    r = Runner(fc)
    r.handle(arm_cmd(True))
    r.run(0.05, lambda t: [wire(rotor_speed_cmd(1, 1, r.last_sample_us, [400.0] * 4))] if r.frames else [])
    r.run(0.06)
    assert fc.stats.failsafe_cuts == 1 and not fc.armed
    assert np.all(fc.rotor_command_rad_s == 0.0)
    assert "motors stop" in texts(r.events)[-1]


def test_failsafe_latches_commands_until_disarmed(nominal):
    p, fc = make(nominal, "default", in_air=True)
    fc.arm_in_flight(p.hover_rotor_speeds())
    r = Runner(fc).run(0.06)
    assert fc.failsafe == "land"
    assert fc.heartbeat_status()[1:] == (MODE_FAILSAFE_LAND, dialect.MAV_STATE_CRITICAL)
    r.handle(wire(rotor_speed_cmd(1, 1, r.last_sample_us, [0.0] * 4)))
    assert fc.stats.rotor_cmds_ignored == 1
    out = r.handle(arm_cmd(True))
    assert acks(out) == [(dialect.MAV_CMD_COMPONENT_ARM_DISARM, dialect.MAV_RESULT_TEMPORARILY_REJECTED)]
    r.run(0.002)
    assert np.all(fc.rotor_command_rad_s > 100.0) and fc.failsafe == "land"  # the FC flies it


@pytest.mark.parametrize("thrust_scale", [1.0, 1.1])
def test_failsafe_lands_a_hovering_vehicle(nominal, thrust_scale):
    """Take off from the floor with a (truth-fed) stabiliser as the companion, hover at 1 m, go
    silent: the FC's own landing brings the vehicle down level, slowly, and disarms."""
    p, fc = make(nominal, seed=2, **{"mismatch.thrust_coeff_scale": np.full(4, thrust_scale)})
    hold = HoldStabiliser(p, [0.0, 0.0, 1.0])
    r = Runner(fc)
    r.run(1.0)  # on the floor: the FC calibrates its gyro and accelerometer
    r.handle(arm_cmd(True))
    r.run(
        4.0,
        lambda t: [wire(rotor_speed_cmd(1, 1, r.last_sample_us, hold.command()))] if fc._k % 2 == 0 else [],
    )
    assert abs(p.state.q[2] - 1.0) < 0.02 and fc.failsafe is None
    td = {}
    tilt = []

    def watch(t):
        st = p.state
        w, x, y, _ = st.q[3:7]
        tilt.append(math.degrees(math.acos(min(1.0, 1 - 2 * (x * x + y * y)))))
        if "t" not in td and st.ground_feet_in_contact:
            td.update(t=t, v=st.v[0:3].copy())

    r.run(6.0, watch)
    st = p.state
    assert fc.stats.failsafe_landings == 1 and not fc.armed
    assert st.ground_feet_in_contact == 4 and np.abs(st.v[0:3]).max() < 1e-2
    assert -0.8 < td["v"][2] < -0.2  # a landing, not a fall (0.4 m/s commanded)
    assert np.linalg.norm(td["v"][0:2]) < 0.5
    assert max(tilt) < 5.0
    assert td["t"] < 5.0 + 4.0  # 1 m at 0.4 m/s with the start transient
