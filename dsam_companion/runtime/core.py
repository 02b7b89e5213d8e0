"""The companion's transport-free core: ``tick(sample) -> TickOutput``.

One call per flight-controller sensor frame (500 Hz): IMU into the EKF, joint angles through an alpha-beta tracker (the encoders
run slower than the frame rate), the state machine (health, failsafes, operator commands), the
mission reference for the current phase, and the control scheme (NMPC every 5th tick inside the
scheme). Once the commands are out the caller calls ``after_command``: the buffered mocap poses
go into the EKF at their capture times and the deferred NMPC step runs or starts. It knows
nothing of sockets: the runtime process and the tests feed it the same way.

Commands are returned only in states that command the motors (armed on the ground: idle speed;
flying: the scheme; touchdown: the spin-down ramp to idle; crashed: zero, with
``TickOutput.stop_motors`` asking the runtime to force the FC's disarm). A command with any
non-finite number is never returned: it is replaced by the safe hover command for the current
joint angles and reported.

Between frames the runtime calls ``watch(t_s)`` every few milliseconds: the time-driven
failsafes (FC link / IMU loss, mocap loss, the hold timeout) fire on the clock, not only when a
frame comes. ``record_deadline`` feeds the sustained deadline-miss failsafe, ``fc_link_fault``
reports an FC reboot or an unusable link. Mocap poses are aged from their arrival; a pose whose
capture time is not plausible against its arrival is rejected and counted (``counters``), never
fused. Every limit comes from the campaign (``CoreOptions.mission`` and ``.failsafe``).

The core's input is the one FC frame type, :class:`~dsam_companion.io.mavlink.SensorSample`
(its ``t_s`` on the core's clock); its output :class:`TickOutput` (:mod:`.frames`), its options in :mod:`.options`,
the deadline window and the NMPC plan monitor in :mod:`.health`; all are importable from here.
"""

from __future__ import annotations

import math

import numpy as np

from ..config.controller import ControllerParams
from ..config.estimation import EstimationParams
from ..config.vehicle import VehicleParams
from ..control.schemes import ControlInput, PlanSchedule, Scheme, SchemeVariant, build_scheme
from ..estimation.ekf import ErrorStateEkf, MocapUpdate
from ..estimation.mocap_calibration import OffsetRemover
from ..io.mavlink import SensorSample
from ..model import DSAMModel
from ..reference import ReferenceTable, min_jerk
from .frames import JointTracker, TickOutput
from .frames import finite as _finite
from .health import NMPC_CALLS_KEPT, DeadlineWindow, PlanMonitor
from .mission import Mission, Phase
from .options import DEFAULT_CAMPAIGN, CoreOptions, default_failsafe, default_mission
from .statemachine import FLYING, Command, Event, Health, Severity, State, StateMachine

__all__ = [
    "DEFAULT_CAMPAIGN",
    "NMPC_CALLS_KEPT",
    "TOUCHDOWN_THRUST_FRACTION",
    "CompanionCore",
    "CoreOptions",
    "SensorSample",
    "JointTracker",
    "TickOutput",
    "default_failsafe",
    "default_mission",
]

_TAKEN = frozenset(
    {MocapUpdate.ACCEPTED, MocapUpdate.INITIALIZED, MocapUpdate.REANCHORED, MocapUpdate.PENDING}
)
TOUCHDOWN_THRUST_FRACTION = 0.8  # of the hover thrust, per rotor: where the spin-down starts
_DeadlineWindow = DeadlineWindow


class CompanionCore:
    def __init__(
        self,
        vehicle: VehicleParams,
        controller: ControllerParams,
        estimation: EstimationParams,
        trajectory: ReferenceTable,
        options: CoreOptions | None = None,
        mocap_offset_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ):
        """``mocap_offset_rpy_deg``: the mocap's calibrated orientation offset (the mocap
        parameter set's ``[calibration]``), removed from every pose before the estimator."""
        self.options = opt = options or CoreOptions()
        self._mocap_offset = OffsetRemover.of(mocap_offset_rpy_deg)
        m, fs = opt.mission, opt.failsafe
        self.vehicle = vehicle
        self.estimation = estimation
        self.model = DSAMModel(vehicle)
        self.ekf = ErrorStateEkf(estimation, vehicle.gravity_mps2)
        self.joints = JointTracker()
        self.sm = StateMachine(fs)
        self.mission = Mission(
            self.model,
            trajectory,
            controller.nmpc.horizon_steps,
            controller.nmpc.step_s,
            climb_speed_mps=m.climb_speed_mps,
            land_speed_mps=m.land_speed_mps,
            ground_z_m=m.ground_z_m,
        )
        self.scheme: Scheme = build_scheme(
            opt.scheme,
            vehicle,
            controller,
            self.mission,
            opt.variant
            or SchemeVariant(
                coupling=opt.coupling,
                schedule=PlanSchedule(
                    opt.nmpc_after_command, opt.nmpc_plan_delay_ticks, opt.nmpc_wait_for_plan
                ),
            ),
            **opt.nmpc_kwargs,
        )
        self._cos_crash = math.cos(math.radians(fs.crash_tilt_deg))
        self._cos_landed = math.cos(math.radians(m.landed_max_tilt_deg))
        self._deadlines = DeadlineWindow(fs.deadline_window_s)
        self._w_hover = self.model.hover_rotor_speeds(np.zeros(2))
        # counted inputs the core did not use as given (mocap_<MocapUpdate> for every pose the
        # estimator was offered; rejected frames)
        self.counters: dict[str, int] = {
            "mocap_rejected_time": 0,
            "mocap_rejected_nonfinite": 0,
            "frames_rejected_time": 0,
            "fc_link_faults": 0,
            **{f"mocap_{u.value}": 0 for u in MocapUpdate},
        }
        self._events_sent = 0
        self.dropped_commands = 0
        self.skipped_frames = 0
        self.ticks = 0
        self.plans = PlanMonitor(lambda t, severity, text: self.sm.report(t, severity, text))
        self._restart_inputs()
        self._prev_state = self.sm.state

    def _restart_inputs(self) -> None:
        """Forget every input and its time (start, or an FC reboot whose clock restarts)."""
        self._mocap: list = []  # (reading, arrival time on the FC clock)
        self._after_done = False  # after_command() ran since the last tick
        self._t_imu: float = -math.inf
        self._t_mocap: float = -math.inf  # arrival of the newest pose the estimator took
        self._t_joint: float = -math.inf
        self._t_last_tick = -math.inf
        self._fc_armed: bool | None = None
        self._spinup_until = -math.inf
        self._t_takeoff = math.inf  # fault injection counts from the take-off command
        self.plans.restart()
        self._nonfinite_injected = False
        self._spinup_from = 0.0
        self._spindown_from = -math.inf
        self._spindown_w2 = self._w_hover**2
        self._last_rotors = np.zeros(4)
        self._last_cmd = np.zeros(4)
        self._tilt_deg = 0.0
        self._miss_fraction = 0.0
        self._deadlines.reset()
        self.health: Health | None = None  # of the last tick or watch

    # -- inputs -----------------------------------------------------------------------------------
    def on_mocap(self, reading, t_arrival_s: float | None = None) -> None:
        """A pose (``t_capture_s`` on the FC clock, ``occluded``, ``p_world_m``, ``q_wxyz``) that
        arrived at ``t_arrival_s`` (FC clock; None: at its capture time, for in-process callers);
        fused by the next ``after_command`` (or the next tick, for a caller that never calls it).

        Rejected and counted, never fused: a non-finite capture or arrival time or pose
        (``counters["mocap_rejected_nonfinite"]``); a capture time later than the arrival plus
        ``failsafe.mocap_max_future_s``, earlier than the arrival minus
        ``failsafe.mocap_max_latency_s``, or (whatever the arrival) later than the newest frame
        plus ``mocap_max_future_s + imu_timeout_s`` (``counters["mocap_rejected_time"]``)."""
        fs = self.options.failsafe
        try:
            tc = float(reading.t_capture_s)
            ta = tc if t_arrival_s is None else float(t_arrival_s)
            occluded = bool(reading.occluded)
            ok = math.isfinite(tc) and math.isfinite(ta)
            if ok and not occluded:
                ok = _finite(reading.p_world_m) and _finite(reading.q_wxyz)
        except (AttributeError, TypeError, ValueError):
            ok = False
        if not ok:
            self.counters["mocap_rejected_nonfinite"] += 1
            return
        if (
            tc > ta + fs.mocap_max_future_s
            or tc < ta - fs.mocap_max_latency_s
            or tc > self._t_last_tick + fs.mocap_max_future_s + fs.imu_timeout_s
        ):
            self.counters["mocap_rejected_time"] += 1
            return
        self._mocap.append((reading, ta))

    def command(self, t_s: float, cmd: Command) -> tuple[bool, str]:
        """An operator command; refused (with the reason) where the state machine or the
        vehicle's position does not allow it."""
        if cmd is Command.TAKEOFF and self.ekf.initialized:
            p = self.ekf.output().p_b_world
            d = float(np.hypot(*(p[0:2] - self.mission.start_x[0:2])))
            lim = self.options.mission.max_takeoff_offset_m
            if d > lim:
                return False, (
                    f"refusing take-off: the vehicle is {d:.2f} m (horizontally) from the trajectory's start; "
                    f"place it within {lim:g} m"
                )
        ok, why = self.sm.command(t_s, cmd)
        if ok:
            self._on_state_change(t_s)
        return ok, why

    # -- the clock, faults ------------------------------------------------------------------------
    def watch(self, t_s: float) -> list[Event]:
        """Evaluate every failsafe at ``t_s`` (FC clock; the runtime's estimate when no frame
        came) without a frame: FC link / IMU loss, mocap loss and the hold timeout on the sample
        ages at ``t_s``; estimator health, tracking error, tilt and the deadline window as of the
        last tick (they change only with frames). Returns the events recorded since the last
        tick or watch (not returned again). Never raises."""
        try:
            t = float(t_s)
            if not math.isfinite(t):
                return []
            h = self.health
            if h is None:
                health = self._health(t, False, False, 0.0)
            else:
                health = self._health(t, h.estimator_converged, h.estimator_diverged, h.tracking_error_m)
            self.sm.update(t, health)
            self._on_state_change(t)
            return self._new_events()
        except Exception as e:  # a failsafe check must never take the runtime down
            try:
                self.sm.report(
                    float(t_s) if isinstance(t_s, (int, float)) else math.nan,
                    Severity.ERROR,
                    f"watch failed: {type(e).__name__}: {e}",
                )
                return self._new_events()
            except Exception:
                return []

    def record_deadline(self, t_s: float, missed: bool) -> None:
        """One real-time tick at ``t_s`` (FC clock) and whether it missed its deadline (the
        runtime calls it per tick in real time, never in lockstep). More than
        ``failsafe.max_deadline_miss_fraction`` of the ticks of the last
        ``failsafe.deadline_window_s`` missed, in flight: land (one CRITICAL event, with the
        next tick's or watch's events)."""
        t = float(t_s)
        if not math.isfinite(t):
            return
        self._miss_fraction = f = self._deadlines.record(t, bool(missed))
        if f > self.options.failsafe.max_deadline_miss_fraction and self.sm.state in FLYING:
            h = self.health
            if h is not None:
                h.deadline_miss_fraction = f
                self.sm.update(t, h)
                self._on_state_change(t)

    def fc_link_fault(self, t_s: float, why: str) -> None:
        """The FC's sample clock was reset (an FC reboot) or its link is unusable. Armed:
        FC_FAILSAFE with the reason (the FC's own failsafe flies; the core sends nothing); on
        the ground: BOOT. Either way the estimator, the joint tracker and every input time start
        again from the next frames (their times may restart from 0)."""
        self.counters["fc_link_faults"] += 1
        t = float(t_s) if isinstance(t_s, (int, float)) and math.isfinite(t_s) else self._t_last_tick
        self.sm.fc_link_fault(t, str(why))
        self.ekf = ErrorStateEkf(self.estimation, self.vehicle.gravity_mps2)
        self.joints = JointTracker()
        self.scheme.reset()
        self._restart_inputs()
        self._prev_state = self.sm.state

    def active_causes(self) -> set[str]:
        """The failsafe causes in force (for DSAM_CONTROLLER_STATUS.failsafe_flags), names from
        {"mocap_lost", "estimator_diverged", "tracking_error", "crash", "deadline_sustained",
        "fc_link"}: the cause of the current failsafe state and every condition that holds."""
        return self.sm.active_causes(self.health)

    def _new_events(self) -> list[Event]:
        events = self.sm.events_since(self._events_sent)
        self._events_sent = self.sm.events_total
        return events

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
        if new is State.TOUCHDOWN:
            # the spin-down starts below the weight at once (TOUCHDOWN_THRUST_FRACTION of hover, or
            # the last command where that is lower): the last flight command could hold more than
            # hover thrust (the controller still pushing towards a reference at the gear) and, ramped
            # down slowly from there, lifted the vehicle 2 cm off its gear in a loopback landing
            self._spindown_from = t_s
            w2 = TOUCHDOWN_THRUST_FRACTION * self._w_hover**2
            self._spindown_w2 = np.minimum(np.square(self._last_cmd), w2) if _finite(self._last_cmd) else w2
        if not self.ekf.initialized:
            return
        q, v, _, _ = self._estimate()
        x = self._x17(q, v)
        if new is State.TAKEOFF:
            self._t_takeoff = t_s
            self.scheme.reset()
            spinup = self.options.mission.spinup_s
            self._spinup_until = t_s + spinup
            self._spinup_from = t_s
            self.mission.takeoff(t_s + spinup, x)
        elif new is State.HOVER:
            self.mission.hover(t_s, x if self.mission.phase is Phase.HOLD else None)
        elif new is State.TRAJECTORY:
            self.mission.start_trajectory(t_s)
        elif new is State.HOLD:
            self.mission.hold(t_s, x)
        elif new is State.LAND:
            self.mission.land(t_s, x)
        if new in (State.HOLD, State.LAND) and self.sm.cause == "estimator_inconsistent":
            self.ekf.monitor.fallback = True  # hold and land on the learnt mocap noise

    def _inject_faults(self, t: float, rotor_cmd: np.ndarray) -> np.ndarray:
        """The campaign's ``[fault_injection]``: from ``nmpc_failure_after_takeoff_s`` after
        take-off every NMPC step fails; at ``nonfinite_command_after_takeoff_s`` one rotor
        command is made NaN (the check below must replace it)."""
        fi = self.options.fault_injection
        since = t - self._t_takeoff
        nmpc = getattr(self.scheme, "nmpc", None)
        if nmpc is not None and 0 <= fi.nmpc_failure_after_takeoff_s <= since and not nmpc.inject_failure:
            nmpc.inject_failure = True
            self.sm.report(t, Severity.WARNING, "fault injection: NMPC steps fail from now on")
        if 0 <= fi.nonfinite_command_after_takeoff_s <= since and not self._nonfinite_injected:
            self._nonfinite_injected = True
            self.sm.report(t, Severity.WARNING, "fault injection: a NaN rotor command")
            rotor_cmd = np.array(rotor_cmd, dtype=float)
            rotor_cmd[0] = math.nan
        return rotor_cmd

    def _estimator_fault(self, t: float) -> bool:
        """``[fault_injection] estimator_unhealthy_after_takeoff_s``: the estimator reports itself
        unhealthy from then on."""
        fi = self.options.fault_injection
        return fi is not None and 0 <= fi.estimator_unhealthy_after_takeoff_s <= t - self._t_takeoff

    def _safe_command(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eta = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
        try:
            w = self.model.hover_rotor_speeds(eta)
        except ValueError:
            w = self.model.hover_rotor_speeds(np.zeros(2))
        return w, eta

    @property
    def last_nmpc_solve_s(self) -> float:
        """The solver's wall time for the newest plan (s)."""
        return self.plans.last_solve_s

    @property
    def nmpc_calls_s(self):
        """Per plan: its compiled call's wall and CPU time (s), the newest ``NMPC_CALLS_KEPT``
        (a deque the runtime empties)."""
        return self.plans.calls_s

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
            self.plans.check(self._t_last_tick, self.scheme)
        else:
            self._fuse_mocap()

    def _fuse_mocap(self) -> None:
        """The buffered poses into the EKF; every result counted. The mocap age is measured from
        the arrival of the newest pose the estimator took (accepted, initialized, re-anchored,
        or pending: captured after the newest IMU sample, within the capture-time check)."""
        c = self.counters
        for m, ta in self._mocap:
            if m.occluded:
                c["mocap_occluded"] += 1
                continue
            q = m.q_wxyz if self._mocap_offset is None else self._mocap_offset(m.q_wxyz)
            res = self.ekf.update_mocap(m.t_capture_s, m.p_world_m, q)
            c["mocap_" + res.value] += 1
            if res in _TAKEN and ta > self._t_mocap:
                self._t_mocap = ta
        self._mocap.clear()

    def _frame_time(self, s: SensorSample) -> float | None:
        """The frame's time, or None (counted) when it is not finite or not after the last
        tick's: such a frame is not ticked on (the runtime reports a reset FC clock as a link
        fault)."""
        try:
            t = float(s.t_s)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t) or t <= self._t_last_tick:
            self.counters["frames_rejected_time"] += 1
            return None
        return t

    def absorb(self, s: SensorSample) -> None:
        """A frame that arrived too late to be ticked on (a newer one is waiting): its IMU sample
        still goes into the estimator, its joints into the tracker; no control, no command.

        The scheme does not see it: its filters and tick clock skip the frame. A skipped frame
        holds the last command one period longer, i.e. adds actuation delay; put through the
        scheme's filters it would also lengthen the rotor-speed history counted in ticks
        (``filters.rotor_speed_delay_ticks``), which on the frame clock it does not."""
        t = self._frame_time(s)
        if t is None:
            return
        self._take_frame(t, s)
        self.skipped_frames += 1

    def _take_frame(self, t: float, s: SensorSample) -> None:
        """A frame's IMU sample into the estimator (which places it [imu] delay_s before the stamp), its joints into the tracker, its armed flag."""
        if self.ekf.predict(t, s.gyro_body_rad_s, s.specific_force_body_mps2):
            self._t_imu = t
        if _finite(s.joint_angle_rad):
            self.joints.update(t, np.asarray(s.joint_angle_rad, dtype=float))
            self._t_joint = t
        if s.fc_armed is not None:
            self._fc_armed = bool(s.fc_armed)

    def tick(self, s: SensorSample) -> TickOutput:
        """One frame: the estimator, the failsafes and the state machine, then the command of
        the state (see the module doc). A frame whose time is not usable is not ticked on."""
        t = self._frame_time(s)
        if t is None:
            return self._idle_output(self._t_last_tick)
        self.ticks += 1
        self._t_last_tick = t
        self._take_frame(t, s)
        if not self._after_done:  # the caller does not call after_command: fuse mocap here
            self._fuse_mocap()
        self._after_done = False
        if _finite(s.rotor_speed_rad_s):
            self._last_rotors = np.asarray(s.rotor_speed_rad_s, dtype=float)
        out = self.ekf.output() if self.ekf.initialized else None
        est = self._estimate(out) if out is not None else None
        self._evaluate(t, out, est)
        q, v = (est[0], est[1]) if est is not None else self._rest_estimate()
        rotor_cmd, joint_cmd, diag = self._command(t, q, v, est)
        rotor_cmd, joint_cmd = self._checked(t, q, rotor_cmd, joint_cmd)
        return self._output(t, q, v, rotor_cmd, joint_cmd, diag)

    def _health(self, t: float, converged: bool, diverged: bool, tracking_m: float) -> Health:
        """The failsafes' inputs at ``t``: the sample ages now, the rest as last evaluated."""
        mon = self.ekf.monitor
        self.health = Health(
            estimator_level=mon.level,
            estimator_text=f"{mon.reason}; {mon.counts_text()}" if mon.level else "",
            imu_age_s=t - self._t_imu,
            mocap_age_s=t - self._t_mocap,
            joints_age_s=t - self._t_joint,
            estimator_converged=converged,
            estimator_diverged=diverged,
            tracking_error_m=tracking_m,
            tilt_deg=self._tilt_deg,
            deadline_miss_fraction=self._miss_fraction,
            fc_armed=self._fc_armed,
            nmpc_failing_s=self.plans.failing_s(t),
        )
        return self.health

    def _evaluate(self, t: float, out, est) -> None:
        """The tick's health (tilt, landed, tracking error from the estimate) into the state
        machine, and the mission follows its state."""
        mi = self.options.mission
        landed = False
        tracking = 0.0
        if est is not None:
            q, v = est[0], est[1]
            qx, qy = float(q[4]), float(q[5])
            cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # body z . world z
            self._tilt_deg = math.degrees(math.acos(min(1.0, max(-1.0, cos_tilt))))
            landed = (
                q[2] <= self.mission.ground_z_m + mi.landed_height_m
                and abs(v[2]) < 0.1
                and cos_tilt >= self._cos_landed
            )
            if self.sm.flying:
                tracking = float(np.linalg.norm(q[0:3] - self.mission.base_reference_now(t)))
        health = self._health(
            t,
            bool(out is not None and out.converged),
            bool(out is not None and not out.healthy) or self._estimator_fault(t),
            tracking,
        )
        self.sm.update(
            t,
            health,
            takeoff_done=self.mission.vertical_done(t) and self.mission.phase is Phase.TAKEOFF,
            trajectory_done=self.mission.trajectory_done(t),
            landed=landed and self.mission.vertical_done(t) and self.mission.phase is Phase.LAND,
            spun_down=t - self._spindown_from >= mi.spindown_s,
        )
        self._on_state_change(t)

    def _command(self, t: float, q: np.ndarray, v: np.ndarray, est):
        """(rotor command, joint command, the scheme's diagnostics) of the state: idle armed on
        the ground, the spin-down at touchdown, zero crashed, the scheme in flight (with the
        spin-up ramp on the ground first); (None, None, None): send nothing."""
        mi = self.options.mission
        state = self.sm.state
        if state is State.ARMED:
            return np.full(4, mi.idle_speed_rad_s), self._joints_held(q), None
        if state is State.TOUCHDOWN:  # min-jerk in thrust from the last command down to idle
            a = min_jerk((t - self._spindown_from) / mi.spindown_s)
            w0 = mi.idle_speed_rad_s
            rotor_cmd = np.sqrt(np.maximum(self._spindown_w2 + a * (w0 * w0 - self._spindown_w2), 0.0))
            return rotor_cmd, self._joints_held(q), None
        if state is State.CRASHED:
            return np.zeros(4), None, None
        if not (self.sm.flying and est is not None):
            return None, None, None
        ci = ControlInput(
            q=q,
            v=v,
            specific_force_body_mps2=est[2],
            gyro_body_rad_s=est[3],
            rotor_speeds_rad_s=self._last_rotors,
        )
        cmd = self.scheme.tick(t, ci)
        rotor_cmd, joint_cmd = cmd.rotor_speeds_rad_s, cmd.joint_positions_rad
        if t < self._spinup_until:  # spin-up on the ground: the scheme runs (filters warm) but
            # the rotors follow a min-jerk ramp in thrust from idle to the hover speeds
            a = min_jerk((t - self._spinup_from) / mi.spinup_s)
            w0 = mi.idle_speed_rad_s
            rotor_cmd = np.sqrt(w0 * w0 + a * (self._w_hover**2 - w0 * w0))
            joint_cmd = self._joints_held(q)
        self.plans.check(t, self.scheme)
        return rotor_cmd, joint_cmd, cmd.diagnostics

    def _joints_held(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)

    def _checked(self, t: float, q: np.ndarray, rotor_cmd, joint_cmd):
        """The campaign's fault injection, then the last line: a command with a non-finite
        number is replaced by the hover command for the current joint angles and reported."""
        if self.options.fault_injection is not None and rotor_cmd is not None:
            rotor_cmd = self._inject_faults(t, rotor_cmd)
        if rotor_cmd is not None and not (_finite(rotor_cmd) and (joint_cmd is None or _finite(joint_cmd))):
            self.dropped_commands += 1
            self.sm.report(t, Severity.ERROR, "non-finite command replaced by the hover command")
            rotor_cmd, joint_cmd = self._safe_command(q)
        if rotor_cmd is not None:
            self._last_cmd = rotor_cmd
        return rotor_cmd, joint_cmd

    @staticmethod
    def _rest_estimate() -> tuple[np.ndarray, np.ndarray]:
        """The (q, v) reported while the estimator has no estimate: at the origin, at rest."""
        return np.r_[np.zeros(3), 1.0, np.zeros(5)], np.zeros(8)

    def _idle_output(self, t: float) -> TickOutput:
        """No control this frame (a rejected frame time): nothing to send (zero when crashed)."""
        q, v = self._estimate()[0:2] if self.ekf.initialized else self._rest_estimate()
        crashed = self.sm.state is State.CRASHED
        return self._output(t, q, v, np.zeros(4) if crashed else None, None, None)

    def _output(self, t: float, q, v, rotor_cmd, joint_cmd, diag) -> TickOutput:
        """The tick's output (the one place it is built): the commands, the events since the
        last output, the estimate, the mission's end-effector reference at ``t``, the NMPC's
        flags and force estimate from the scheme's diagnostics (None: not flying)."""
        state = self.sm.state
        p_e_ref, n_e_ref = self.mission.ee_reference_now(t)
        f_n_ref, contact_ref = self.mission.contact_reference_now(t)
        return TickOutput(
            t_s=t,
            state=state,
            rotor_speed_cmd_rad_s=rotor_cmd,
            joint_cmd_rad=joint_cmd,
            events=self._new_events(),
            q_est=q,
            v_est=v,
            p_e_ref_world_m=p_e_ref,
            n_e_ref_world=n_e_ref,
            f_n_ref_n=f_n_ref,
            contact_indicator_ref=contact_ref,
            nmpc_ok=bool(diag.nmpc_ok) if diag is not None else False,
            nmpc_solved=bool(diag.nmpc_solved) if diag is not None else False,
            f_ext_world_n=diag.wrench.force_world_n if diag is not None else np.zeros(3),
            diagnostics=diag,
            stop_motors=state is State.CRASHED,
        )
