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

import math
import select
import signal
import time
from dataclasses import replace
from pathlib import Path

from ..config.campaign import CampaignParams
from ..config.link import load_link
from ..config.mocap import load_mocap
from ..io import lockstep
from ..io.log import FlightLog
from ..io.mavlink import LinkState, MavlinkLink, decode_sensor, dialect
from ..io.mocap import MocapSubscriber
from ..sched import (
    check_cpu_latency_us,
    hold_cpu_wakeup_latency,
    isolate_thread,
    other_cpus,
    set_thread_policy,
    short_gil_switch,
)
from .build import build_core
from .fc_clock import FcClockGuard, Verdict
from .gcs import MAV_CMD_TO_COMMAND
from .notify import Notifier
from .operator_input import REFUSAL_TEXT_PERIOD_S, OperatorInput
from .realtime import LoopCollector, TickTiming
from .statemachine import Severity, State
from .telemetry import CAUSE_FLAGS, CODE_STATE, STATE_CODE, Telemetry
from .ticklog import open_channels, write_tick

__all__ = [
    "CAUSE_FLAGS",
    "CODE_STATE",
    "MAV_CMD_TO_COMMAND",
    "REFUSAL_TEXT_PERIOD_S",
    "STATE_CODE",
    "Companion",
    "LoopCollector",
    "TickTiming",
    "build_core",
]

FORCE_DISARM = 21196  # MAVLink: COMMAND_LONG ARM_DISARM param2 that forces a disarm in flight
FORCE_DISARM_PERIOD_S = 0.5  # crashed, the FC still armed: the forced disarm is asked again
WATCH_AFTER_S = 0.004  # no sensor frame for this long: the failsafes are evaluated on the clock
LOCKSTEP_SILENCE_S = 2.0  # lockstep: wall time without a frame before the FC link counts as silent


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
        self._connect(campaign, lockstep_mode)
        fs = campaign.failsafe
        self.fc_clock = FcClockGuard(frame_period_s=fs.deadline_s)
        self._clock_reset = False  # a reset in hand (until ready or disarmed): FC_CLOCK_RESET flag
        self.timing = TickTiming()
        self.tick_errors = 0
        self._last_frame_mono: float | None = None  # when the last accepted sensor frame was read
        self._last_out = None  # the last tick's commands (a lockstep re-sent frame gets them again)
        self._next_force_disarm_t = math.inf  # crashed: when the forced disarm is asked again
        self._error_text_next_s = -math.inf
        self._idle_log_period_s = 1.0 / lg.idle_tick_rate_hz
        self._next_idle_log_t = -math.inf
        self._announced_mocap = -1
        self.mocap_wait_timeouts = 0
        self._state = State.BOOT
        self._stop = False
        self._flew = False
        self._t_fc = 0.0
        self.live = None  # a runtime.live.LiveView (``fly --live``): offered every tick's output
        self._live_causes: tuple[str, ...] = ()  # the failsafe causes at the last status
        self._open_channels()
        self._set_heartbeat(State.BOOT)

    def _connect(self, campaign: CampaignParams, lockstep_mode: bool) -> None:
        """The FC and ground-station links, the mocap receiver, and what goes out on them and
        comes in from the operator."""
        self.fc = MavlinkLink(load_link(campaign.fc_link), tlog=self.log.tlog)
        self.gcs = (
            MavlinkLink(load_link(campaign.gcs_link), tlog=self.log.tlog) if campaign.gcs_link else None
        )
        # the receiver's arrival clock (its staleness and capture-time checks): the wall clock in
        # real time; in lockstep the FC's (simulated) clock, which may run faster or slower
        self.mocap = MocapSubscriber(
            load_mocap(campaign.mocap), clock=(lambda: self._t_fc) if lockstep_mode else time.monotonic
        )
        self.telemetry = Telemetry(
            self.fc,
            self.gcs,
            status_rate_hz=campaign.telemetry.status_rate_hz,
            deadline_s=campaign.failsafe.deadline_s,
            lockstep=lockstep_mode,
        )
        self.telemetry.causes = self.core.active_causes  # the events log's failsafe causes
        self.event_texts = self.telemetry.event_texts  # the newest (all: the tlog)
        self.operator = (
            OperatorInput(
                self.gcs,
                lambda cmd: self.core.command(self._t_fc, cmd),
                lambda text, severity: self._statustext(text, severity, gcs_only=True),
                self._after_state_change,
            )
            if self.gcs is not None
            else None
        )

    def _open_log(self, run_dir: Path) -> FlightLog:
        lg = self.campaign.logging
        self._log_problem, self._log_problem_reported = None, False
        return FlightLog(
            run_dir,
            max_bytes=int(lg.max_run_mb * 1e6) if lg.max_run_mb > 0 else None,
            on_error=self._on_log_error,
        )

    def _open_channels(self) -> None:
        self._ch_tick, self._ch_event = open_channels(self.log)
        self.telemetry.events = self._ch_event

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
        self.telemetry.heartbeat(state)

    def _statustext(self, text: str, severity: int, *, gcs_only: bool = False) -> None:
        """An event to the logs and as STATUSTEXT (:meth:`.telemetry.Telemetry.statustext`)."""
        self.telemetry.statustext(self._t_fc, text, severity, gcs_only=gcs_only)

    def _status(self, out, latency_s: float) -> None:
        """DSAM_CONTROLLER_STATUS at ``telemetry.status_rate_hz`` (FC clock), to both links.
        ``out`` is the tick's output, None when the failsafes ran on the clock (no frame)."""
        if not self.telemetry.status_due(self._t_fc):
            return
        flags = 0
        if self.fc.state is LinkState.LOST:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST
        if self._clock_reset:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_FC_CLOCK_RESET
        if self.live is not None:
            self._live_causes = tuple(self.core.active_causes())
        self.telemetry.status(self._t_fc, self.core, out, latency_s, flags=flags, misses=self.timing.misses)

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
        """Lockstep: block (bounded, 1 s) until the announced mocap frame has come (``seen_frame``:
        no hostile pose can make it wait for a frame that never comes)."""
        if self._announced_mocap < 0:
            return
        deadline = time.monotonic() + 1.0
        while not self.mocap.seen_frame(self._announced_mocap):
            if time.monotonic() > deadline:
                self.mocap_wait_timeouts += 1
                return
            time.sleep(0.0002)

    def _after_state_change(self) -> None:
        new = self.core.sm.state
        if new is self._state:
            return
        old, self._state = self._state, new
        self._clock_reset = self._clock_reset and new not in (State.READY, State.DISARMED)
        self.telemetry.heartbeat(new, announce=True)  # at once, not at the next 1 Hz beat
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
    def _sample(self, s, t_s: float):
        """The decoded frame on the core's clock (``t_s``, checked by the FC clock guard)."""
        s.t_s = t_s
        return s

    def _clock_verdict(self, s, t_read: float) -> tuple[Verdict, float]:
        """The FC clock guard's verdict on a frame (see :mod:`.fc_clock`) and its core time (s).
        A reset (the FC rebooted) is a link fault for the core: in flight the FC's own failsafe
        takes over, on the ground the estimator starts again."""
        verdict, t_us = self.fc_clock.check(s.sample_time_us, t_read)
        t = t_us * 1e-6
        if verdict is Verdict.RESET:
            why = "flight controller clock reset (reboot?): handled as a link fault"
            self._t_fc, self._clock_reset = t, True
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
            if (
                out.stop_motors
                and s.status_flags & dialect.DSAM_SENSOR_FLAGS_ARMED
                and t >= self._next_force_disarm_t
            ):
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
        if self.live is not None:  # a record into shared memory: the view's process converts, sends
            self.live.offer_tick(t, out, s.rotor_speed_rad_s, latency, self._live_causes)
        if out.state in (State.BOOT, State.SENSORS_ALIVE, State.READY, State.DISARMED):
            if t < self._next_idle_log_t:  # on the ground, not armed: the tick log at a lower rate
                return
            self._next_idle_log_t = t + self._idle_log_period_s
        write_tick(
            self._ch_tick,
            t,
            out,
            s,
            latency_s=latency,
            queued_s=max(t_read - t_recv, 0.0),
            core_tick_s=t_ticked - t_tick,
            after_s=t_after - t_sent,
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

    def _enter_real_time(self):
        """Python's real-time hygiene for the control loop: the start-up heap (casadi, numpy, the
        model, the reference table) is frozen out of the cyclic garbage collector, which runs
        only at the end of a loop iteration (LoopCollector); and another Python thread (the
        log flusher; the Zenoh subscriber and the NMPC worker run no Python) holding the GIL
        must hand it over after sched.GIL_SWITCH_INTERVAL_S instead of Python's default 5 ms.
        Then the CPU pinning, the wake-up latency request and the scheduling policy (each
        problem reported, none fatal), and the signals that stop the loop. Returns the
        collector and the held latency request (None: none)."""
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
        return collector, latency

    def run(
        self,
        *,
        max_duration_s: float = math.inf,
        exit_when_disarmed: bool = True,
        idle_exit_s: float = math.inf,
    ) -> int:
        """The control loop (see the class doc); the exit code: 0, or 3 when the FC link was
        silent for ``idle_exit_s``."""
        collector, latency = self._enter_real_time()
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
                heard, n_sensors = self._read_fc(t_read)
                if heard:
                    t_last_fc = t_read
                self._read_gcs()
                self._report_log_problem()
                self.notifier.watchdog()
                flying = self.core.sm.flying
                collector.step(flying)
                if flying and n_sensors:
                    self.timing.flight_cpu_s += time.thread_time() - cpu0
                    self.timing.flight_frames += n_sensors
                if exit_when_disarmed and self._flew and self.core.sm.state is State.DISARMED:
                    break
        finally:
            collector.stop()
            if latency is not None:
                latency.close()
            self.notifier.stopping()
            self.close()
        return code

    def _read_fc(self, t_read: float) -> tuple[bool, int]:
        """One loop iteration's FC-link frames: (any frame came, sensor frames among them).

        In real time a late companion ticks only on the newest frame of a batch (the older ones
        still feed the estimator): commands never queue up behind a backlog. In lockstep every
        frame is ticked and acknowledged. Without a sensor frame the failsafes run on the clock."""
        msgs = self.fc.poll(service=False)  # heartbeat/TIMESYNC after the command
        t_read = max(t_read, time.monotonic())  # frames in hand: the clock guard's time (fc_clock)
        # latency counts from the frame's arrival (the kernel's receive timestamp of the
        # batch's first datagram): time spent queued while we were busy is counted
        t_rx = self.fc.rx_time_monotonic_s
        t_recv = t_read if t_rx is None else min(t_rx, t_read)
        sensors = [i for i, m in enumerate(msgs) if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR]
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
        return bool(msgs), len(sensors)

    def _read_gcs(self) -> None:
        if self.gcs is None:
            return
        try:
            self.operator.handle(self.gcs.poll())  # operator commands (.operator_input)
        except Exception as exc:  # noqa: BLE001 - a ground station never ends the loop
            self.tick_errors += 1
            self._statustext(f"ground-station input failed: {exc}", Severity.ERROR)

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
