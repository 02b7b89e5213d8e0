"""The companion core flying the SITL plant in one process, on the SITL's noisy sensors: the
same ``CompanionCore.tick`` the runtime drives over MAVLink, without the transport. Used by the
runtime tests (state machine, failsafes) and as a fast stand-in for the loopback flight.

Per inner tick: the plant's new samples -> one flight-controller frame (the mean of the
period's IMU samples, as ``sitl/autopilot.py`` sends it; newest rotor telemetry and joint
encoder values) + every mocap pose that has arrived -> core ->
commands held for one inner period. No command (the core's choice outside flight) stops the
rotors, as the flight controller does when disarmed.

:func:`fly_experiment` flies an experiment on the estimate: the same core, rested at the
experiment's initial pose (:func:`settle_at_rest`) and started in the air there
(:func:`start_in_flight`), the frame built as the SITL's
flight controller builds it (``flight_controller.imu_output``, the sensor ranges), the record
holding the plant's true end-effector pose (``experiments.metrics`` applies unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dsam_companion.io.mavlink import SensorSample
from dsam_companion.runtime.core import CompanionCore, TickOutput
from dsam_companion.runtime.statemachine import Command, Severity, State
from sitl.plant import Plant
from sitl.run import fly

from .record import FlightRecord


@dataclass
class CoreFlight:
    record: FlightRecord
    states: list[tuple[float, State]] = field(default_factory=list)
    events: list = field(default_factory=list)
    outputs: int = 0

    def state_at(self, t_s: float) -> State:
        s = self.states[0][1]
        for t, st in self.states:
            if t > t_s:
                break
            s = st
        return s


def fly_core(
    core: CompanionCore,
    plant,
    duration_s: float,
    *,
    script: list[tuple[float, Command]] = (),
    on_tick: Callable[[float, TickOutput], list[tuple[float, Command]] | None] | None = None,
    dt_s: float = 0.002,
    mocap_filter: Callable[[object], bool] | None = None,
    command_delay_ticks: int = 0,
) -> CoreFlight:
    """Fly for ``duration_s``; ``script`` holds operator commands (time, command);
    ``on_tick(t, out)`` may return more commands to issue at the next tick;
    ``mocap_filter(sample) -> bool`` drops poses (simulated link loss) when it returns False;
    ``command_delay_ticks`` > 0: the plant gets each command that many inner periods late (as a
    real-time link delivers it: the flight controller applies a command at its next step)."""
    if not (isinstance(command_delay_ticks, int) and command_delay_ticks >= 0):
        raise ValueError(f"command_delay_ticks must be an integer >= 0, got {command_delay_ticks!r}")
    in_transit: list[tuple[np.ndarray, np.ndarray]] = []
    pending = sorted(script, key=lambda c: c[0])
    flight = CoreFlight(FlightRecord())
    gyro = np.zeros(3)
    f = np.array([0.0, 0.0, 9.81])
    rotors = np.zeros(4)
    joints = plant.state.q[7:9].copy()
    last = [None, pending]  # the last state seen, the commands still to issue

    def step(_k: int, t: float):
        nonlocal gyro, f, rotors, joints
        batch = plant.sensors(t)
        if batch.imu:  # like the flight controller: the mean of the frame period's IMU samples
            gyro = np.mean([s.gyro_rad_s_body for s in batch.imu], axis=0)
            f = np.mean([s.specific_force_mps2_body for s in batch.imu], axis=0)
        if batch.rotors:
            rotors = batch.rotors[-1].omega_rad_s
        if batch.joints:
            joints = batch.joints[-1].eta_rad
        for m in batch.mocap:
            if mocap_filter is None or mocap_filter(m):
                core.on_mocap(m)
        todo = last[1]
        while todo and todo[0][0] <= t:
            _, cmd = todo.pop(0)
            core.command(t, cmd)
        out = core.tick(SensorSample.at(t, gyro, f, rotors, joints))
        core.after_command()  # as the runtime: after the commands are out
        flight.outputs += 1
        if out.state is not last[0]:
            flight.states.append((t, out.state))
            last[0] = out.state
        flight.events.extend(out.events)
        if on_tick is not None:
            more = on_tick(t, out)
            if more:
                last[1] = sorted([*todo, *more], key=lambda c: c[0])
        st = plant.state
        rotor_cmd = out.rotor_speed_cmd_rad_s if out.rotor_speed_cmd_rad_s is not None else np.zeros(4)
        joint_cmd = out.joint_cmd_rad if out.joint_cmd_rad is not None else st.q[7:9]
        _append(flight.record, core, t, st, out, rotor_cmd, joint_cmd)
        if command_delay_ticks:
            in_transit.append((rotor_cmd, joint_cmd))
            if len(in_transit) <= command_delay_ticks:  # nothing has arrived yet: the FC holds
                return np.zeros(4), st.q[7:9]
            return in_transit.pop(0)
        return rotor_cmd, joint_cmd

    fly(plant, step, int(round(duration_s / dt_s)), dt_s)
    return flight


def _append(record: FlightRecord, core: CompanionCore, t: float, st, out: TickOutput, rotor_cmd, joint_cmd):
    """One row: the plant's state, its end-effector pose from the core's kinematics."""
    p_e, n_e = _ee(core, st.q)
    _append_row(record, t, st, p_e, n_e, out, rotor_cmd, joint_cmd)


def _append_row(record: FlightRecord, t: float, st, p_e, n_e, out: TickOutput, rotor_cmd, joint_cmd) -> None:
    record.append(
        t_s=t,
        p_b_world_m=st.q[0:3],
        q_IB_wxyz=st.q[3:7],
        eta_rad=st.q[7:9],
        p_e_world_m=p_e,
        n_e_world=n_e,
        p_e_ref_world_m=out.p_e_ref_world_m,
        n_e_ref_world=out.n_e_ref_world,
        f_n_ref_n=out.f_n_ref_n,
        contact_indicator_ref=out.contact_indicator_ref,
        f_normal_world_n=st.contact.normal_force_world_n,
        f_friction_world_n=st.contact.friction_force_world_n,
        f_disturbance_world_n=st.disturbance_force_world_n,
        rotor_cmd_rad_s=rotor_cmd,
        rotor_speed_rad_s=st.rotor_speed_rad_s,
        joint_cmd_rad=joint_cmd,
        nmpc_ok=float(out.nmpc_ok),
        f_ext_est_world_n=out.f_ext_world_n,
    )


def _ee(core: CompanionCore, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, R = core.model.ee_pose(q)
    return p, R[:, 0]


def start_in_flight(core: CompanionCore, t_s: float, t_origin_s: float = 0.0) -> list:
    """Put ``core`` into trajectory flight at ``t_s``, its trajectory's t = 0 at ``t_origin_s``:
    an experiment starts in the air at the trajectory's initial pose (a simulation's start; a
    vehicle always arms, takes off and hovers first). Needs an initialized estimator (the first
    mocap pose fused), so that the failsafes see live sensors. Returns the core's events (the
    start's among them)."""
    if not core.ekf.initialized:
        raise RuntimeError("start_in_flight needs an initialized estimator (fuse a mocap pose first)")
    sm = core.sm
    sm.report(t_s, Severity.NOTICE, f"{sm.state.value} -> trajectory: experiment start in flight")
    sm.state = State.TRAJECTORY
    sm.entered_s = t_s
    events = core.watch(t_s)  # the core follows the state (its mission enters the trajectory)
    core.mission.start_trajectory(t_origin_s)
    return events


@dataclass
class ExperimentFlight:
    record: FlightRecord
    diverged: bool
    t_start_s: float  # when the core took over (the first tick after the first fused pose)
    events: list = field(default_factory=list)


def fly_experiment(
    core: CompanionCore, plant, duration_s: float, fc, *, dt_s: float, stop=None, rest_s: float | None = None
) -> ExperimentFlight:
    """Fly an experiment on the estimate for ``duration_s``: ``core`` (built by
    ``runtime.build.build_experiment_core``) on ``plant``'s sensors, after ``rest_s`` at rest at
    the initial pose before t = 0 (:func:`settle_at_rest`; None: :func:`rest_duration_s`, 0: no
    rest), started in flight (:func:`start_in_flight`) at the first tick at which its estimator
    has a pose (t = 0 after a rest); until then the
    rotors hold their initial speeds and the servos the initial joint angles (as a flight
    controller holds its last command). ``fc``: the SITL's ``flight_controller`` section (the
    frame: ``imu_output`` mean or latest, each IMU sample clipped at the sensor's range).
    ``stop(t, st, cmd_rotor) -> bool`` ends the run (diverged); so does the core leaving
    trajectory flight (a failsafe: its events are in ``events``)."""
    rec = FlightRecord()
    hold = (plant.state.rotor_speed_rad_s.copy(), plant.state.q[7:9].copy())
    frame = {
        "gyro": np.zeros(3),
        "f": np.array([0.0, 0.0, 9.81]),
        "rotors": hold[0].copy(),
        "joints": hold[1].copy(),
    }
    flight = ExperimentFlight(rec, False, float("nan"))
    rest_s = rest_duration_s(core, plant) if rest_s is None else rest_s
    if rest_s > 0.0:
        flight.events.extend(settle_at_rest(core, plant, fc, rest_s, dt_s=dt_s))
    # the records' references are the trajectory's from t = 0 (the state machine waits for the
    # estimator, the mission's reference does not)
    core.mission.start_trajectory(0.0)

    def step(_k: int, t: float):
        _read_frame(plant.sensors(t), frame, fc, core)
        if not math.isfinite(flight.t_start_s) and core.ekf.initialized:
            flight.events.extend(start_in_flight(core, t))
            flight.t_start_s = t
        out = core.tick(SensorSample.at(t, frame["gyro"], frame["f"], frame["rotors"], frame["joints"]))
        core.after_command()
        flight.events.extend(out.events)
        st = plant.state
        started = math.isfinite(flight.t_start_s)
        if started and out.state is not State.TRAJECTORY:
            flight.diverged = True
            return None
        if out.rotor_speed_cmd_rad_s is None:
            rotor_cmd, joint_cmd = hold
        else:
            rotor_cmd, joint_cmd = out.rotor_speed_cmd_rad_s, out.joint_cmd_rad
        _append_truth_ee(rec, t, st, out, rotor_cmd, joint_cmd)
        if stop is not None and stop(t, st, rotor_cmd):
            flight.diverged = True
            return None
        return rotor_cmd, joint_cmd

    n_ticks = int(round(duration_s / dt_s))
    flown = fly(plant, step, n_ticks, dt_s)
    flight.diverged = flight.diverged or flown < n_ticks
    return flight


REST_MARGIN_S = 1.0  # beyond the two windows: the biases converging, a start-up re-anchor leaving the window
AT_REST_SPEED = 1e-3  # m/s, rad/s: an initial state slower than this in every velocity is at rest


def rest_duration_s(core: CompanionCore, plant) -> float:
    """How long the vehicle rests before an experiment on the estimate (:func:`settle_at_rest`):
    the adaptation's window of poses (the mocap noise learnt), then a NIS window of poses judged
    on it (the health's verdict on the learnt noise), at the SITL's mocap rate, plus
    ``REST_MARGIN_S``: 3 s with the default sets (120 + 120 poses at 120 Hz). 0 when ``plant``
    does not start at rest (a reference that starts in motion, as the wall approaches do): a
    vehicle cannot rest in motion, its EKF starts on the first pose with its initial velocity
    uncertainty."""
    if float(np.abs(plant.state.v).max()) > AT_REST_SPEED:
        return 0.0
    est = core.estimation
    poses = est.adaptation.window_poses + est.health.nis_window_poses
    return poses / plant.params.mocap.rate_hz + REST_MARGIN_S


def settle_at_rest(core: CompanionCore, plant, fc, rest_s: float, *, dt_s: float) -> list:
    """Feed ``core`` for the ``rest_s`` before t = 0 the sensors of the vehicle held still at
    ``plant``'s initial pose, as a vehicle rests before it arms: its EKF converges (biases
    included), learns the mocap noise and fills its health windows, and its state machine
    reaches READY (the pre-arm check: estimator converged and consistent) if the estimator
    allows it. Returns the core's events (at negative times). When the core is not READY at the
    end a WARNING with the health's reason and counts is recorded (it comes with the core's
    next events, the start's): the experiment then starts on an estimator a vehicle would not
    have armed on, and its health holds or lands it.

    The rest is a twin of ``plant`` (same vehicle, mismatch, sensors and seed) reset at the
    initial pose and rotor speeds at t = -``rest_s`` and held still there
    (``Plant.hold_still``: no dynamics, as on a stand). ``plant`` itself is not touched: the
    experiment from t = 0 is the plant run it is without the rest. The core's commands are not
    applied (not armed, it sends none)."""
    twin = Plant(plant.nominal_vehicle, plant.params, seed=plant.seed)
    st = plant.state
    twin.reset(st.q, np.zeros(8), st.rotor_speed_rad_s, t0_s=-rest_s)
    frame = {
        "gyro": np.zeros(3),
        "f": np.array([0.0, 0.0, 9.81]),
        "rotors": st.rotor_speed_rad_s,
        "joints": st.q[7:9],
    }
    events = []
    t = -rest_s
    for k in range(int(round(rest_s / dt_s))):
        t = -rest_s + k * dt_s
        _read_frame(twin.sensors(t), frame, fc, core)
        out = core.tick(SensorSample.at(t, frame["gyro"], frame["f"], frame["rotors"], frame["joints"]))
        core.after_command()
        events.extend(out.events)
        twin.hold_still(dt_s)
    if core.sm.state is not State.READY:
        mon = core.ekf.monitor
        why = mon.reason or ("estimator not converged" if not core.ekf.converged else "sensors not alive")
        # (returned with the core's next events: those of the start)
        core.sm.report(
            t, Severity.WARNING, f"not ready to arm after {rest_s:g} s at rest: {why}; {mon.counts_text()}"
        )
    return events


def _read_frame(batch, frame: dict, fc, core: CompanionCore) -> None:
    """The period's samples into ``frame`` as the SITL's flight controller sends them (IMU
    clipped per sample at the ranges, then the mean or the newest; newest rotor telemetry and
    joint angles) and every arrived mocap pose into the core."""
    if batch.imu:
        samples = batch.imu if fc.imu_output == "mean" else batch.imu[-1:]
        gr, ar = fc.gyro_range_rad_s, fc.accel_range_mps2
        frame["gyro"] = np.mean([np.clip(s.gyro_rad_s_body, -gr, gr) for s in samples], axis=0)
        frame["f"] = np.mean([np.clip(s.specific_force_mps2_body, -ar, ar) for s in samples], axis=0)
    if batch.rotors:
        frame["rotors"] = batch.rotors[-1].omega_rad_s
    if batch.joints:
        frame["joints"] = batch.joints[-1].eta_rad
    for m in batch.mocap:
        core.on_mocap(m)


def _append_truth_ee(rec: FlightRecord, t: float, st, out: TickOutput, rotor_cmd, joint_cmd) -> None:
    """One row: the plant's truth (its own end-effector pose, as the truth runs record it)
    beside the core's references and commands."""
    _append_row(rec, t, st, st.contact.p_ee_world_m, st.contact.n_ee_world, out, rotor_cmd, joint_cmd)
