"""The companion process: the transport-free :class:`~.core.CompanionCore` driven by the flight
controller's sensor stream over MAVLink, with mocap over Zenoh, operator commands from ground
stations, the flight log, systemd notification and the lockstep protocol of the SITL.

Per DSAM_SENSOR frame (500 Hz): [lockstep: wait for the announced mocap frame] -> newest mocap
pose into the core -> ``core.tick`` -> joint command, rotor command (both echoing the frame's
``sample_time_us``) [, lockstep: LS_ACK] in one datagram -> the NMPC solve the tick deferred
(``core.after_command``, every 5th tick; its plan is flown from the next tick on). The tick latency
(frame arrived, by the kernel's receive timestamp -> rotor command written) is measured and a
tick slower than ``failsafe.deadline_s`` counts as a miss, as does a frame skipped because a
newer one was already waiting.

State changes go out as STATUSTEXT (to the FC link and the ground station) and in the
heartbeat's ``custom_mode`` (DSAM_COMPANION_STATE); entering ARMED arms the flight controller,
entering DISARMED disarms it. In FC_FAILSAFE the companion stops commanding: the flight
controller's own command timeout takes over.

DSAM_CONTROLLER_STATUS goes to both links at ``telemetry.status_rate_hz`` (after the tick's
command): state, active failsafe causes, estimated end-effector error, the tick latency, the
last NMPC solve's wall time, the deadline misses so far.

Logs in ``log_dir``: ``flight.tlog`` (every MAVLink frame in and out, both links; open with
``mavlogdump.py --dialect dsam``) and ``structured/`` (numpy channels: the tick, the estimate,
the reference, the commands, timing; :func:`dsam_companion.io.log.read_structured_log`).
"""

from __future__ import annotations

import gc
import math
import select
import signal
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config.campaign import CampaignParams
from ..config.controller import load_controller
from ..config.estimation import load_estimation
from ..config.link import load_link
from ..config.mocap import load_mocap
from ..config.vehicle import load_vehicle
from ..io import lockstep
from ..io.log import Field, FlightLog
from ..io.mavlink import (
    LinkState,
    MavlinkLink,
    controller_status_msg,
    decode_sensor,
    dialect,
)
from ..io.mocap import MocapSubscriber
from ..reference import build_reference, trajectories
from ..sched import (
    check_cpu_latency_us,
    hold_cpu_wakeup_latency,
    isolate_thread,
    other_cpus,
    set_thread_policy,
    short_gil_switch,
)
from .core import CompanionCore, CoreOptions, FcSample
from .fc_clock import FcClockGuard, Verdict
from .notify import Notifier
from .statemachine import Command, Severity, State
from .stats import LatencyHistogram

STATE_CODE = {
    State.BOOT: dialect.DSAM_COMPANION_STATE_BOOT,
    State.SENSORS_ALIVE: dialect.DSAM_COMPANION_STATE_SENSORS_ALIVE,
    State.READY: dialect.DSAM_COMPANION_STATE_ESTIMATOR_CONVERGED,
    State.ARMED: dialect.DSAM_COMPANION_STATE_ARMED,
    State.TAKEOFF: dialect.DSAM_COMPANION_STATE_TAKEOFF,
    State.HOVER: dialect.DSAM_COMPANION_STATE_HOVER,
    State.TRAJECTORY: dialect.DSAM_COMPANION_STATE_TRAJECTORY,
    State.HOLD: dialect.DSAM_COMPANION_STATE_FAILSAFE,
    State.LAND: dialect.DSAM_COMPANION_STATE_LAND,
    State.DISARMED: dialect.DSAM_COMPANION_STATE_DISARMED,
    State.FC_FAILSAFE: dialect.DSAM_COMPANION_STATE_FAILSAFE,
    State.TOUCHDOWN: dialect.DSAM_COMPANION_STATE_TOUCHDOWN,
    State.CRASHED: dialect.DSAM_COMPANION_STATE_CRASHED,
}
CODE_STATE = {v: k for k, v in STATE_CODE.items() if k is not State.HOLD}

# DSAM_CONTROLLER_STATUS.failsafe_flags of the core's active causes (CompanionCore.active_causes)
CAUSE_FLAGS = {
    "mocap_lost": dialect.DSAM_FAILSAFE_FLAGS_MOCAP_LOST,
    "estimator_diverged": dialect.DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED,
    "tracking_error": dialect.DSAM_FAILSAFE_FLAGS_TRACKING_ERROR,
    "crash": dialect.DSAM_FAILSAFE_FLAGS_CRASH,
    "deadline_sustained": dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_SUSTAINED,
    "fc_link": dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST,
    "nmpc_failure": dialect.DSAM_FAILSAFE_FLAGS_NMPC_FAILURE,
}
FORCE_DISARM = 21196  # MAVLink: COMMAND_LONG ARM_DISARM param2 that forces a disarm in flight
FORCE_DISARM_PERIOD_S = 0.5  # crashed, the FC still armed: the forced disarm is asked again
REFUSAL_TEXT_PERIOD_S = 1.0  # at most one refusal STATUSTEXT per second (a summary of the others)
WATCH_AFTER_S = 0.004  # no sensor frame for this long: the failsafes are evaluated on the clock
LOCKSTEP_SILENCE_S = 2.0  # lockstep: wall time without a frame before the FC link counts as silent


class LoopCollector:
    """Python's cyclic garbage collector run by the control loop at the end of an iteration, when
    the tick's command is out, instead of automatically at whatever allocation crosses a
    threshold (that can be inside ``core.tick``, before the command). Measured in process, an
    8 s flight: 269 automatic young collections of ~0.15 ms (up to 1.2 ms), 24 of the middle
    generation of ~1.5 ms (up to 8 ms) and 3 full ones of 27-55 ms, each landing in whichever tick
    allocated the object that crossed the threshold.

    Between :meth:`start` and :meth:`stop`: the start-up heap is frozen out of the collector,
    automatic collection is off, and :meth:`step` collects the young generation once ``gen0`` objects are pending (Python's
    default threshold), the middle one after ``gen1`` young collections; the oldest generation
    (what survived two collections since the freeze) only while not flying. :meth:`stop`
    restores automatic collection."""

    def __init__(self, gen0: int = 700, gen1: int = 10, gen2: int = 10):
        self.gen0, self.gen1, self.gen2 = gen0, gen1, gen2
        self.collections = [0, 0, 0]
        self._was_enabled = True

    def start(self) -> None:
        gc.collect()
        gc.freeze()
        self._was_enabled = gc.isenabled()
        gc.disable()

    def stop(self) -> None:
        if self._was_enabled:
            gc.enable()

    def step(self, flying: bool) -> None:
        c0, c1, c2 = gc.get_count()
        if c2 >= self.gen2 and not flying:
            gen = 2
        elif c1 >= self.gen1:
            gen = 1
        elif c0 >= self.gen0:
            gen = 0
        else:
            return
        gc.collect(gen)
        self.collections[gen] += 1


# Operator commands as standard MAVLink COMMAND_LONGs (the companion never kills motors in flight)
MAV_CMD_TO_COMMAND = {
    dialect.MAV_CMD_NAV_TAKEOFF: Command.TAKEOFF,
    dialect.MAV_CMD_MISSION_START: Command.START,
    dialect.MAV_CMD_NAV_LAND: Command.LAND,
    dialect.MAV_CMD_DO_FLIGHTTERMINATION: Command.ABORT,  # abort = land now (documented)
}


def build_core(
    campaign: CampaignParams, nmpc_kwargs: dict | None = None, *, wait_for_plan: bool = True
) -> CompanionCore:
    vehicle = load_vehicle(campaign.vehicle)
    controller = load_controller(campaign.controller)
    estimation = load_estimation(campaign.estimation)
    fn = getattr(trajectories, campaign.trajectory.kind)
    traj = fn(**campaign.trajectory.args)
    table = build_reference(
        traj,
        vehicle,
        campaign.trajectory.duration_s,
        transition_width_m=controller.contact.transition_width_m,
        arm_model_gains=(controller.arm_model.kp_arm_per_s2, controller.arm_model.kd_arm_per_s),
    )
    options = CoreOptions(
        scheme=campaign.scheme,
        coupling=campaign.coupling,
        mission=campaign.mission,  # the sections as loaded: no limit can be left behind
        failsafe=campaign.failsafe,
        nmpc_plan_delay_ticks=campaign.schedule.nmpc_plan_delay_ticks,
        nmpc_wait_for_plan=wait_for_plan,
        nmpc_kwargs=dict(nmpc_kwargs or {}),
        fault_injection=campaign.fault_injection if campaign.fault_injection.any else None,
    )
    return CompanionCore(vehicle, controller, estimation, table, options)


@dataclass
class TickTiming:
    """Tick latency (frame arrived -> rotor command written) and deadline misses; a frame that
    was skipped because a newer one was already waiting counts as a miss too. Fixed-size: the
    latencies and the NMPC call times go into histograms (:class:`~.stats.LatencyHistogram`),
    so a service left running all day keeps the same memory."""

    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    misses: int = 0
    skipped: int = 0
    frames_before_loop: int = 0  # real time: queued while the process started (not misses)
    # in flight: the control thread's CPU time and the frames it handled (ticked or skipped)
    flight_cpu_s: float = 0.0
    flight_frames: int = 0
    nmpc_wall: LatencyHistogram = field(default_factory=LatencyHistogram)
    nmpc_cpu: LatencyHistogram = field(default_factory=LatencyHistogram)

    def add(self, dt_s: float, deadline_s: float) -> bool:
        """Count one tick; True if it missed its deadline."""
        self.latency.add(dt_s)
        missed = dt_s > deadline_s
        if missed:
            self.misses += 1
        return missed

    def add_nmpc_call(self, wall_s: float, cpu_s: float) -> None:
        if math.isfinite(wall_s) and math.isfinite(cpu_s):
            self.nmpc_wall.add(wall_s)
            self.nmpc_cpu.add(cpu_s)

    def summary(self, deadlines: bool = True) -> dict[str, float]:
        """``deadlines=False`` (lockstep: simulated time, no wall-clock deadline): the latency
        figures without the miss counts."""
        h = self.latency
        if h.count == 0:
            return {"ticks": 0}
        out = {
            "ticks": int(h.count),
            "latency_median_ms": h.quantile(0.5) * 1e3,
            "latency_p99_ms": h.quantile(0.99) * 1e3,
            "latency_max_ms": h.max_s * 1e3,
        }
        if deadlines:
            out["deadline_misses"] = int(self.misses)
            out["deadline_miss_fraction"] = float(self.misses / (h.count + self.skipped))
        out["skipped_frames"] = int(self.skipped)
        out["frames_before_loop"] = int(self.frames_before_loop)
        return {**out, **self._cpu_summary()}

    def _cpu_summary(self) -> dict[str, float]:
        """Where the CPU goes: the control thread's CPU time per frame in flight (against the
        2 ms period), the NMPC's compiled call, wall and CPU (more wall than CPU: its thread
        waited for a processor)."""
        out = {}
        if self.flight_frames:
            out["control_cpu_per_frame_ms"] = self.flight_cpu_s / self.flight_frames * 1e3
        if self.nmpc_wall.count:
            out["nmpc_call_wall_median_ms"] = self.nmpc_wall.quantile(0.5) * 1e3
            out["nmpc_call_wall_p99_ms"] = self.nmpc_wall.quantile(0.99) * 1e3
            out["nmpc_call_cpu_median_ms"] = self.nmpc_cpu.quantile(0.5) * 1e3
        return out


def _num(x) -> float:
    return math.nan if x is None else float(x)


def _vec3(x) -> np.ndarray:
    return np.full(3, math.nan) if x is None else np.asarray(x, dtype=float)


class Companion:
    """One companion process (see the module doc). ``run()`` returns when the vehicle has
    landed and disarmed after flying (``exit_when_disarmed``), on SIGINT/SIGTERM, after
    ``max_duration_s`` of wall time, or when the FC link has been silent for ``idle_exit_s``."""

    def __init__(
        self,
        campaign: CampaignParams,
        log_dir: str | Path,
        *,
        lockstep_mode: bool = False,
        rt_priority: int = 0,
        cpu: int | None = None,
        cpu_latency_us: int | None = None,
        notifier: Notifier | None = None,
        log_root: str | Path | None = None,
    ):
        self.campaign = campaign
        self.lockstep = lockstep_mode
        self.rt_priority = rt_priority
        self.cpu = cpu
        # held while run() runs (sched.CpuWakeupLatency); refused here, not mid-start
        self.cpu_latency_us = None if cpu_latency_us is None else check_cpu_latency_us(cpu_latency_us)
        self.notifier = notifier or Notifier()
        lg = campaign.logging
        self._log_problem: str | None = None  # set by the log's writer threads, reported by the loop
        self._log_problem_reported = False
        self._persist_reported: set = set()  # links whose signing-timestamp write failure was reported
        # ``log_root`` (the service): log_dir is the first run directory under it, and every arming
        # starts a new one (one directory per flight; the oldest pruned to logging.max_total_mb)
        self.log_root = None if log_root is None else Path(log_root)
        self.log = self._open_log(Path(log_dir))
        # pinned: the control thread alone on its CPU, the NMPC's worker thread on the others
        # in real time the tick never waits for the NMPC's worker (lockstep: deterministic)
        self.core = build_core(
            campaign,
            {"worker_cpus": other_cpus({cpu})} if cpu is not None else None,
            wait_for_plan=lockstep_mode,
        )
        if lockstep_mode:
            # simulated time: the NMPC's wall-clock deadline means nothing (and would make the
            # run depend on the machine's load); in real time it stays one NMPC period
            self.core.scheme.nmpc.deadline_s = math.inf
        self.fc = MavlinkLink(load_link(campaign.fc_link), tlog=self.log.tlog)
        self.gcs = (
            MavlinkLink(load_link(campaign.gcs_link), tlog=self.log.tlog) if campaign.gcs_link else None
        )
        # the receiver's arrival clock (its staleness and capture-time checks): the wall clock in
        # real time; in lockstep the FC's (simulated) clock, which may run faster or slower
        self.mocap = MocapSubscriber(
            load_mocap(campaign.mocap), clock=(lambda: self._t_fc) if lockstep_mode else time.monotonic
        )
        fs = campaign.failsafe
        self.fc_clock = FcClockGuard(frame_period_s=fs.deadline_s)
        self.timing = TickTiming()
        self.tick_errors = 0
        self._last_frame_mono: float | None = None  # when the last accepted sensor frame was read
        self._last_out = None  # the last tick's commands (a lockstep re-sent frame gets them again)
        self._next_force_disarm_t = math.inf  # crashed: when the forced disarm is asked again
        self._refusals = 0  # operator commands refused since the last refusal STATUSTEXT
        self._refusal_text = ""
        self._next_refusal_text_s = -math.inf
        self._error_text_next_s = -math.inf
        self._idle_log_period_s = 1.0 / lg.idle_tick_rate_hz
        self._next_idle_log_t = -math.inf
        self._announced_mocap = -1
        self.mocap_wait_timeouts = 0
        self._state = State.BOOT
        self._stop = False
        self._flew = False
        self._t_fc = 0.0
        self._open_channels()
        self.event_texts: deque[tuple[float, int, str]] = deque(maxlen=1024)  # the newest (all: tlog)
        rate = campaign.telemetry.status_rate_hz
        self._status_period_s = 1.0 / rate if rate > 0 else None
        self._next_status_t = -math.inf
        self._dropped_reported = 0
        self._set_heartbeat(State.BOOT)

    def _open_log(self, run_dir: Path) -> FlightLog:
        lg = self.campaign.logging
        self._log_problem, self._log_problem_reported = None, False
        return FlightLog(
            run_dir,
            max_bytes=int(lg.max_run_mb * 1e6) if lg.max_run_mb > 0 else None,
            on_error=self._on_log_error,
        )

    def _open_channels(self) -> None:
        self._ch_tick = self.log.channel(
            "tick",
            [
                Field("t_fc_s", "s"),
                Field("state", "enum DSAM_COMPANION_STATE"),
                Field("latency_s", "s, frame arrived -> rotor command written"),
                Field("queued_s", "s, frame arrived -> the loop read it (busy before)"),
                Field("core_tick_s", "s, core.tick: estimator, state machine, mission, scheme"),
                Field("after_command_s", "s, after the command: the deferred NMPC solve"),
                Field("p_b_est_world_m", "m", (3,)),
                Field("q_IB_est_wxyz", "", (4,)),
                Field("eta_est_rad", "rad", (2,)),
                Field("v_b_est_world_mps", "m/s", (3,)),
                Field("p_e_ref_world_m", "m", (3,)),
                Field("n_e_ref_world", "", (3,)),
                Field("rotor_cmd_rad_s", "rad/s", (4,)),
                Field("joint_cmd_rad", "rad", (2,)),
                Field("nmpc_ok", "bool"),
                Field("nmpc_solved", "bool, an NMPC tick (its solve runs after the command)"),
                Field("f_ext_est_world_n", "N", (3,)),
                Field("thrust_cmd_n", "N, body-z thrust asked of the allocation (NaN: none)"),
                Field("torque_cmd_body_nm", "N m, body torque asked of the allocation", (3,)),
                Field("specific_force_body_mps2", "m/s^2, as received", (3,)),
                Field("rotor_speed_rad_s", "rad/s, telemetry as received", (4,)),
            ],
        )
        self._ch_event = self.log.channel("events", [Field("t_fc_s", "s"), Field("severity", "MAV_SEVERITY")])

    def _new_flight_log(self) -> None:
        """Arming under a log root: the run so far is closed and the flight gets a directory of
        its own (old runs pruned to ``logging.max_total_mb``). Done on the ground, where opening
        files may take a few milliseconds."""
        from ..io.log import new_run_dir, prune_log_root

        old = self.log
        run_dir = new_run_dir(self.log_root)
        self.log = self._open_log(run_dir)
        for link in (self.fc, self.gcs):
            if link is not None:
                link.tlog = self.log.tlog
        self._open_channels()
        try:
            old.close()
        except Exception:  # noqa: BLE001 - the old log's trouble must not stop the new flight
            pass
        total_mb = self.campaign.logging.max_total_mb
        if total_mb > 0:
            prune_log_root(self.log_root, int(total_mb * 1e6), keep=run_dir)

    # -- helpers ----------------------------------------------------------------------------------
    def _on_log_error(self, reason: str) -> None:
        """The flight log stopped (disk full, size limit): called once, from whichever thread
        noticed; the loop reports it (STATUSTEXT) and flies on."""
        self._log_problem = reason

    def _set_heartbeat(self, state: State) -> None:
        flying = state in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD, State.LAND, State.TOUCHDOWN)
        armed = flying or state is State.ARMED
        base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        )
        # STANDBY from the start: the process is up and ticks every frame (the SITL's lockstep
        # handshake waits for a heartbeat that is no longer MAV_STATE_BOOT)
        if state is State.CRASHED:
            status = dialect.MAV_STATE_EMERGENCY
        elif state in (State.HOLD, State.FC_FAILSAFE):
            status = dialect.MAV_STATE_CRITICAL
        elif armed:
            status = dialect.MAV_STATE_ACTIVE
        else:
            status = dialect.MAV_STATE_STANDBY
        for link in (self.fc, self.gcs):
            if link is not None:
                link.set_heartbeat_status(base, STATE_CODE[state], status)

    def _statustext(self, text: str, severity: int, *, gcs_only: bool = False) -> None:
        """An event to the logs and as STATUSTEXT to both links (``gcs_only``: the operator's
        business, e.g. a refused command, stays off the flight controller's UART)."""
        self.event_texts.append((self._t_fc, int(severity), text))
        self._ch_event.write(t_fc_s=self._t_fc, severity=float(severity))
        for link in (self.gcs,) if gcs_only else (self.fc, self.gcs):
            if link is not None:
                link.send_statustext(text[:200], severity)

    def _status(self, out, latency_s: float) -> None:
        """DSAM_CONTROLLER_STATUS at ``telemetry.status_rate_hz`` (FC clock), to both links.
        ``out`` is the tick's output, None when the failsafes ran on the clock (no frame)."""
        if self._status_period_s is None or self._t_fc < self._next_status_t:
            return
        self._next_status_t = self._t_fc + self._status_period_s
        flags = 0
        for cause in self.core.active_causes():
            flags |= CAUSE_FLAGS.get(cause, 0)
        if self.fc.state is LinkState.LOST:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST
        if self.fc_clock.counters.resets:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_FC_CLOCK_RESET
        if out is not None and out.diagnostics is not None and not out.nmpc_ok:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_NMPC_FAILURE
        if not self.lockstep and latency_s > self.campaign.failsafe.deadline_s:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_OVERRUN  # no wall-clock deadline in lockstep
        if self.core.dropped_commands > self._dropped_reported:
            self._dropped_reported = self.core.dropped_commands
            flags |= dialect.DSAM_FAILSAFE_FLAGS_NONFINITE_COMMAND
        ee_err = math.nan
        if out is not None and self.core.sm.flying and self.core.ekf.initialized:
            p_e, _ = self.core.model.ee_pose(out.q_est)
            ee_err = float(np.linalg.norm(np.asarray(p_e) - out.p_e_ref_world_m))
        msg = controller_status_msg(
            int(self._t_fc * 1e3),
            STATE_CODE[self.core.sm.state],
            flags,
            ee_err,
            latency_s * 1e3,
            self.core.last_nmpc_solve_s * 1e3,
            0 if self.lockstep else self.timing.misses,
        )
        for link in (self.fc, self.gcs):
            if link is not None:
                link.send(msg)

    def request_stop(self, *_args) -> None:
        self._stop = True

    # -- inputs -----------------------------------------------------------------------------------
    def _poll_mocap(self, t_fc_s: float) -> None:
        """Every pose the receiver accepted since the last tick goes to the core, with its arrival
        on the FC clock (read within one frame period of its arrival); the core ages mocap from
        the arrival and refuses capture times that do not fit it."""
        for r in self.mocap.take_new():
            if self.campaign.clock.mocap_capture_clock == "arrival":
                r = replace(r, t_capture_s=t_fc_s - self.campaign.clock.mocap_latency_s)
            self.core.on_mocap(r, t_fc_s)

    def _wait_for_mocap(self) -> None:
        """Lockstep: block (bounded, 1 s) until the announced mocap frame has arrived."""
        if self._announced_mocap < 0:
            return
        deadline = time.monotonic() + 1.0
        while self.mocap.newest_frame_number < self._announced_mocap:
            if time.monotonic() > deadline:
                self.mocap_wait_timeouts += 1
                return
            time.sleep(0.0002)

    def _handle_gcs(self, msgs) -> None:
        """Operator commands (the link returns only frames of allowlisted ground stations). Each
        is acknowledged; accepted ones are reported at once, refusals at most once per
        ``REFUSAL_TEXT_PERIOD_S`` (a summary with the newest reason): a flood of refused
        commands costs one STATUSTEXT a second, on the ground-station link only."""
        for m in msgs:
            if m.get_msgId() != dialect.MAVLINK_MSG_ID_COMMAND_LONG:
                continue
            if m.target_system not in (0, self.gcs.params.identity.system_id):
                continue
            cmd = None
            if m.command == dialect.MAV_CMD_COMPONENT_ARM_DISARM:
                cmd = Command.ARM if m.param1 >= 0.5 else Command.DISARM
            else:
                cmd = MAV_CMD_TO_COMMAND.get(m.command)
            if cmd is None:
                self._ack(m, dialect.MAV_RESULT_UNSUPPORTED)
                self._refused(f"command {m.command} not supported")
                continue
            ok, why = self.core.command(self._t_fc, cmd)
            self._ack(m, dialect.MAV_RESULT_ACCEPTED if ok else dialect.MAV_RESULT_DENIED)
            if ok:
                self._statustext("accepted: " + why, Severity.INFO, gcs_only=True)
            else:
                self._refused(why)
            self._after_state_change()
        self._flush_refusals()

    def _refused(self, why: str) -> None:
        self._refusals += 1
        self._refusal_text = why

    def _flush_refusals(self) -> None:
        now = time.monotonic()
        if not self._refusals or now < self._next_refusal_text_s:
            return
        n, self._refusals = self._refusals, 0
        more = f" ({n} commands refused in the last {REFUSAL_TEXT_PERIOD_S:g} s)" if n > 1 else ""
        self._statustext("refused: " + self._refusal_text + more, Severity.WARNING, gcs_only=True)
        self._next_refusal_text_s = now + REFUSAL_TEXT_PERIOD_S

    def _ack(self, m, result: int) -> None:
        self.gcs.send_command_ack(
            m.command, result, target_system=m.get_srcSystem(), target_component=m.get_srcComponent()
        )

    def _after_state_change(self) -> None:
        new = self.core.sm.state
        if new is self._state:
            return
        old, self._state = self._state, new
        self._set_heartbeat(new)
        for link in (self.fc, self.gcs):  # a state change is announced at once, not at the next 1 Hz beat
            if link is not None:
                link.send_heartbeat()
        if new is State.ARMED:
            if self.log_root is not None:
                self._new_flight_log()
            self.fc.send_arm(True)
        if new is State.CRASHED:
            self._force_disarm(self._t_fc)
        elif new is State.DISARMED and old is not State.BOOT:
            self.fc.send_arm(False)
        if new in (State.TAKEOFF, State.HOVER, State.TRAJECTORY):
            self._flew = True

    def _force_disarm(self, t_s: float) -> None:
        """Crashed: the motors are stopped by the tick's zero command, and the FC is told to
        disarm even though it may think the vehicle flies (MAVLink's force value); asked again
        every ``FORCE_DISARM_PERIOD_S`` while the FC's frames say it is armed."""
        self.fc.send_command_long(dialect.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, float(FORCE_DISARM)])
        self._next_force_disarm_t = t_s + FORCE_DISARM_PERIOD_S

    def _drain_backlog(self) -> None:
        """Real time: the sensor frames the flight controller sent while this process started
        (loading, compiling) feed the estimator but are not deadline misses: the loop was not
        running yet. Counted as ``frames_before_loop``. (Lockstep never drains: every frame
        must be answered.)"""
        while select.select([self.fc.transport.fileno()], [], [], 0.0)[0]:
            msgs = self.fc.poll(service=False)
            if not msgs:
                break
            for m in msgs:
                if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                    self._absorb(m, time.monotonic(), missed=False)
                    self.timing.frames_before_loop += 1

    # -- the tick ---------------------------------------------------------------------------------
    def _sample(self, s, t_s: float) -> FcSample:
        return FcSample(
            t_s,
            s.gyro_body_rad_s,
            s.specific_force_body_m_s2,
            s.rotor_speed_rad_s,
            s.joint_angle_rad,
            fc_armed=bool(s.status_flags & dialect.DSAM_SENSOR_FLAGS_ARMED),
        )

    def _clock_verdict(self, s, t_read: float) -> tuple[Verdict, float]:
        """The FC clock guard's verdict on a frame (see :mod:`.fc_clock`) and its core time (s).
        A reset (the FC rebooted) is a link fault for the core: in flight the FC's own failsafe
        takes over, on the ground the estimator starts again."""
        verdict, t_us = self.fc_clock.check(s.sample_time_us, t_read)
        t = t_us * 1e-6
        if verdict is Verdict.RESET:
            why = "flight controller clock reset (reboot?): handled as a link fault"
            self._t_fc = t
            self.core.fc_link_fault(t, why)
        if verdict in (Verdict.TICK, Verdict.RESET):
            self._last_frame_mono = t_read
        return verdict, t

    def _absorb(self, msg, t_read: float, missed: bool = True) -> None:
        """A frame not ticked on (a newer one waits, or the loop has not started): into the
        estimator only. Like a tick, nothing it carries can raise out of the loop."""
        try:
            s = decode_sensor(msg)
            verdict, t = self._clock_verdict(s, t_read)
            if verdict not in (Verdict.TICK, Verdict.RESET):
                return
            if missed:
                self.timing.misses += 1  # a frame we could not answer in time
                self.timing.skipped += 1
            self.core.absorb(self._sample(s, t))
        except Exception as exc:  # noqa: BLE001 - the loop must survive any frame
            self._tick_failed(exc)

    def _on_sensor(self, msg, t_recv: float, t_read: float) -> None:
        """One sensor frame. Nothing it carries can raise out of here: a tick that fails is
        counted and reported (one STATUSTEXT a second at most) and sends no command, so the
        flight controller holds the last one until its command timeout takes over."""
        s = decode_sensor(msg)
        verdict, t = self._clock_verdict(s, t_read)
        if verdict is Verdict.REJECT or verdict is Verdict.REPEAT:
            if self.lockstep:  # answered again (a re-sent frame) or refused, never left hanging
                with self.fc.batched():
                    if verdict is Verdict.REPEAT and self._last_out is not None:
                        self._send_commands(self._last_out, s.sample_time_us)
                    self.fc.send(lockstep.ack_message(s.sample_time_us))
            return
        self._t_fc = t
        try:
            self._tick(s, t, t_recv, t_read)
        except Exception as exc:  # noqa: BLE001 - the loop must survive any frame
            if self.lockstep:
                self.fc.send(lockstep.ack_message(s.sample_time_us))
            self._tick_failed(exc)

    def _tick_failed(self, exc: Exception) -> None:
        """Count a failed tick; report it, once a second at most."""
        self.tick_errors += 1
        now = time.monotonic()
        if now >= self._error_text_next_s:
            self._error_text_next_s = now + 1.0
            self._statustext(
                f"control tick failed ({self.tick_errors} so far): {type(exc).__name__}: {exc}",
                Severity.ERROR,
            )

    def _send_commands(self, out, sample_time_us: int) -> None:
        if out.rotor_speed_cmd_rad_s is not None:
            self.fc.send_rotor_speeds(out.rotor_speed_cmd_rad_s, sample_time_us)
        if out.joint_cmd_rad is not None:
            self.fc.send_joint_positions(out.joint_cmd_rad, sample_time_us)

    def _tick(self, s, t: float, t_recv: float, t_read: float) -> None:
        if self.lockstep:
            self._wait_for_mocap()
        self._poll_mocap(t)
        t_tick = time.monotonic()
        out = self.core.tick(self._sample(s, t))
        t_ticked = time.monotonic()
        # one datagram: rotor and joint commands [, arm/disarm on a state change] [, the
        # lockstep ack: the SITL steps while we solve the NMPC -- it has all it needs]
        with self.fc.batched():
            self._send_commands(out, s.sample_time_us)
            self._last_out = out
            self._after_state_change()
            if out.stop_motors and s.status_flags & dialect.DSAM_SENSOR_FLAGS_ARMED and t >= self._next_force_disarm_t:
                # crashed and the FC still armed: the forced disarm is asked again (it may be lost)
                self._force_disarm(t)
            if self.lockstep:
                self.fc.send(lockstep.ack_message(s.sample_time_us))
        t_sent = time.monotonic()
        latency = t_sent - t_recv
        missed = self.timing.add(latency, self.campaign.failsafe.deadline_s)
        if not self.lockstep:  # simulated time has no wall-clock deadline
            self.core.record_deadline(t, missed)
        self.core.after_command()  # the deferred NMPC solve, once the commands are out
        t_after = time.monotonic()
        self._collect_nmpc_calls()
        for ev in out.events:
            self._statustext(ev.text, int(ev.severity))
        self._after_state_change()
        self._status(out, latency)
        if out.state in (State.BOOT, State.SENSORS_ALIVE, State.READY, State.DISARMED):
            if t < self._next_idle_log_t:  # on the ground, not armed: the tick log at a lower rate
                return
            self._next_idle_log_t = t + self._idle_log_period_s
        self._ch_tick.write(
            t_fc_s=t,
            state=float(STATE_CODE[out.state]),
            latency_s=latency,
            queued_s=max(t_read - t_recv, 0.0),
            core_tick_s=t_ticked - t_tick,
            after_command_s=t_after - t_sent,
            p_b_est_world_m=out.q_est[0:3],
            q_IB_est_wxyz=out.q_est[3:7],
            eta_est_rad=out.q_est[7:9],
            v_b_est_world_mps=out.v_est[0:3],
            p_e_ref_world_m=out.p_e_ref_world_m,
            n_e_ref_world=out.n_e_ref_world,
            rotor_cmd_rad_s=out.rotor_speed_cmd_rad_s
            if out.rotor_speed_cmd_rad_s is not None
            else np.zeros(4),
            joint_cmd_rad=out.joint_cmd_rad if out.joint_cmd_rad is not None else np.zeros(2),
            nmpc_ok=float(out.nmpc_ok),
            nmpc_solved=float(out.nmpc_solved),
            f_ext_est_world_n=out.f_ext_world_n,
            thrust_cmd_n=_num(getattr(out.diagnostics, "thrust_cmd_n", None)),
            torque_cmd_body_nm=_vec3(getattr(out.diagnostics, "torque_cmd_body_nm", None)),
            specific_force_body_mps2=s.specific_force_body_m_s2,
            rotor_speed_rad_s=s.rotor_speed_rad_s,
        )

    def _collect_nmpc_calls(self) -> None:
        """Move the core's new NMPC call times (wall, CPU; it only appends) into the histograms."""
        calls = self.core.nmpc_calls_s
        while calls:
            self.timing.add_nmpc_call(*calls.popleft())

    def _watch(self, now: float) -> None:
        """No sensor frame for ``WATCH_AFTER_S``: the failsafes run on the clock (the FC clock
        estimated from the last frame and the monotonic time since), so a dead link is noticed
        and reported whether or not anything arrives."""
        if self._last_frame_mono is None or now - self._last_frame_mono < WATCH_AFTER_S:
            return
        silent_s = now - self._last_frame_mono
        if self.lockstep:  # simulated time stands still while the SITL waits (a re-send, a slow
            # mocap put): only a SITL silent for LOCKSTEP_SILENCE_S of wall time is gone
            silent_s = max(silent_s - LOCKSTEP_SILENCE_S, 0.0)
            if silent_s == 0.0:
                return
        t_est = self._t_fc + silent_s
        try:
            events = self.core.watch(t_est)
        except Exception as exc:  # noqa: BLE001 - never out of the loop
            self.tick_errors += 1
            events = []
            self._statustext(f"failsafe check failed: {type(exc).__name__}: {exc}", Severity.ERROR)
        t_prev, self._t_fc = self._t_fc, t_est
        for ev in events:
            self._statustext(ev.text, int(ev.severity))
        self._after_state_change()
        self._status(None, math.nan)
        self._t_fc = t_prev  # the frames' clock stays the frames'

    def _report_log_problem(self) -> None:
        if self._log_problem is not None and not self._log_problem_reported:
            self._log_problem_reported = True
            self._statustext(f"flight log stopped: {self._log_problem}; flying on", Severity.ERROR)
        for link in (self.fc, self.gcs):
            if link is not None and link.signing_persist_errors and link not in self._persist_reported:
                self._persist_reported.add(link)
                self._statustext(
                    f"{link.params.name}: cannot save the signing timestamps to "
                    f"{link.params.timestamp_path()}: a restart could accept replayed frames",
                    Severity.ERROR,
                )

    def run(
        self,
        *,
        max_duration_s: float = math.inf,
        exit_when_disarmed: bool = True,
        idle_exit_s: float = math.inf,
    ) -> int:
        # Python's real-time hygiene for the control loop: the start-up heap (casadi, numpy, the
        # model, the reference table) is frozen out of the cyclic garbage collector, which runs
        # only at the end of a loop iteration (LoopCollector); and another Python thread (the
        # log flusher; the Zenoh subscriber and the NMPC worker run no Python) holding the GIL
        # must hand it over after sched.GIL_SWITCH_INTERVAL_S instead of Python's default 5 ms.
        collector = LoopCollector()
        collector.start()
        short_gil_switch()
        problems = [] if self.cpu is None else isolate_thread({self.cpu})
        latency, more = hold_cpu_wakeup_latency(self.cpu_latency_us)
        for problem in problems + more + set_thread_policy(self.rt_priority, None):
            self._statustext(problem, Severity.WARNING)
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                signal.signal(sig, self.request_stop)
            except ValueError:  # not the main thread (tests)
                pass
        self._set_heartbeat(State.BOOT)
        self.notifier.ready("companion up, waiting for sensors")
        t_start = time.monotonic()
        t_last_fc = time.monotonic()
        fds = [self.fc.transport.fileno()] + ([self.gcs.transport.fileno()] if self.gcs else [])
        code = 0
        try:
            if not self.lockstep:
                self._drain_backlog()
            while not self._stop:
                now = time.monotonic()
                if now - t_start > max_duration_s:
                    break
                if now - t_last_fc > idle_exit_s:
                    self._statustext("flight controller link silent: exiting", Severity.ERROR)
                    code = 3
                    break
                try:
                    select.select(fds, [], [], 0.005)
                except InterruptedError:
                    continue
                t_read = time.monotonic()
                cpu0 = time.thread_time()
                msgs = self.fc.poll(service=False)  # heartbeat/TIMESYNC after the command
                # latency counts from the frame's arrival (the kernel's receive timestamp of the
                # batch's first datagram): time spent queued while we were busy is counted
                t_rx = self.fc.rx_time_monotonic_s
                t_recv = t_read if t_rx is None else min(t_rx, t_read)
                if msgs:
                    t_last_fc = t_read
                # In real time a late companion ticks only on the newest frame of a batch (the
                # older ones still feed the estimator): commands never queue up behind a backlog.
                # In lockstep every frame is ticked and acknowledged.
                sensors = [
                    i for i, m in enumerate(msgs) if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR
                ]
                newest = sensors[-1] if sensors else -1
                for i, m in enumerate(msgs):
                    mid = m.get_msgId()
                    if mid == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                        if self.lockstep or i == newest:
                            self._on_sensor(m, t_recv, t_read)
                        else:
                            self._absorb(m, t_read)
                    elif mid == dialect.MAVLINK_MSG_ID_NAMED_VALUE_INT:
                        p = lockstep.parse(m)
                        if p is not None and p[0] == "mocap":
                            self._announced_mocap = p[1]
                self.fc.service()
                if not sensors:
                    self._watch(time.monotonic())
                if self.gcs is not None:
                    try:
                        self._handle_gcs(self.gcs.poll())
                    except Exception as exc:  # noqa: BLE001 - a ground station never ends the loop
                        self.tick_errors += 1
                        self._statustext(f"ground-station input failed: {exc}", Severity.ERROR)
                self._report_log_problem()
                self.notifier.watchdog()
                flying = self.core.sm.flying
                collector.step(flying)
                if flying and sensors:
                    self.timing.flight_cpu_s += time.thread_time() - cpu0
                    self.timing.flight_frames += len(sensors)
                if exit_when_disarmed and self._flew and self.core.sm.state is State.DISARMED:
                    break
        finally:
            collector.stop()
            if latency is not None:
                latency.close()
            self.notifier.stopping()
            self.close()
        return code

    def close(self) -> None:
        for closer in (
            self.mocap.close,
            self.fc.close,
            *([self.gcs.close] if self.gcs else []),
            self.log.close,
        ):
            try:
                closer()
            except Exception:  # noqa: BLE001 - closing must never lose the log
                pass
