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
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..config.campaign import FailsafeParams, MissionParams, load_campaign
from ..config.controller import ControllerParams
from ..config.estimation import EstimationParams
from ..config.vehicle import VehicleParams
from ..control.schemes import ControlInput, PlanSchedule, Scheme, SchemeVariant, build_scheme
from ..estimation.ekf import ErrorStateEkf, MocapUpdate
from ..model import DSAMModel
from ..reference import ReferenceTable, min_jerk
from .mission import Mission, Phase
from .statemachine import (
    FLYING,
    Command,
    Event,
    FailsafeTimeouts,
    Health,
    Severity,
    State,
    StateMachine,
)

DEFAULT_CAMPAIGN = "sitl_eight"  # CoreOptions' defaults: this campaign's mission and failsafe
_TAKEN = frozenset(
    {MocapUpdate.ACCEPTED, MocapUpdate.INITIALIZED, MocapUpdate.REANCHORED, MocapUpdate.PENDING}
)
TOUCHDOWN_THRUST_FRACTION = 0.8  # of the hover thrust, per rotor: where the spin-down starts
NMPC_CALLS_KEPT = 1024  # CompanionCore.nmpc_calls_s: the newest plans' call times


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
    fc_armed: bool | None = None  # the FC's ARMED flag of the frame (None: not known)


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
    # CRASHED: the runtime must force the FC's disarm (COMMAND_LONG ARM_DISARM param2 = 21196);
    # True on every tick in CRASHED, so a refused or lost disarm is asked again
    stop_motors: bool = False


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


@functools.cache
def _default_campaign():
    return load_campaign(DEFAULT_CAMPAIGN)


def default_mission() -> MissionParams:
    """The mission parameters of ``params/campaigns/sitl_eight.toml``."""
    return _default_campaign().mission


def default_failsafe() -> FailsafeParams:
    """The failsafe parameters of ``params/campaigns/sitl_eight.toml``."""
    return _default_campaign().failsafe


_MISSION_OVERRIDES = (
    "idle_speed_rad_s",
    "ground_z_m",
    "spinup_s",
    "climb_speed_mps",
    "land_speed_mps",
    "landed_height_m",
    "max_takeoff_offset_m",
)


@dataclass
class CoreOptions:
    """How the core flies. ``mission`` and ``failsafe`` are the campaign's sections as loaded
    (``campaign.mission``, ``campaign.failsafe``): every limit the core uses is read from them,
    so no field of the campaign can be left behind. Their defaults are the sitl_eight campaign's.

    The flat fields ``idle_speed_rad_s`` ... ``max_takeoff_offset_m`` and ``timeouts`` are
    optional overrides (None: keep): given, they replace the matching fields of ``mission`` /
    ``failsafe`` at construction (validated by the parameter rules)."""

    scheme: str = "nmpc-ff-cindi"
    coupling: str = "whole-body"
    mission: MissionParams = field(default_factory=default_mission)
    failsafe: FailsafeParams = field(default_factory=default_failsafe)
    idle_speed_rad_s: float | None = None
    ground_z_m: float | None = None  # base CoG height when resting on the landing gear (world z)
    spinup_s: float | None = None  # take-off: rotors ramp from idle to hover before the climb
    climb_speed_mps: float | None = None  # take-off: peak climb speed of the min-jerk climb
    land_speed_mps: float | None = None
    landed_height_m: float | None = None
    max_takeoff_offset_m: float | None = None
    timeouts: FailsafeTimeouts | None = None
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
    # the campaign's [fault_injection] (tests); None: none
    fault_injection: object = None

    def __post_init__(self) -> None:
        over = {k: getattr(self, k) for k in _MISSION_OVERRIDES if getattr(self, k) is not None}
        if over:
            self.mission = dataclasses.replace(self.mission, **over)
        if self.timeouts is not None:
            self.failsafe = dataclasses.replace(self.failsafe, **dataclasses.asdict(self.timeouts))


class _DeadlineWindow:
    """Ticks and deadline misses over the last ``window_s``: a ring of 16 time buckets with
    running sums (O(1) per record). The fraction is 0 until records span the whole window."""

    N = 16

    def __init__(self, window_s: float):
        self.width = window_s / self.N
        self.window_s = window_s
        self.reset()

    def reset(self) -> None:
        self.ticks = [0] * self.N
        self.misses = [0] * self.N
        self.n_ticks = self.n_misses = 0
        self.bucket: int | None = None
        self.t_first = math.nan

    def record(self, t_s: float, missed: bool) -> float:
        b = math.floor(t_s / self.width)
        if self.bucket is None or b < self.bucket:  # first record, or the clock went back
            self.reset()
            self.bucket = b
            self.t_first = t_s
        elif b > self.bucket:
            for k in range(self.bucket + 1, min(b, self.bucket + self.N) + 1):
                i = k % self.N
                self.n_ticks -= self.ticks[i]
                self.n_misses -= self.misses[i]
                self.ticks[i] = self.misses[i] = 0
            self.bucket = b
        i = b % self.N
        self.ticks[i] += 1
        self.n_ticks += 1
        if missed:
            self.misses[i] += 1
            self.n_misses += 1
        return self.fraction(t_s)

    def fraction(self, t_s: float) -> float:
        if self.bucket is None or not t_s - self.t_first >= self.window_s or self.n_ticks == 0:
            return 0.0
        return self.n_misses / self.n_ticks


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
            SchemeVariant(
                coupling=opt.coupling,
                schedule=PlanSchedule(
                    opt.nmpc_after_command, opt.nmpc_plan_delay_ticks, opt.nmpc_wait_for_plan
                ),
            ),
            **opt.nmpc_kwargs,
        )
        self._cos_crash = math.cos(math.radians(fs.crash_tilt_deg))
        self._cos_landed = math.cos(math.radians(m.landed_max_tilt_deg))
        self._deadlines = _DeadlineWindow(fs.deadline_window_s)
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
        self._solves_seen = 0
        self.last_nmpc_solve_s = math.nan  # the solver's wall time for the newest plan
        # per plan: compiled call wall, CPU (s), the newest NMPC_CALLS_KEPT
        self.nmpc_calls_s: collections.deque[tuple[float, float]] = collections.deque(maxlen=NMPC_CALLS_KEPT)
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
        self._nmpc_bad_since: float | None = None  # first of the NMPC plans failing in a row
        self._fallbacks = 0  # fallback plans not reported yet
        self._fallback_text = ""
        self._next_fallback_report_s = -math.inf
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
            health = Health(
                imu_age_s=t - self._t_imu,
                mocap_age_s=t - self._t_mocap,
                joints_age_s=t - self._t_joint,
                estimator_converged=h.estimator_converged if h is not None else False,
                estimator_diverged=h.estimator_diverged if h is not None else False,
                tracking_error_m=h.tracking_error_m if h is not None else 0.0,
                tilt_deg=self._tilt_deg,
                deadline_miss_fraction=self._miss_fraction,
                fc_armed=self._fc_armed,
                nmpc_failing_s=self._nmpc_failing_s(t),
            )
            self.health = health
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
        if bool(getattr(plan, "ok", False)):
            if self._nmpc_bad_since is not None:
                self._nmpc_bad_since = None
                self._report_fallbacks(t_s, force=True)
            return
        if self._nmpc_bad_since is None:
            self._nmpc_bad_since = t_s
        self._fallbacks += 1
        self._fallback_text = (
            f"{getattr(plan, 'fallback_used', None)} ({getattr(plan, 'status_str', getattr(plan, 'status', None))})"
        )
        self._report_fallbacks(t_s)

    def _nmpc_failing_s(self, t_s: float) -> float:
        return 0.0 if self._nmpc_bad_since is None else max(t_s - self._nmpc_bad_since, 0.0)

    def _report_fallbacks(self, t_s: float, force: bool = False) -> None:
        """NMPC fallbacks as one event a second at most (the first at once): a failing solver
        makes ~100 fallback plans a second, each a STATUSTEXT otherwise."""
        if not self._fallbacks or (t_s < self._next_fallback_report_s and not force):
            return
        n, self._fallbacks = self._fallbacks, 0
        more = f", {n} fallback plans since the last report" if n > 1 else ""
        ended = "; plans good again" if force else ""
        self.sm.report(t_s, Severity.WARNING, f"NMPC fallback: {self._fallback_text}{more}{ended}")
        self._next_fallback_report_s = t_s + 1.0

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
        """The buffered poses into the EKF; every result counted. The mocap age is measured from
        the arrival of the newest pose the estimator took (accepted, initialized, re-anchored,
        or pending: captured after the newest IMU sample, within the capture-time check)."""
        c = self.counters
        for m, ta in self._mocap:
            if m.occluded:
                c["mocap_occluded"] += 1
                continue
            res = self.ekf.update_mocap(m.t_capture_s, m.p_world_m, m.q_wxyz)
            c["mocap_" + res.value] += 1
            if res in _TAKEN and ta > self._t_mocap:
                self._t_mocap = ta
        self._mocap.clear()

    def _frame_time(self, s: FcSample) -> float | None:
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

    def absorb(self, s: FcSample) -> None:
        """A frame that arrived too late to be ticked on (a newer one is waiting): its IMU sample
        still goes into the estimator, its joints into the tracker; no control, no command.

        The scheme does not see it: its filters and tick clock skip the frame. Measured in process
        (0.6 m eight, commands one tick late, 20 % of the frames skipped at random), putting
        skipped frames through the scheme's filters made CINDI worse, 1.0 -> 3.8 cm EE RMSE: a
        skipped frame holds the last command one period longer, i.e. adds actuation delay, and
        the rotor-speed history counted in ticks (``filters.rotor_speed_delay_ticks``) then
        lengthens with it; on the frame clock it does not."""
        t = self._frame_time(s)
        if t is None:
            return
        if self.ekf.predict(t, s.gyro_body_rad_s, s.specific_force_body_mps2):
            self._t_imu = t
        if _finite(s.joint_angle_rad):
            self.joints.update(t, np.asarray(s.joint_angle_rad, dtype=float))
            self._t_joint = t
        if s.fc_armed is not None:
            self._fc_armed = bool(s.fc_armed)
        self.skipped_frames += 1

    def _idle_output(self, t: float) -> TickOutput:
        """No control this frame (a rejected frame time): nothing to send."""
        q, v = np.r_[np.zeros(3), 1.0, np.zeros(5)], np.zeros(8)
        if self.ekf.initialized:
            q, v, _, _ = self._estimate()
        p_e_ref, n_e_ref = self.mission.ee_reference_now(t)
        state = self.sm.state
        return TickOutput(
            t_s=t,
            state=state,
            rotor_speed_cmd_rad_s=np.zeros(4) if state is State.CRASHED else None,
            joint_cmd_rad=None,
            events=self._new_events(),
            q_est=q,
            v_est=v,
            p_e_ref_world_m=p_e_ref,
            n_e_ref_world=n_e_ref,
            nmpc_ok=False,
            nmpc_solved=False,
            f_ext_world_n=np.zeros(3),
            stop_motors=state is State.CRASHED,
        )

    def tick(self, s: FcSample) -> TickOutput:
        t = self._frame_time(s)
        if t is None:
            return self._idle_output(self._t_last_tick)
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
        if s.fc_armed is not None:
            self._fc_armed = bool(s.fc_armed)

        out = self.ekf.output() if self.ekf.initialized else None
        mi = self.options.mission
        landed = False
        q = v = None
        tracking = 0.0
        if out is not None:
            q, v, f_corr, gyro_corr = self._estimate(out)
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
        health = Health(
            imu_age_s=t - self._t_imu,
            mocap_age_s=t - self._t_mocap,
            joints_age_s=t - self._t_joint,
            estimator_converged=bool(out is not None and out.converged),
            estimator_diverged=bool(out is not None and not out.healthy) or self._estimator_fault(t),
            tracking_error_m=tracking,
            tilt_deg=self._tilt_deg,
            deadline_miss_fraction=self._miss_fraction,
            fc_armed=self._fc_armed,
            nmpc_failing_s=self._nmpc_failing_s(t),
        )
        self.health = health
        self.sm.update(
            t,
            health,
            takeoff_done=self.mission.vertical_done(t) and self.mission.phase is Phase.TAKEOFF,
            trajectory_done=self.mission.trajectory_done(t),
            landed=landed and self.mission.vertical_done(t) and self.mission.phase is Phase.LAND,
            spun_down=t - self._spindown_from >= mi.spindown_s,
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
            rotor_cmd = np.full(4, mi.idle_speed_rad_s)
            joint_cmd = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
        elif state is State.TOUCHDOWN:  # min-jerk in thrust from the last command down to idle
            a = min_jerk((t - self._spindown_from) / mi.spindown_s)
            w0 = mi.idle_speed_rad_s
            rotor_cmd = np.sqrt(np.maximum(self._spindown_w2 + a * (w0 * w0 - self._spindown_w2), 0.0))
            joint_cmd = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
        elif state is State.CRASHED:
            rotor_cmd = np.zeros(4)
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
                a = min_jerk((t - self._spinup_from) / mi.spinup_s)
                w0 = mi.idle_speed_rad_s
                rotor_cmd = np.sqrt(w0 * w0 + a * (self._w_hover**2 - w0 * w0))
                joint_cmd = np.clip(q[7:9], self.vehicle.arm.joint_min_rad, self.vehicle.arm.joint_max_rad)
            d = diag = cmd.diagnostics
            nmpc_ok, nmpc_solved = bool(d.nmpc_ok), bool(d.nmpc_solved)
            f_ext = d.wrench.force_world_n
            self._check_new_plan(t)
        if self.options.fault_injection is not None and rotor_cmd is not None:
            rotor_cmd = self._inject_faults(t, rotor_cmd)
        if rotor_cmd is not None and not (_finite(rotor_cmd) and (joint_cmd is None or _finite(joint_cmd))):
            self.dropped_commands += 1
            self.sm.report(t, Severity.ERROR, "non-finite command replaced by the hover command")
            rotor_cmd, joint_cmd = self._safe_command(q)
        if rotor_cmd is not None:
            self._last_cmd = rotor_cmd
        p_e_ref, n_e_ref = self.mission.ee_reference_now(t)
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
            nmpc_ok=nmpc_ok,
            nmpc_solved=nmpc_solved,
            f_ext_world_n=f_ext,
            diagnostics=diag,
            stop_motors=state is State.CRASHED,
        )
