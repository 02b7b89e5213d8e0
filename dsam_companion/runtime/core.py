"""The companion's transport-free core: ``tick(sample) -> TickOutput``.

One call per flight-controller sensor frame (500 Hz): IMU into the EKF, joint angles through an alpha-beta tracker (the encoders
run slower than the frame rate), the state machine (health, failsafes, operator commands), the
mission reference for the current phase, and the control scheme (NMPC every 5th tick inside the
scheme). Once the commands are out the caller calls ``after_command``: the buffered mocap poses
go into the EKF at their capture times and the deferred NMPC step runs or starts. It knows
nothing of sockets: the runtime process and the tests feed it the same way.

Commands are returned only in states that command the motors (armed on the ground: idle speed;
flying: the scheme). A command with any non-finite number is never returned: it is replaced by
the safe hover command for the current joint angles and reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config.controller import ControllerParams
from ..config.estimation import EstimationParams
from ..config.vehicle import VehicleParams
from ..control.schemes import ControlInput, Scheme, build_scheme
from ..estimation.ekf import ErrorStateEkf
from ..model import DSAMModel
from ..reference import ReferenceTable, min_jerk
from .mission import Mission, Phase
from .statemachine import Command, Event, FailsafeTimeouts, Health, Severity, State, StateMachine


def _finite(a) -> bool:
    """Every number of ``a`` is finite (a sum is finite only then, short of overflow; ~5x
    cheaper than np.all(np.isfinite(a)) for a few numbers)."""
    return math.isfinite(float(np.add.reduce(np.asarray(a, dtype=float), axis=None)))


@dataclass(slots=True)
class FcSample:
    """One flight-controller sensor frame in SI units, time on the FC clock (s)."""

    t_s: float
    gyro_body_rad_s: np.ndarray
    specific_force_body_mps2: np.ndarray
    rotor_speed_rad_s: np.ndarray
    joint_angle_rad: np.ndarray


@dataclass(slots=True)
class TickOutput:
    t_s: float
    state: State
    rotor_speed_cmd_rad_s: np.ndarray | None  # None: send nothing (the FC's failsafe rules)
    joint_cmd_rad: np.ndarray | None
    events: list[Event]
    q_est: np.ndarray
    v_est: np.ndarray
    p_e_ref_world_m: np.ndarray
    n_e_ref_world: np.ndarray
    nmpc_ok: bool
    nmpc_solved: bool
    f_ext_world_n: np.ndarray
    diagnostics: object = None  # the scheme's Diagnostics of this tick (None outside flight)


class JointTracker:
    """alpha-beta tracker of the joint angles: smooth angle and rate from held encoder values.
    Critically damped g-h gains for theta = 0.8: alpha = 1 - theta^2, beta = (1 - theta)^2."""

    def __init__(self, alpha: float = 0.36, beta: float = 0.04):
        self.alpha, self.beta = alpha, beta
        self.eta = np.zeros(2)
        self.eta_dot = np.zeros(2)
        self.t: float | None = None

    def update(self, t_s: float, eta_meas: np.ndarray) -> None:
        if self.t is None:
            self.eta = np.array(eta_meas, dtype=float)
            self.t = t_s
            return
        dt = t_s - self.t
        self.t = t_s
        if dt <= 0:
            return
        pred = self.eta + dt * self.eta_dot
        r = eta_meas - pred
        self.eta = pred + self.alpha * r
        self.eta_dot = self.eta_dot + (self.beta / dt) * r


@dataclass
class CoreOptions:
    scheme: str = "nmpc-ff-cindi"
    coupling: str = "whole-body"
    idle_speed_rad_s: float = 150.0
    ground_z_m: float = 0.08  # base CoG height when resting on the landing gear (world z)
    spinup_s: float = 1.0  # take-off: rotors ramp from idle to hover before the climb
    climb_speed_mps: float = 0.4  # take-off: peak climb speed of the min-jerk climb
    land_speed_mps: float = 0.4
    landed_height_m: float = 0.015
    max_takeoff_offset_m: float = 0.1
    timeouts: FailsafeTimeouts = field(default_factory=FailsafeTimeouts)
    # the NMPC tick's command goes out before the solve (Scheme.nmpc_after_command): the caller
    # calls after_command() once the tick's commands are sent
    nmpc_after_command: bool = True
    # the tick (after the NMPC tick) whose command is the first from the new plan; > 1: the
    # compiled step runs on the solver's worker thread meanwhile (Scheme.nmpc_plan_delay_ticks)
    nmpc_plan_delay_ticks: int = 1
    # False (the companion in real time): a background step not done when its plan is due is
    # taken when it is, the tick never waits for it (Scheme.nmpc_wait_for_plan)
    nmpc_wait_for_plan: bool = True
    nmpc_kwargs: dict = field(default_factory=dict)


class CompanionCore:
    def __init__(
        self,
        vehicle: VehicleParams,
        controller: ControllerParams,
        estimation: EstimationParams,
        trajectory: ReferenceTable,
        options: CoreOptions | None = None,
    ):
        self.options = opt = options or CoreOptions()
        self.vehicle = vehicle
        self.model = DSAMModel(vehicle)
        self.ekf = ErrorStateEkf(estimation, vehicle.gravity_mps2)
        self.joints = JointTracker()
        self.sm = StateMachine(opt.timeouts)
        self.mission = Mission(
            self.model,
            trajectory,
            controller.nmpc.horizon_steps,
            controller.nmpc.step_s,
            climb_speed_mps=opt.climb_speed_mps,
            land_speed_mps=opt.land_speed_mps,
            ground_z_m=opt.ground_z_m,
        )
        self.scheme: Scheme = build_scheme(
            opt.scheme,
            vehicle,
            controller,
            self.mission,
            coupling=opt.coupling,
            nmpc_after_command=opt.nmpc_after_command,
            nmpc_plan_delay_ticks=opt.nmpc_plan_delay_ticks,
            nmpc_wait_for_plan=opt.nmpc_wait_for_plan,
            **opt.nmpc_kwargs,
        )
        self._mocap: list = []
        self._after_done = False  # after_command() ran since the last tick
        self._t_imu: float = -math.inf
        self._t_mocap: float = -math.inf
        self._t_joint: float = -math.inf
        self._prev_state = self.sm.state
        self._spinup_until = -math.inf
        self._spinup_from = 0.0
        self._w_hover = self.model.hover_rotor_speeds(np.zeros(2))
        self._last_rotors = np.zeros(4)
        self._events_sent = 0
        self.dropped_commands = 0
        self.skipped_frames = 0
        self.ticks = 0
        self._t_last_tick = -math.inf
        self.health: Health | None = None  # of the last tick
        self._solves_seen = 0
        self.last_nmpc_solve_s = math.nan  # the solver's wall time for the newest plan
        self.nmpc_calls_s: list[tuple[float, float]] = []  # per plan: compiled call wall, CPU (s)

    # -- inputs -----------------------------------------------------------------------------------
    def on_mocap(self, reading) -> None:
        """A pose (``t_capture_s`` on the FC clock, ``occluded``, ``p_world_m``, ``q_wxyz``);
        fused by the next ``after_command`` (or the next tick, for a caller that never calls it)."""
        self._mocap.append(reading)

    def command(self, t_s: float, cmd: Command) -> tuple[bool, str]:
        """An operator command; refused (with the reason) where the state machine or the
        vehicle's position does not allow it."""
        if cmd is Command.TAKEOFF and self.ekf.initialized:
            p = self.ekf.output().p_b_world
            d = float(np.hypot(*(p[0:2] - self.mission.start_x[0:2])))
            if d > self.options.max_takeoff_offset_m:
                return False, (
                    f"refusing take-off: the vehicle is {d:.2f} m (horizontally) from the trajectory's start; "
                    f"place it within {self.options.max_takeoff_offset_m:g} m"
                )
        ok, why = self.sm.command(t_s, cmd)
        if ok:
            self._on_state_change(t_s)
        return ok, why

    # -- helpers ----------------------------------------------------------------------------------
    def _estimate(self, out=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        out = self.ekf.output() if out is None else out
        q = np.concatenate((out.p_b_world, out.q_IB, self.joints.eta))  # np.r_ costs ~25 us a call
        v = np.concatenate((out.v_b_world, out.omega_b_body, self.joints.eta_dot))
        return q, v, out.specific_force_body, out.omega_b_body

    def _x17(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.concatenate((q[0:3], v[0:3], q[3:7], v[3:6], q[7:9], v[6:8]))

    def _on_state_change(self, t_s: float) -> None:
        new = self.sm.state
        if new is self._prev_state:
            return
        self._prev_state = new
        if not self.ekf.initialized:
            return
        q, v, _, _ = self._estimate()
        x = self._x17(q, v)
        if new is State.TAKEOFF:
            self.scheme.reset()
            self._spinup_until = t_s + self.options.spinup_s
            self._spinup_from = t_s
            self.mission.takeoff(t_s + self.options.spinup_s, x)
        elif new is State.HOVER:
            self.mission.hover(t_s, x if self.mission.phase is Phase.HOLD else None)
        elif new is State.TRAJECTORY:
            self.mission.start_trajectory(t_s)
        elif new is State.HOLD:
            self.mission.hold(t_s, x)
        elif new is State.LAND:
            self.mission.land(t_s, x)

    def _safe_command(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eta = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
        try:
            w = self.model.hover_rotor_speeds(eta)
        except ValueError:
            w = self.model.hover_rotor_speeds(np.zeros(2))
        return w, eta

    def _check_new_plan(self, t_s: float) -> None:
        """Report a new NMPC plan that is a fallback (solved in the tick or after the command)."""
        n = self.scheme.n_nmpc_solves
        if n == self._solves_seen:
            return
        self._solves_seen = n
        plan = self.scheme.plan
        self.last_nmpc_solve_s = float(getattr(plan, "solve_time_s", math.nan))
        nmpc = self.scheme.nmpc  # its compiled call: wall and CPU time (the worker's, started)
        self.nmpc_calls_s.append(
            (
                getattr(nmpc, "last_compiled_call_s", math.nan),
                getattr(nmpc, "last_compiled_call_cpu_s", math.nan),
            )
        )
        if not bool(getattr(plan, "ok", False)):
            fallback = getattr(plan, "fallback_used", None)
            status = getattr(plan, "status_str", getattr(plan, "status", None))
            self.sm.report(t_s, Severity.WARNING, f"NMPC fallback: {fallback} ({status})")

    # -- the tick ---------------------------------------------------------------------------------
    def after_command(self) -> None:
        """Once the tick's commands are out: the NMPC solve the tick deferred (every 5th tick in
        flight; see ``CoreOptions.nmpc_after_command``) is run or started, or else the mocap poses
        buffered so far go into the EKF (a pose is 10 ms or more old when it arrives; fusing it
        one or two ticks later costs nothing and keeps the update, ~0.1-0.2 ms, out of the
        command's latency). A fallback plan is reported (its event goes out with the next
        tick's)."""
        self._after_done = True
        if self.scheme.has_deferred_solve:
            # an NMPC tick: its solve starts now and the poses wait one tick (a pose and a solve
            # on the same tick made that tick's after-command work, and the next frame's wait,
            # the longest of the loop)
            self.scheme.finish_tick()
            self._check_new_plan(self._t_last_tick)
        else:
            self._fuse_mocap()

    def _fuse_mocap(self) -> None:
        for m in self._mocap:
            if not m.occluded:
                res = self.ekf.update_mocap(m.t_capture_s, m.p_world_m, m.q_wxyz)
                if res.value in ("accepted", "initialized", "reanchored", "pending"):
                    self._t_mocap = max(self._t_mocap, m.t_capture_s)
        self._mocap.clear()

    def absorb(self, s: FcSample) -> None:
        """A frame that arrived too late to be ticked on (a newer one is waiting): its IMU sample
        still goes into the estimator, its joints into the tracker; no control, no command.

        The scheme does not see it: its filters and tick clock skip the frame. Measured in process
        (0.6 m eight, commands one tick late, 20 % of the frames skipped at random), putting
        skipped frames through the scheme's filters made CINDI worse, 1.0 -> 3.8 cm EE RMSE: a
        skipped frame holds the last command one period longer, i.e. adds actuation delay, and
        the rotor-speed history counted in ticks (``filters.rotor_speed_delay_ticks``) then
        lengthens with it; on the frame clock it does not."""
        t = float(s.t_s)
        if self.ekf.predict(t, s.gyro_body_rad_s, s.specific_force_body_mps2):
            self._t_imu = t
        if _finite(s.joint_angle_rad):
            self.joints.update(t, np.asarray(s.joint_angle_rad, dtype=float))
            self._t_joint = t
        self.skipped_frames += 1

    def tick(self, s: FcSample) -> TickOutput:
        t = float(s.t_s)
        self.ticks += 1
        self._t_last_tick = t
        if self.ekf.predict(t, s.gyro_body_rad_s, s.specific_force_body_mps2):
            self._t_imu = t
        if not self._after_done:  # the caller does not call after_command: fuse mocap here
            self._fuse_mocap()
        self._after_done = False
        if _finite(s.joint_angle_rad):
            self.joints.update(t, np.asarray(s.joint_angle_rad, dtype=float))
            self._t_joint = t
        if _finite(s.rotor_speed_rad_s):
            self._last_rotors = np.asarray(s.rotor_speed_rad_s, dtype=float)

        out = self.ekf.output() if self.ekf.initialized else None
        landed = False
        q = v = None
        tracking = 0.0
        if out is not None:
            q, v, f_corr, gyro_corr = self._estimate(out)
            landed = q[2] <= self.mission.ground_z_m + self.options.landed_height_m and abs(v[2]) < 0.1
            if self.sm.flying:
                tracking = float(np.linalg.norm(q[0:3] - self.mission.base_reference_now(t)))
        health = Health(
            imu_age_s=t - self._t_imu,
            mocap_age_s=t - self._t_mocap,
            joints_age_s=t - self._t_joint,
            estimator_converged=bool(out is not None and out.converged),
            estimator_diverged=bool(out is not None and not out.healthy),
            tracking_error_m=tracking,
        )
        self.health = health
        self.sm.update(
            t,
            health,
            takeoff_done=self.mission.vertical_done(t) and self.mission.phase is Phase.TAKEOFF,
            trajectory_done=self.mission.trajectory_done(t),
            landed=landed and self.mission.vertical_done(t) and self.mission.phase is Phase.LAND,
        )
        self._on_state_change(t)

        rotor_cmd = joint_cmd = None
        diag = None
        nmpc_ok = nmpc_solved = False
        f_ext = np.zeros(3)
        state = self.sm.state
        if q is None:
            q, v = np.r_[np.zeros(3), 1.0, np.zeros(5)], np.zeros(8)
        if state is State.ARMED:
            rotor_cmd = np.full(4, self.options.idle_speed_rad_s)
            joint_cmd = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
        elif self.sm.flying and out is not None:
            ci = ControlInput(
                q=q,
                v=v,
                specific_force_body_mps2=f_corr,
                gyro_body_rad_s=gyro_corr,
                rotor_speeds_rad_s=self._last_rotors,
            )
            cmd = self.scheme.tick(t, ci)
            rotor_cmd, joint_cmd = cmd.rotor_speeds_rad_s, cmd.joint_positions_rad
            if t < self._spinup_until:  # spin-up on the ground: the scheme runs (filters warm) but
                # the rotors follow a min-jerk ramp in thrust from idle to the hover speeds
                a = min_jerk((t - self._spinup_from) / self.options.spinup_s)
                w0 = self.options.idle_speed_rad_s
                rotor_cmd = np.sqrt(w0 * w0 + a * (self._w_hover**2 - w0 * w0))
                joint_cmd = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
            d = diag = cmd.diagnostics
            nmpc_ok, nmpc_solved = bool(d.nmpc_ok), bool(d.nmpc_solved)
            f_ext = d.wrench.force_world_n
            self._check_new_plan(t)
        if rotor_cmd is not None and not (_finite(rotor_cmd) and _finite(joint_cmd)):
            self.dropped_commands += 1
            self.sm.report(t, Severity.ERROR, "non-finite command replaced by the hover command")
            rotor_cmd, joint_cmd = self._safe_command(q)
        p_e_ref, n_e_ref = self.mission.ee_reference_now(t)
        events = self.sm.events[self._events_sent :]
        self._events_sent = len(self.sm.events)
        return TickOutput(
            t_s=t,
            state=state,
            rotor_speed_cmd_rad_s=rotor_cmd,
            joint_cmd_rad=joint_cmd,
            events=events,
            q_est=q,
            v_est=v,
            p_e_ref_world_m=p_e_ref,
            n_e_ref_world=n_e_ref,
            nmpc_ok=nmpc_ok,
            nmpc_solved=nmpc_solved,
            f_ext_world_n=f_ext,
            diagnostics=diag,
        )
