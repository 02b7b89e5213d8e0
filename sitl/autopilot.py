"""Flight-controller emulator of the SITL: the plant's actuator side, speaking the DSAM dialect.

It stands where the vehicle's flight controller stands: between the companion and the motors,
servos and sensors. Transport-free core :class:`FlightController` (messages in, messages out,
one physics step at a time) and a thin :class:`FlightControllerLink` that puts it on a
:class:`~dsam_companion.io.mavlink.MavlinkLink`. The process around it (clock modes, mocap,
logs) is ``sitl/server.py``.

Clock
    The FC clock is the simulation clock: ``sample_time_us = round(t_s * 1e6) mod 2^32``,
    simulated time since the SITL started (t = 0). Mocap capture times are on the same clock.
    Fault injection (``faults.fc_clock_reset_at_s`` >= 0): from that simulated time on the FC's
    sample clock counts from 0 again, as a rebooting FC's would (``sample_time_us`` of the
    frames, and the freshness check of the commands); the FC keeps sending and keeps its state.
    The mocap clock is not the FC's and does not restart.

Out (to the companion)
    * DSAM_SENSOR at ``flight_controller.sensor_rate_hz`` (500 Hz), at simulated times
      k / rate, k >= 1: gyro and specific force in B (FLU) from the IMU model (noise, bias,
      delay), ``imu_output = "mean"``: the mean of the IMU samples of the frame period (two at
      1 kHz; like an autopilot's delta-angle/delta-velocity integration, white noise stays at
      density x sqrt(frame rate)), ``"latest"``: the newest sample; ``sample_time_us`` is the
      newest sample's stamp (``imu.rate_hz`` must be a whole multiple of the frame rate, so
      the stamps are unique),
      the newest rotor-speed telemetry and joint-encoder readings (held between their own
      samples), and the flags: ARMED; CMD_TIMEOUT while the command-timeout failsafe is
      active; GYRO_/ACCEL_SATURATED when a value was clipped at the configured range;
      ROTOR_/JOINT_STALE when that telemetry is older than ``telemetry_stale_s`` (or none has
      arrived yet: rotor speeds are then sent as 'invalid', joint angles as 0).
    * HEARTBEAT (by the link, 1 Hz): base_mode = CUSTOM_MODE_ENABLED | SAFETY_ARMED when
      armed; custom_mode = :data:`MODE_OFFBOARD` (0) or :data:`MODE_FAILSAFE_LAND` (1);
      system_status STANDBY (disarmed), ACTIVE (armed), CRITICAL (failsafe). A heartbeat also
      goes out at once whenever one of these changes.
    * STATUSTEXT on every event (arm, disarm, refusals, failsafe, landing), at most 50 bytes.
    * COMMAND_ACK for every COMMAND_LONG addressed to us.

In (from the companion or a ground station)
    * DSAM_ROTOR_SPEED_CMD: applied only when armed and not in failsafe; values clipped to
      the rotor limits of the (nominal) vehicle; a command is *fresh* if its echoed
      ``sample_time_us`` is not in the FC's future and at most ``command_timeout_s`` old
      (stale ones are counted and dropped).
    * DSAM_JOINT_POSITION_CMD: applied only when armed and not in failsafe and fresh (the same
      age check as the rotor commands; stale ones are counted and dropped); non-finite values
      (the wire's floats can carry NaN/Inf) are dropped and reported; clipped to the joint
      limits; forwarded to the servos as their goal.
    * COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM: param1 = 1 arms (rotors stay stopped until
      the first rotor command), 0 disarms (rotors stop). A disarm is refused with DENIED while
      the commanded thrust exceeds ``disarm_max_thrust_fraction`` of the weight (the vehicle
      is flying), unless param2 = 21196 (MAVLink's force value). Arming during a latched
      failsafe is TEMPORARILY_REJECTED. Other commands: UNSUPPORTED.
    * TIMESYNC is answered by the link.

Command-timeout failsafe
    Armed, and no fresh rotor command for ``command_timeout_s`` (50 ms; the timer starts at
    arming): the FC takes the motors. ``failsafe_action = "land"`` (default): like an
    autopilot's offboard-loss failsafe, the FC levels the vehicle on its own attitude
    estimate (a gyro + accelerometer complementary filter that runs from boot), holds the yaw
    rate at zero and descends at ``land_descent_speed_mps`` with a PI loop on the vertical
    velocity integrated from the accelerometer (started at 0: the failsafe assumes slow
    flight; the accelerometer's z bias is calibrated while disarmed at rest); the mixer is the
    nominal vehicle's rotor map with the arm's gravity torque at the encoder angles as
    feed-forward. Landed = commanded thrust below ``land_detect_thrust_fraction`` of the
    weight and not descending (v_z > -v_land / 2) for ``land_detect_time_s``: the motors stop
    and the FC disarms. After ``land_max_duration_s`` the motors stop regardless. The FC has
    no position information: the vehicle keeps whatever horizontal velocity it had.
    ``"stop"`` stops the motors at once and disarms (a crash from flight height, but the only
    safe choice for a vehicle that must never fly on its own).
    Why land: a real FC with a companion link either cuts or lands; cutting at 1 m drops
    a 1 kg vehicle onto its arm, while an IMU-only level descent of a few seconds is well
    within what a MEMS attitude filter holds. The failsafe latches: rotor and joint commands
    are ignored until the vehicle is disarmed (by the landing, or a forced disarm).
    The CMD_TIMEOUT flag is set from the timeout until the disarm.
Disarmed: rotors stopped (command 0; they spin down with their time constant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dsam_companion.config.sitl import FlightControllerParams
from dsam_companion.io.mavlink import (
    DECIRAD_PER_RAD,
    ROTOR_SPEED_INVALID,
    UINT32_WRAP,
    MAVLink_message,
    dialect,
)

from .plant import Plant, TruthLog
from .rigid_body import RigidBodyDynamics
from .rotors import RotorSet
from .sensors import ImuSample, JointSample, MocapSample, RotorSample

MODE_OFFBOARD = 0  # HEARTBEAT custom_mode: rotor commands come from the companion
MODE_FAILSAFE_LAND = 1  # the FC's own landing after a command timeout
FORCE_DISARM = 21196  # MAVLink: COMMAND_LONG ARM_DISARM param2 that forces a disarm in flight

FLAG_ARMED = dialect.DSAM_SENSOR_FLAGS_ARMED
FLAG_CMD_TIMEOUT = dialect.DSAM_SENSOR_FLAGS_CMD_TIMEOUT
FLAG_GYRO_SATURATED = dialect.DSAM_SENSOR_FLAGS_GYRO_SATURATED
FLAG_ACCEL_SATURATED = dialect.DSAM_SENSOR_FLAGS_ACCEL_SATURATED
FLAG_ROTOR_STALE = dialect.DSAM_SENSOR_FLAGS_ROTOR_STALE
FLAG_JOINT_STALE = dialect.DSAM_SENSOR_FLAGS_JOINT_STALE

SEV_INFO = dialect.MAV_SEVERITY_INFO
SEV_NOTICE = dialect.MAV_SEVERITY_NOTICE
SEV_WARNING = dialect.MAV_SEVERITY_WARNING
SEV_CRITICAL = dialect.MAV_SEVERITY_CRITICAL

_HALF_WRAP = UINT32_WRAP // 2
# The attitude filter converges fast after boot (like an autopilot's initial alignment), then
# runs with the slow flight gain ``attitude_filter_gain_rad_s``.
BOOT_FILTER_GAIN_RAD_S = 5.0
BOOT_FILTER_TIME_S = 1.0


@dataclass
class FcStats:
    frames: int = 0
    rotor_cmds_applied: int = 0
    rotor_cmds_ignored: int = 0  # disarmed or failsafe
    rotor_cmds_stale: int = 0  # echoed sample time in the future or older than the timeout
    rotor_cmds_clipped: int = 0
    joint_cmds_applied: int = 0
    joint_cmds_ignored: int = 0
    joint_cmds_stale: int = 0  # as rotor_cmds_stale
    joint_cmds_nonfinite: int = 0
    wrong_target: int = 0
    commands_long: int = 0
    arms: int = 0
    disarms: int = 0
    disarms_refused: int = 0
    failsafes: int = 0
    failsafe_landings: int = 0
    failsafe_cuts: int = 0
    clock_resets: int = 0  # injected FC sample-clock restarts (faults.fc_clock_reset_at_s)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class StepOutput:
    """What one physics step produced: events (STATUSTEXT, in order), the sensor frame (at frame
    steps), the mocap samples that arrived (to publish) and the ground-truth rows."""

    events: list[MAVLink_message] = field(default_factory=list)
    sensor: MAVLink_message | None = None
    sample_time_us: int | None = None
    mocap: list[MocapSample] = field(default_factory=list)
    truth: TruthLog | None = None

    @property
    def messages(self) -> list[MAVLink_message]:
        return self.events + ([self.sensor] if self.sensor is not None else [])


def _statustext(text: str, severity: int) -> MAVLink_message:
    raw = text.encode("utf-8", errors="replace")[:50]
    return dialect.MAVLink_statustext_message(severity, raw, 0, 0)


class FlightController:
    """Transport-free flight-controller emulator around a :class:`~sitl.plant.Plant`.

    ``handle(msg) -> [replies]`` for every received message; ``step() -> StepOutput`` advances
    the plant one physics step (sensor frames come out at the frame steps). Its configuration
    (rotor limits, mixer, masses) is the plant's *nominal* vehicle, as an FC's would be.
    """

    def __init__(
        self,
        plant: Plant,
        params: FlightControllerParams | None = None,
        *,
        system_id: int = 1,
        component_id: int = 1,
    ):
        self.plant = plant
        self.p = p = params if params is not None else plant.params.flight_controller
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        phys = plant.params.physics.rate_hz
        ratio = phys / p.sensor_rate_hz
        if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"physics rate {phys:g} Hz must be a whole multiple of the sensor rate {p.sensor_rate_hz:g} Hz"
            )
        self.steps_per_frame = round(ratio)
        self.frame_period_s = self.steps_per_frame * plant.h
        veh = plant.nominal_vehicle
        self._rotors = RotorSet(veh)
        self.w_min = float(veh.rotors.speed_min_rad_s)
        self.w_max = float(veh.rotors.speed_max_rad_s)
        self.eta_min = np.asarray(veh.arm.joint_min_rad, dtype=float)
        self.eta_max = np.asarray(veh.arm.joint_max_rad, dtype=float)
        self._dyn = RigidBodyDynamics(veh)
        self.mass_kg = float(self._dyn.m)
        self.g = float(self._dyn.g)
        self.weight_n = self.mass_kg * self.g
        G = self._rotors.wrench_map()
        self._thrust_row = np.asarray(G[5], dtype=float)  # body-z force per w^2
        self._Ginv = np.linalg.inv(np.vstack([G[0:3], G[5:6]]))
        q_level = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        self._J = np.diag(self._dyn.mass_matrix(q_level)[3:6, 3:6]).copy()
        self.stats = FcStats()
        self._k = 0  # physics steps since start
        self._clock_zero_s = 0.0  # simulated time at which the FC's sample clock reads 0
        reset_at = plant.params.faults.fc_clock_reset_at_s
        self._clock_reset_at_s = reset_at if reset_at >= 0.0 else None
        self._reset_state()

    # ------------------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self.armed = False
        self.failsafe: str | None = None  # None | "land"
        self._w_cmd = [0.0] * 4
        self._joint_goal: list[float] | None = None
        self._goal_new = False
        self._a_ff = 0.0
        self._t_fresh = -math.inf  # simulated time of the last fresh rotor command (or of arming)
        self._last_imu: ImuSample | None = None
        self._last_rotor: RotorSample | None = None
        self._last_joint: JointSample | None = None
        self._q_hat: list[float] | None = None  # FC attitude estimate q_IB (w, x, y, z)
        self._t_boot = 0.0
        self._ba_z = 0.0  # accelerometer z bias estimate (calibrated at rest while disarmed)
        self._bg = [0.0, 0.0, 0.0]  # gyro bias estimate (likewise)
        self._vz = 0.0  # vertical velocity estimate (failsafe landing)
        self._v_int = 0.0
        self._att_int = np.zeros(3)
        self._fs_t0 = 0.0
        self._landed_since: float | None = None
        self._ignored_reported = False
        self._status_version = 0

    # ------------------------------------------------------------------------------------------
    # clock and status
    # ------------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.plant.t_s

    @property
    def t_us(self) -> int:
        """The FC's sample clock now (us, wraps at 2^32)."""
        return self._clock_us(self.plant.t_s)

    def _clock_us(self, t_s: float) -> int:
        return max(round((t_s - self._clock_zero_s) * 1e6), 0) % UINT32_WRAP

    @property
    def rotor_command_rad_s(self) -> np.ndarray:
        """What the FC sends to the motors now."""
        return np.array(self._w_cmd)

    @property
    def joint_goal_rad(self) -> np.ndarray | None:
        return None if self._joint_goal is None else np.array(self._joint_goal)

    @property
    def attitude_estimate(self) -> np.ndarray | None:
        return None if self._q_hat is None else np.array(self._q_hat)

    @property
    def vertical_velocity_estimate_mps(self) -> float:
        return self._vz

    @property
    def command_age_s(self) -> float:
        return self.t_s - self._t_fresh

    def heartbeat_status(self) -> tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) for the HEARTBEAT."""
        base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= dialect.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            return base, MODE_FAILSAFE_LAND, dialect.MAV_STATE_CRITICAL
        return base, MODE_OFFBOARD, dialect.MAV_STATE_ACTIVE if self.armed else dialect.MAV_STATE_STANDBY

    @property
    def status_version(self) -> int:
        """Increments whenever :meth:`heartbeat_status` may have changed."""
        return self._status_version

    def commanded_thrust_n(self) -> float:
        """Body-z thrust of the present motor command, nominal rotor map."""
        return float(sum(self._thrust_row[i] * self._w_cmd[i] ** 2 for i in range(4)))

    # ------------------------------------------------------------------------------------------
    # arming
    # ------------------------------------------------------------------------------------------
    def arm(self) -> list[MAVLink_message]:
        if self.failsafe:
            return [_statustext("Arm refused: failsafe active until disarmed", SEV_WARNING)]
        if self.armed:
            return []
        self.armed = True
        self._w_cmd = [0.0] * 4
        self._t_fresh = self.t_s
        self._ignored_reported = False
        self.stats.arms += 1
        self._status_version += 1
        return [_statustext("Armed", SEV_INFO)]

    def disarm(self, reason: str = "Disarmed", severity: int = SEV_INFO) -> list[MAVLink_message]:
        if not self.armed and not self.failsafe:
            return []
        self.armed = False
        self.failsafe = None
        self._w_cmd = [0.0] * 4
        self._ignored_reported = False
        self.stats.disarms += 1
        self._status_version += 1
        return [_statustext(reason, severity)]

    def arm_in_flight(self, rotor_speed_rad_s) -> None:
        """Start armed with these motor commands (a SITL that starts in the air); the command
        timeout runs from now."""
        self.armed = True
        self._w_cmd = self._clip(rotor_speed_rad_s)
        self._t_fresh = self.t_s
        self._status_version += 1

    def _clip(self, w) -> list[float]:
        out = []
        for x in w:
            x = float(x)
            if not math.isfinite(x):
                x = 0.0
            out.append(min(max(x, self.w_min), self.w_max))
        return out

    # ------------------------------------------------------------------------------------------
    # incoming messages
    # ------------------------------------------------------------------------------------------
    def _for_us(self, ts: int, tc: int) -> bool:
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    def handle(self, msg: MAVLink_message) -> list[MAVLink_message]:
        """Process one received message; returns the replies to send (COMMAND_ACK, STATUSTEXT)."""
        mid = msg.get_msgId()
        if mid == dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD:
            return self._on_rotor_cmd(msg)
        if mid == dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD:
            return self._on_joint_cmd(msg)
        if mid == dialect.MAVLINK_MSG_ID_COMMAND_LONG:
            return self._on_command_long(msg)
        return []

    def _fresh(self, sample_time_us: int) -> bool:
        """A command's echoed sample time is not in the FC's future and at most
        ``command_timeout_s`` old (modulo the uint32 wrap: ages of half the wrap or more are the
        future)."""
        age = (self.t_us - int(sample_time_us)) % UINT32_WRAP
        return age < _HALF_WRAP and age <= self.p.command_timeout_s * 1e6 + 0.5

    def _on_rotor_cmd(self, msg) -> list[MAVLink_message]:
        if not self._for_us(msg.target_system, msg.target_component):
            self.stats.wrong_target += 1
            return []
        if not self.armed or self.failsafe:
            self.stats.rotor_cmds_ignored += 1
            if not self._ignored_reported:
                self._ignored_reported = True
                why = "failsafe" if self.failsafe else "disarmed"
                return [_statustext(f"Rotor commands ignored: {why}", SEV_NOTICE)]
            return []
        if not self._fresh(msg.sample_time_us):
            self.stats.rotor_cmds_stale += 1
            return []
        vals = []
        clipped = False
        for d in msg.rotor_speed_cmd_decirad_s:
            x = float(d) / DECIRAD_PER_RAD
            if not math.isfinite(x):  # cannot happen with uint16 on the wire; guard anyway
                x = 0.0
                clipped = True
            if x < self.w_min or x > self.w_max:
                clipped = True
                x = min(max(x, self.w_min), self.w_max)
            vals.append(x)
        if clipped:
            self.stats.rotor_cmds_clipped += 1
        self._w_cmd = vals
        self._t_fresh = self.t_s
        self.stats.rotor_cmds_applied += 1
        return []

    def _on_joint_cmd(self, msg) -> list[MAVLink_message]:
        if not self._for_us(msg.target_system, msg.target_component):
            self.stats.wrong_target += 1
            return []
        if not self.armed or self.failsafe:
            self.stats.joint_cmds_ignored += 1
            return []
        if not self._fresh(msg.sample_time_us):
            self.stats.joint_cmds_stale += 1
            return []
        e = [float(x) for x in msg.joint_pos_cmd_rad]
        if not all(math.isfinite(x) for x in e):
            self.stats.joint_cmds_nonfinite += 1
            return [_statustext("Joint command with NaN/Inf dropped", SEV_WARNING)]
        self._joint_goal = [
            min(max(e[0], float(self.eta_min[0])), float(self.eta_max[0])),
            min(max(e[1], float(self.eta_min[1])), float(self.eta_max[1])),
        ]
        self._goal_new = True
        self.stats.joint_cmds_applied += 1
        return []

    def _ack(self, msg, result: int) -> MAVLink_message:
        return dialect.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )

    def _on_command_long(self, msg) -> list[MAVLink_message]:
        if not self._for_us(msg.target_system, msg.target_component):
            self.stats.wrong_target += 1
            return []
        self.stats.commands_long += 1
        if msg.command != dialect.MAV_CMD_COMPONENT_ARM_DISARM:
            return [self._ack(msg, dialect.MAV_RESULT_UNSUPPORTED)]
        if not (math.isfinite(msg.param1) and math.isfinite(msg.param2)):
            return [self._ack(msg, dialect.MAV_RESULT_DENIED)]
        if msg.param1 >= 0.5:
            if self.failsafe:
                return [self._ack(msg, dialect.MAV_RESULT_TEMPORARILY_REJECTED)] + self.arm()
            return [self._ack(msg, dialect.MAV_RESULT_ACCEPTED)] + self.arm()
        forced = round(msg.param2) == FORCE_DISARM
        thrust = self.commanded_thrust_n()
        if not forced and self.armed and thrust > self.p.disarm_max_thrust_fraction * self.weight_n:
            self.stats.disarms_refused += 1
            return [
                self._ack(msg, dialect.MAV_RESULT_DENIED),
                _statustext(f"Disarm refused: flying ({thrust / self.weight_n:.0%} thrust)", SEV_WARNING),
            ]
        return [self._ack(msg, dialect.MAV_RESULT_ACCEPTED)] + self.disarm(
            "Disarmed (forced)" if forced else "Disarmed", SEV_WARNING if forced else SEV_INFO
        )

    # ------------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------------
    def step(self) -> StepOutput:
        """Check the command timeout, advance the plant one physics step with the motor and servo
        commands held, and (at frame steps) read the sensors, run the FC's filters and the
        failsafe controller, and build the DSAM_SENSOR frame."""
        events: list[MAVLink_message] = []
        if self.armed and not self.failsafe and self.t_s - self._t_fresh >= self.p.command_timeout_s - 1e-9:
            events += self._enter_failsafe()
        goal = self._joint_goal if self._goal_new else None
        self._goal_new = False
        self.plant.step(self._w_cmd, goal, None)
        self._k += 1
        at = self._clock_reset_at_s
        if at is not None and self.t_s >= at - 1e-9:
            self._clock_reset_at_s = None
            self._clock_zero_s = at
            self.stats.clock_resets += 1
        if self._k % self.steps_per_frame:
            return StepOutput(events) if events else _EMPTY
        return self._frame(events)

    def _enter_failsafe(self) -> list[MAVLink_message]:
        self.stats.failsafes += 1
        age_ms = (self.t_s - self._t_fresh) * 1e3
        if self.p.failsafe_action == "stop":
            self.stats.failsafe_cuts += 1
            return self.disarm(f"FC failsafe: no command {age_ms:.0f} ms, motors stop", SEV_CRITICAL)
        self.failsafe = "land"
        self._status_version += 1
        self._fs_t0 = self.t_s
        self._vz = 0.0
        self._att_int = np.zeros(3)
        self._landed_since = None
        # the velocity integrator carries the present thrust (hover feed-forward)
        t_cos = self._tilt_cos()
        a0 = self.commanded_thrust_n() * t_cos / self.mass_kg - self.g
        ki = self.p.land_velocity_integral_gain_per_s2
        self._v_int = a0 / ki if ki > 0.0 else 0.0
        self._a_ff = a0 if ki == 0.0 else 0.0
        return [_statustext(f"FC failsafe: no command {age_ms:.0f} ms, landing", SEV_CRITICAL)]

    def _tilt_cos(self) -> float:
        q = self._q_hat
        if q is None:
            return 1.0
        return 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])

    # -- sensors and the FC's own estimation ---------------------------------------------------
    def _frame(self, events: list[MAVLink_message]) -> StepOutput:
        p = self.p
        batch = self.plant.sensors()
        for s in batch.imu:
            self._imu_update(s)
        if batch.rotors:
            self._last_rotor = batch.rotors[-1]
        if batch.joints:
            self._last_joint = batch.joints[-1]
        if self.failsafe:
            events += self._failsafe_control()
        imu = self._last_imu
        out = StepOutput(events, mocap=batch.mocap, truth=batch.truth)
        if imu is None:  # cannot happen with imu.rate_hz a multiple of the frame rate
            return out
        t = self.t_s
        flags = 0
        if self.armed:
            flags |= FLAG_ARMED
        if self.failsafe:
            flags |= FLAG_CMD_TIMEOUT
        gr, ar = p.gyro_range_rad_s, p.accel_range_mps2
        samples = batch.imu if (batch.imu and p.imu_output == "mean") else [imu]
        gyro = [0.0, 0.0, 0.0]
        acc = [0.0, 0.0, 0.0]
        for smp in samples:  # each sample clips at the sensor's range, then the mean
            for i, x in enumerate(smp.gyro_rad_s_body.tolist()):
                if abs(x) > gr:
                    flags |= FLAG_GYRO_SATURATED
                    x = gr if x > 0 else -gr
                gyro[i] += x
            for i, x in enumerate(smp.specific_force_mps2_body.tolist()):
                if abs(x) > ar:
                    flags |= FLAG_ACCEL_SATURATED
                    x = ar if x > 0 else -ar
                acc[i] += x
        k = 1.0 / len(samples)
        gyro = [x * k for x in gyro]
        acc = [x * k for x in acc]
        rs = self._last_rotor
        if rs is None or t - rs.t_s > p.telemetry_stale_s:
            flags |= FLAG_ROTOR_STALE
        if rs is None:
            wire_w = [ROTOR_SPEED_INVALID] * 4
        else:
            wire_w = [int(min(max(round(x * DECIRAD_PER_RAD), 0), 65534)) for x in rs.omega_rad_s.tolist()]
        js = self._last_joint
        if js is None or t - js.t_s > p.telemetry_stale_s:
            flags |= FLAG_JOINT_STALE
        eta = [0.0, 0.0] if js is None else js.eta_rad.tolist()
        st = self._clock_us(imu.t_s)
        out.sensor = dialect.MAVLink_dsam_sensor_message(st, gyro, acc, wire_w, eta, flags)
        out.sample_time_us = st
        self.stats.frames += 1
        return out

    def _imu_update(self, s: ImuSample) -> None:
        """Complementary attitude filter (gyro integration, slow accelerometer tilt correction),
        accelerometer z-bias calibration at rest while disarmed, vertical velocity in failsafe."""
        prev = self._last_imu
        self._last_imu = s
        fx, fy, fz = s.specific_force_mps2_body.tolist()
        gx, gy, gz = s.gyro_rad_s_body.tolist()
        bg = self._bg
        wx, wy, wz = gx - bg[0], gy - bg[1], gz - bg[2]
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        q = self._q_hat
        if q is None:  # boot: roll and pitch from the specific force, yaw 0
            if fn < 1e-6:
                self._q_hat = [1.0, 0.0, 0.0, 0.0]
                return
            roll = math.atan2(fy, fz)
            pitch = math.atan2(-fx, math.sqrt(fy * fy + fz * fz))
            cr, sr, cp, sp = (
                math.cos(0.5 * roll),
                math.sin(0.5 * roll),
                math.cos(0.5 * pitch),
                math.sin(0.5 * pitch),
            )
            self._q_hat = [cp * cr, cp * sr, sp * cr, -sp * sr]
            self._t_boot = s.t_s
            return
        dt = s.t_s - prev.t_s if prev is not None else 0.0
        if dt <= 0.0:
            return
        qw, qx, qy, qz = q
        # predicted "up" in B: R^T e_z (third row of R_IB)
        ux = 2.0 * (qx * qz - qw * qy)
        uy = 2.0 * (qy * qz + qw * qx)
        uz = 1.0 - 2.0 * (qx * qx + qy * qy)
        g = self.g
        if 0.5 * g < fn < 1.5 * g:
            gain = self.p.attitude_filter_gain_rad_s
            if s.t_s - self._t_boot < BOOT_FILTER_TIME_S and not self.armed:
                gain = max(gain, BOOT_FILTER_GAIN_RAD_S)
            k = gain / fn
            ax, ay, az = fx * k, fy * k, fz * k
            wx += ay * uz - az * uy
            wy += az * ux - ax * uz
            wz += ax * uy - ay * ux
        # q <- q * exp(dt w / 2)
        th = dt * math.sqrt(wx * wx + wy * wy + wz * wz)
        if th < 1e-9:
            c, kk = 1.0, 0.5 * dt
        else:
            c, kk = math.cos(0.5 * th), math.sin(0.5 * th) / th * dt
        dx, dy, dz = kk * wx, kk * wy, kk * wz
        nw = qw * c - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * c + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * c + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * c
        n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        self._q_hat = [nw * n, nx * n, ny * n, nz * n]
        # gyro bias and accelerometer z bias, calibrated at rest while disarmed (1 s averages)
        rx, ry, rz = gx - bg[0], gy - bg[1], gz - bg[2]
        if not self.armed and rx * rx + ry * ry + rz * rz < 0.05**2 and abs(fn - g) < 0.5:
            a = min(1.0, dt / 1.0)
            self._ba_z += a * ((fn - g) - self._ba_z)
            bg[0] += a * rx
            bg[1] += a * ry
            bg[2] += a * rz
        if self.failsafe:
            qw, qx, qy, qz = self._q_hat
            fzc = fz - self._ba_z
            az_world = 2.0 * (qx * qz - qw * qy) * fx + 2.0 * (qy * qz + qw * qx) * fy
            az_world += (1.0 - 2.0 * (qx * qx + qy * qy)) * fzc
            self._vz += dt * (az_world - g)

    # -- the failsafe landing controller ------------------------------------------------------
    def _failsafe_control(self) -> list[MAVLink_message]:
        p = self.p
        t = self.t_s
        dt = self.frame_period_s
        if t - self._fs_t0 > p.land_max_duration_s:
            self.stats.failsafe_cuts += 1
            return self.disarm(
                f"FC failsafe: landing took > {p.land_max_duration_s:g} s, motors stop", SEV_CRITICAL
            )
        q = self._q_hat or [1.0, 0.0, 0.0, 0.0]
        qw, qx, qy, qz = q
        imu = self._last_imu
        omega = imu.gyro_rad_s_body - np.array(self._bg) if imu is not None else np.zeros(3)
        # vertical velocity PI
        e = -p.land_descent_speed_mps - self._vz
        self._v_int += e * dt
        a_cmd = p.land_velocity_gain_per_s * e + p.land_velocity_integral_gain_per_s2 * self._v_int
        a_cmd += self._a_ff
        c = max(1.0 - 2.0 * (qx * qx + qy * qy), 0.7)
        thrust = max(self.mass_kg * (self.g + a_cmd) / c, 0.0)
        # level attitude, yaw rate 0
        ux = 2.0 * (qx * qz - qw * qy)
        uy = 2.0 * (qy * qz + qw * qx)
        wn = p.land_attitude_bandwidth_rad_s
        kp, kd = wn * wn, 1.6 * wn
        e_att = np.array([-uy, ux, 0.0])  # e_z x (R^T e_z): turns body z towards world z
        self._att_int += e_att * dt
        # PID: the integral (zero at wn / 4) absorbs the arm's mis-modelled gravity torque
        tau = self._J * (kp * e_att + 0.25 * wn * kp * self._att_int - kd * np.asarray(omega, dtype=float))
        eta = self._last_joint.eta_rad if self._last_joint is not None else np.zeros(2)
        tau = tau + self._dyn.gravity(np.r_[0.0, 0.0, 0.0, q, eta])[3:6]
        w2 = self._Ginv @ np.r_[tau, thrust]
        self._w_cmd = self._clip(np.sqrt(np.clip(w2, 0.0, None)))
        # land detector
        if (
            self.commanded_thrust_n() < p.land_detect_thrust_fraction * self.weight_n
            and self._vz > -0.5 * p.land_descent_speed_mps
        ):
            if self._landed_since is None:
                self._landed_since = t
            elif t - self._landed_since >= p.land_detect_time_s - 1e-9:
                self.stats.failsafe_landings += 1
                return self.disarm("FC failsafe: landed, disarmed", SEV_CRITICAL)
        else:
            self._landed_since = None
        return []


_EMPTY = StepOutput()


class FlightControllerLink:
    """The core on a :class:`~dsam_companion.io.mavlink.MavlinkLink`: received messages go to
    the core, its replies and frames go out, the HEARTBEAT follows the core's state (with an
    immediate heartbeat on every change)."""

    def __init__(self, fc: FlightController, link):
        self.fc = fc
        self.link = link
        self._status_seen = -1
        self.sync_heartbeat()

    def sync_heartbeat(self) -> None:
        if self.fc.status_version != self._status_seen:
            first = self._status_seen < 0
            self._status_seen = self.fc.status_version
            base, custom, status = self.fc.heartbeat_status()
            self.link.set_heartbeat_status(base, custom, status)
            if not first:
                self.link.send_heartbeat()

    def send(self, msgs) -> None:
        for m in msgs:
            self.link.send(m)
        self.sync_heartbeat()

    def handle(self, msg) -> None:
        replies = self.fc.handle(msg)
        if replies:
            self.send(replies)
        else:
            self.sync_heartbeat()

    def poll(self) -> list:
        """Read the link, hand every message to the core; returns the messages (all of them)."""
        msgs = self.link.poll()
        for m in msgs:
            self.handle(m)
        return msgs


__all__ = [
    "FLAG_ARMED",
    "FLAG_CMD_TIMEOUT",
    "FORCE_DISARM",
    "FcStats",
    "FlightController",
    "FlightControllerLink",
    "MODE_FAILSAFE_LAND",
    "MODE_OFFBOARD",
    "StepOutput",
]
