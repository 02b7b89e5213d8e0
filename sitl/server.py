"""The dsam-sitl process: plant + flight-controller emulator + mocap publisher + clock + logs.

    server = SitlServer(plant, fc, link, mocap_publisher, flight_log, ServerOptions(clock="lockstep"))
    summary = server.run()          # until the duration, a stop request (SIGINT/SIGTERM) or an error
    server.close()

Clock modes
    ``realtime``: the plant is stepped against the wall clock (physics steps of
    ``1 / physics.rate_hz``, each computed as soon as it begins and its outputs held until its
    end time; sensor frames every ``steps_per_frame`` steps, sent when due); a command acts
    from the first physics step that begins after its arrival. The process sleeps between
    steps (no busy waiting); disarmed it wakes only once per frame. A lag behind the wall
    clock larger than ``flight_controller.realtime_max_lag_s`` (the process was descheduled) is *slipped*:
    simulated time continues from where it is instead of replaying the lag as a burst of
    steps, which would starve the companion of frames and fake a command timeout. Slips are
    counted in the summary. ``wait_for_companion`` holds t = 0 until the lockstep handshake.

    ``lockstep``: see :mod:`dsam_companion.io.lockstep` for the protocol. Simulated time
    advances one frame period per LS_ACK, and the commands sent before the LS_ACK of frame k
    act from t_k on (no compute latency); deterministic for a deterministic companion.
    An LS_ACK counts only if it comes from the link's peer (``peer.system_id`` /
    ``component_id`` of the link file, signed when signing is on) and names the waiting
    frame's sample time: a spoofed or stale ACK cannot advance the simulation (counted in
    ``lockstep_acks_foreign`` / ``lockstep_acks_other``). A frame whose ACK has not come
    within ``lockstep_resend_s`` of wall time (a datagram lost, or a companion that dropped the
    frame) is sent again, same ``sample_time_us`` and announcement, new MAVLink sequence
    number, until ``lockstep_timeout_s``; counted in ``lockstep_resends``. The companion
    answers a re-sent frame it has already ticked with the same ACK without ticking again.
    With ``barrier`` (:class:`OperatorBarrier`) the simulation also stops at the simulated
    times an operator releases it to, so that a ground station's commands act at simulated
    times too.

Mocap
    Every mocap sample the plant's mocap model delivers (``t_arrival_s`` reached in simulated
    time) is put on Zenoh with :class:`~dsam_companion.io.mocap.MocapPublisher` (occluded
    frames with the occluded flag; lost frames are never published), capture time on the FC
    clock. In real time this happens at the wall-clock moment of its simulated arrival (to
    the frame period); in lockstep before the sensor frame that follows the arrival, announced
    with LS_MOCAP, through a publisher that blocks rather than drops when Zenoh's queue is full
    (:func:`lossless_mocap_publisher`): an announced pose must arrive.

Logs (a :class:`~dsam_companion.io.log.FlightLog` run directory)
    ``flight.tlog`` (every MAVLink frame in and out, the SITL's side), ``structured/``:
    ``truth`` (the plant's ground truth at every IMU sample: the :class:`~sitl.plant.TruthLog`
    columns), ``fc`` (per sensor frame: what the FC did), ``mocap`` (every published pose);
    ``summary.json`` at exit. The structured log is flushed every 50 ms by a background thread,
    so SIGINT, SIGTERM and even SIGKILL leave a complete log up to the last 0.05 s.
"""

from __future__ import annotations

import json
import math
import os
import select
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dsam_companion.io.mavlink import dialect

from . import lockstep
from .autopilot import FlightController, FlightControllerLink, StepOutput
from .plant import Plant, TruthLog

TRUTH_UNITS = {
    "t_s": "s",
    "q": "m | wxyz | rad",
    "v": "m/s world | rad/s body | rad/s",
    "v_dot": "m/s^2 | rad/s^2",
    "rotor_speed_rad_s": "rad/s",
    "joint_torque_nm": "N m",
    "contact_normal_force_world_n": "N",
    "contact_friction_force_world_n": "N",
    "p_ee_world_m": "m",
    "disturbance_force_world_n": "N",
    "gyro_bias_rad_s": "rad/s",
    "accel_bias_mps2": "m/s^2",
    "ground_force_world_n": "N",
}
FC_FIELDS = [
    ("t_s", "s"),
    ("sample_time_us", "us", (), "i8"),
    ("armed", "", (), "u1"),
    ("failsafe", "", (), "u1"),
    ("flags", "", (), "u1"),
    ("rotor_cmd_rad_s", "rad/s", (4,)),
    ("joint_goal_rad", "rad", (2,)),
    ("command_age_s", "s"),
    ("q_hat_wxyz", "", (4,)),
    ("v_z_est_mps", "m/s"),
]
MOCAP_FIELDS = [
    ("t_capture_s", "s"),
    ("t_arrival_s", "s"),
    ("frame_number", "", (), "i8"),
    ("occluded", "", (), "u1"),
    ("p_world_m", "m", (3,)),
    ("q_wxyz", "", (4,)),
]


def has_matching_subscriber(publisher) -> bool:
    """Whether a Zenoh subscriber matches the publisher's key. (``MocapPublisher.has_subscribers``
    returns ``bool(matching_status)``, which is always True in zenoh 1.x: the flag is
    ``matching_status.matching``. Until that is fixed there, read the flag here.)"""
    status = publisher._pub.matching_status
    return bool(getattr(status, "matching", status))


def lossless_mocap_publisher(params):
    """A :class:`~dsam_companion.io.mocap.MocapPublisher` whose Zenoh publisher blocks instead of
    dropping a pose when its transmission queue is full. Lockstep needs it: every announced pose
    must arrive (the companion waits for it). Real time keeps the vehicle's drop policy."""
    import zenoh

    from dsam_companion.io.mocap import MocapPublisher

    pub = MocapPublisher(params)
    pub._pub.undeclare()
    pub._pub = pub._session.declare_publisher(
        pub.key_expr, congestion_control=zenoh.CongestionControl.BLOCK, express=True
    )
    return pub


class SitlTimeout(RuntimeError):
    """The companion did not answer in time (``reason`` names which wait)."""

    reason = "timeout"


class ConnectTimeout(SitlTimeout):
    """No ready companion (and mocap subscriber) within the connect timeout."""

    reason = "connect_timeout"


class LockstepTimeout(SitlTimeout):
    """No LS_ACK for a sensor frame within the lockstep timeout."""

    reason = "lockstep_timeout"


@dataclass
class ServerOptions:
    clock: str = "realtime"  # "realtime" | "lockstep"
    duration_s: float | None = None  # simulated seconds; None = until stopped
    lockstep_timeout_s: float = 30.0  # wall clock, per frame
    connect_timeout_s: float = 60.0  # wall clock, the handshake
    wait_for_companion: bool = False  # realtime: hold t = 0 until the handshake
    require_mocap_subscriber: bool = True  # the handshake waits for a Zenoh subscriber
    lockstep_resend_s: float = 0.25  # wall clock: re-send a frame whose LS_ACK has not come
    # lockstep: an operator barrier (:class:`OperatorBarrier`): the simulation stops at the
    # times the operator releases it to, until it releases it further (None: no barrier)
    barrier: Any = None

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ValueError(f"clock must be 'realtime' or 'lockstep', got {self.clock!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be a positive number of seconds, got {self.duration_s!r}")
        for name in ("lockstep_timeout_s", "connect_timeout_s", "lockstep_resend_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")


@dataclass
class RunSummary:
    clock: str
    exit_reason: str  # duration | stopped | lockstep_timeout | connect_timeout
    message: str
    sim_time_s: float
    wall_time_s: float
    frames: int
    mocap_published: int
    slips: int = 0
    lockstep_resends: int = 0  # sensor frames sent again for want of their LS_ACK
    lockstep_acks_foreign: int = 0  # LS_ACKs from anyone but the link's peer (ignored)
    lockstep_acks_other: int = 0  # the peer's LS_ACKs for another frame (late duplicates; ignored)
    lateness_ms: dict[str, float] = field(default_factory=dict)
    ack_wait_ms: dict[str, float] = field(default_factory=dict)
    fc: dict[str, int] = field(default_factory=dict)
    link: dict[str, Any] = field(default_factory=dict)
    cpu_s: float = math.nan  # the process's CPU time over the run, all threads (Zenoh's included)

    @property
    def speed(self) -> float:
        """Simulated seconds per wall-clock second of the run."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["speed"] = self.speed
        d["cpu_per_frame_ms"] = self.cpu_s / self.frames * 1e3 if self.frames else math.nan
        return d


class _Recent:
    """The newest ``n`` samples in a fixed numpy ring (a SITL left running for hours keeps the
    same memory); the summary's percentiles are over these."""

    def __init__(self, n: int = 1 << 16):
        self._a = np.empty(n)
        self._i = 0  # samples added in all

    def append(self, x: float) -> None:
        self._a[self._i % len(self._a)] = x
        self._i += 1

    def __len__(self) -> int:
        return min(self._i, len(self._a))

    def values(self) -> np.ndarray:
        return self._a[: len(self)]


def _percentiles(values: _Recent) -> dict[str, float]:
    if not len(values):
        return {}
    a = values.values()
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": int(a.size),
    }


class OperatorBarrier:
    """Lockstep: the operator's barrier, so that a ground station's commands act at simulated
    times and the run stays deterministic. The operator writes ``run <t_us>`` lines on
    ``read_fd``: the simulation advances while its time is below ``t_us`` (at frame boundaries:
    every sensor frame before it is acknowledged first), then it stops and the SITL writes
    ``held <t_us>`` (its simulated time, microseconds) on ``write_fd`` and waits for the next
    ``run``. While it is held the companion has answered every frame and sees none: what the
    operator sends it then (a COMMAND_LONG, acknowledged before the next ``run``) acts between
    the same two ticks in every run. ``dsam-sitl --operator-barrier`` uses stdin and stdout.

    The end of ``read_fd`` (the operator gone) releases the simulation for good; no ``run``
    within ``timeout_s`` of wall time ends the run (:class:`LockstepTimeout`)."""

    def __init__(self, read_fd: int, write_fd: int, timeout_s: float = 30.0):
        self.read_fd, self.write_fd, self.timeout_s = read_fd, write_fd, timeout_s
        self.release_us = 0  # the simulation may run while its time is below this
        self.holds = 0
        self._open = True
        self._buf = b""

    def hold(self, t_s: float, stopped) -> bool:
        """Called before each step at simulated time ``t_s``: returns at once while released,
        else reports the hold and waits for a release. False when ``stopped()`` came first."""
        t_us = round(t_s * 1e6)
        if not self._open or t_us < self.release_us:
            return True
        self.holds += 1
        os.write(self.write_fd, f"held {t_us}\n".encode())
        deadline = time.monotonic() + self.timeout_s
        while self._open and t_us >= self.release_us:
            if stopped():
                return False
            if time.monotonic() > deadline:
                raise LockstepTimeout(
                    f"lockstep: the operator did not release the simulation held at t = {t_s:.3f} s "
                    f"within {self.timeout_s:g} s"
                )
            if select.select([self.read_fd], [], [], 0.2)[0]:
                self._read()
        return True

    def _read(self) -> None:
        chunk = os.read(self.read_fd, 4096)
        if not chunk:
            self._open = False
            return
        self._buf += chunk
        *lines, self._buf = self._buf.split(b"\n")
        for line in lines:
            word, _, value = line.decode(errors="replace").strip().partition(" ")
            if word == "run":
                try:
                    self.release_us = max(self.release_us, int(value))
                except ValueError:
                    pass  # not a release: ignored


class SitlServer:
    def __init__(
        self,
        plant: Plant,
        fc: FlightController,
        link,
        mocap_publisher=None,
        flight_log=None,
        options: ServerOptions | None = None,
    ):
        self.plant = plant
        self.fc = fc
        self.link = link
        self.fcl = FlightControllerLink(fc, link)
        self.mocap = mocap_publisher
        self.log = flight_log
        self.options = options or ServerOptions()
        self._stop = False
        self._pending: deque = deque()
        self.mocap_published = 0
        self.mocap_errors = 0
        self._mocap_new = False
        self._newest_mocap = 0
        self.slips = 0
        self._lateness = _Recent()  # ms, the newest frames' (65536: 131 s at 500 Hz)
        self._t_frame_sent = math.nan  # time.monotonic() when the last sensor frame was written
        self._ack_wait = _Recent()  # ms
        self._frame_msgs: tuple = ()  # lockstep: what went out for the waiting frame (to re-send)
        self.lockstep_resends = 0
        self.lockstep_acks_foreign = 0
        self.lockstep_acks_other = 0
        self._fd = link.transport.fileno()
        self._truth = self._fc_ch = self._mocap_ch = None
        if flight_log is not None:
            self._truth = flight_log.channel(
                "truth",
                [(n, TRUTH_UNITS.get(n, ""), () if w == 1 else (w,)) for n, w in TruthLog._COLS],
            )
            self._fc_ch = flight_log.channel("fc", FC_FIELDS)
            self._mocap_ch = flight_log.channel("mocap", MOCAP_FIELDS)

    # ------------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the run loop to end (safe from a signal handler)."""
        self._stop = True

    @property
    def _done(self) -> bool:
        d = self.options.duration_s
        return d is not None and self.plant.t_s >= d - 0.5 * self.plant.h

    # ------------------------------------------------------------------------------------------
    # one physics step with its outputs
    # ------------------------------------------------------------------------------------------
    def _step(self) -> StepOutput:
        return self._emit(self.fc.step())

    def _emit(self, out: StepOutput) -> StepOutput:
        """A computed step's outputs: FC events, the sensor frame (first, in real time), mocap
        poses, the logs."""
        if out.events:
            self.fcl.send(out.events)
        lockstep_mode = self.options.clock == "lockstep"
        if lockstep_mode:  # published before the frame that announces them
            for s in out.mocap:
                self._publish_mocap(s)
        if out.sensor is not None:
            if lockstep_mode and self._mocap_new:
                self._mocap_new = False
                announce = lockstep.mocap_announce_message(self.fc.t_us, self._newest_mocap)
                self._frame_msgs = (announce, out.sensor)
                self._send_together(*self._frame_msgs)
            else:
                self._frame_msgs = (out.sensor,)
                self.link.send(out.sensor)
            self._t_frame_sent = time.monotonic()
        # the rest once the frame is out: in real time a Zenoh put takes 0.2-1 ms of wall time
        # (measured in the loopback), which before the send made the frame that late
        if not lockstep_mode:
            for s in out.mocap:
                self._publish_mocap(s)
        if out.truth is not None and len(out.truth) and self._truth is not None:
            self._write_truth(out.truth)
        if out.sensor is not None:
            self.fcl.sync_heartbeat()
            if self._fc_ch is not None:
                self._write_fc(out)
        return out

    def _send_together(self, *msgs) -> None:
        """Several frames in one write (one datagram on UDP: one wake-up of the companion)."""
        link = self.link
        bufs = [link.codec.encode(m) for m in msgs]
        if not link.transport.write(b"".join(bufs)):
            link.tx_failed += len(bufs)
        elif link.tlog is not None:
            for b in bufs:
                link.tlog.write_frame(b)

    def _publish_mocap(self, s) -> None:
        if self.mocap is not None:
            try:
                self.mocap.publish_sample(s)
            except ValueError:  # the schema cannot carry it (cannot happen with the SITL's model)
                self.mocap_errors += 1
                return
        self.mocap_published += 1
        self._newest_mocap = s.frame_number
        self._mocap_new = True
        if self._mocap_ch is not None:
            p = s.p_world_m if not s.occluded else np.zeros(3)
            q = s.q_wxyz if not s.occluded else np.zeros(4)
            self._mocap_ch.write_values(s.t_capture_s, s.t_arrival_s, s.frame_number, int(s.occluded), p, q)

    def _write_truth(self, tr: TruthLog) -> None:
        ch = self._truth
        rows = np.empty(len(tr), dtype=ch.dtype)
        for name, _ in TruthLog._COLS:
            rows[name] = getattr(tr, name)
        ch.write_array(rows)

    def _write_fc(self, out: StepOutput) -> None:
        fc = self.fc
        goal = fc.joint_goal_rad
        q_hat = fc.attitude_estimate
        self._fc_ch.write_values(
            fc.t_s,
            out.sample_time_us,
            int(fc.armed),
            1 if fc.failsafe else 0,
            out.sensor.status_flags,
            fc.rotor_command_rad_s,
            goal if goal is not None else np.full(2, np.nan),
            min(fc.command_age_s, 1e9),
            q_hat if q_hat is not None else np.full(4, np.nan),
            fc.vertical_velocity_estimate_mps,
        )

    # ------------------------------------------------------------------------------------------
    # the handshake (lockstep, or realtime with wait_for_companion)
    # ------------------------------------------------------------------------------------------
    def _companion_ready(self) -> bool:
        hb = self.link.peer_heartbeat
        if hb is None or hb.system_status in (dialect.MAV_STATE_UNINIT, dialect.MAV_STATE_BOOT):
            return False
        if self.mocap is not None and self.options.require_mocap_subscriber:
            return has_matching_subscriber(self.mocap)
        return True

    def _handshake(self) -> None:
        deadline = time.monotonic() + self.options.connect_timeout_s
        next_hb = 0.0
        while not self._stop:
            now = time.monotonic()
            if now >= next_hb:  # the simulated clock stands still: heartbeats on the wall clock
                self.link.send_heartbeat()
                next_hb = now + 1.0
            for m in self.link.poll():
                if lockstep.parse(m) is None:
                    self.fcl.handle(m)
            if self._companion_ready():
                return
            if now > deadline:
                what = "HEARTBEAT from the companion"
                if self.link.peer_heartbeat is not None:
                    what = "ready companion (HEARTBEAT system_status not BOOT)"
                    if self.mocap is not None and self.options.require_mocap_subscriber:
                        what += " and a mocap subscriber on Zenoh"
                p = self.link.params.peer
                raise ConnectTimeout(
                    f"no {what} within {self.options.connect_timeout_s:g} s "
                    f"(expecting MAVLink system {p.system_id} component {p.component_id})"
                )
            select.select([self._fd], [], [], min(0.05, max(0.0, next_hb - now)))

    # ------------------------------------------------------------------------------------------
    # clock modes
    # ------------------------------------------------------------------------------------------
    def _from_peer(self, m) -> bool:
        """The message comes from the link's peer (component 0 in the link file: any component),
        signed if the link signs."""
        p = self.link.params.peer
        if m.get_srcSystem() != p.system_id or (
            p.component_id != 0 and m.get_srcComponent() != p.component_id
        ):
            return False
        return bool(getattr(m, "_signed", False)) or not self.link.codec.signing_enabled

    def _resend_frame(self) -> None:
        """The waiting frame again (and its mocap announcement): same content, new sequence."""
        if not self._frame_msgs:
            return
        self.lockstep_resends += 1
        if len(self._frame_msgs) > 1:
            self._send_together(*self._frame_msgs)
        else:
            self.link.send(self._frame_msgs[0])

    def _wait_ack(self, sample_time_us: int) -> bool:
        """Process the companion's messages in order until the peer's LS_ACK(sample_time_us),
        re-sending the frame every ``lockstep_resend_s`` without one. False if stopped; raises
        LockstepTimeout."""
        t0 = time.monotonic()
        deadline = t0 + self.options.lockstep_timeout_s
        resend_s = self.options.lockstep_resend_s
        next_resend = t0 + resend_s
        pending = self._pending
        while True:
            while pending:
                m = pending.popleft()
                r = lockstep.parse(m)
                if r is None:
                    self.fcl.handle(m)
                elif r[0] != "ack":
                    continue
                elif not self._from_peer(m):
                    self.lockstep_acks_foreign += 1
                elif r[1] != sample_time_us:
                    self.lockstep_acks_other += 1
                else:
                    self._ack_wait.append((time.monotonic() - t0) * 1e3)
                    return True
            if self._stop:
                return False
            now = time.monotonic()
            if now >= deadline:
                raise LockstepTimeout(
                    f"lockstep: no LS_ACK for the sensor frame with sample_time_us={sample_time_us} "
                    f"(t = {self.plant.t_s:.3f} s) within {self.options.lockstep_timeout_s:g} s "
                    f"({self.lockstep_resends} re-sends in the run); is the companion running in lockstep mode?"
                )
            if now >= next_resend:
                self._resend_frame()
                next_resend = now + resend_s
            wait = min(deadline, next_resend, now + 0.2) - now  # 0.2 s: the stop flag is read
            r, _, _ = select.select([self._fd], [], [], max(0.0, wait))
            if r:
                pending.extend(self.link.poll())

    def _run_lockstep(self) -> str:
        self._handshake()
        self._t_wall0 = time.monotonic()
        barrier = self.options.barrier
        while not self._stop and not self._done:
            if barrier is not None and not barrier.hold(self.plant.t_s, lambda: self._stop):
                break
            out = self._step()
            if out.sample_time_us is not None and not self._wait_ack(out.sample_time_us):
                break
        return "stopped" if self._stop else "duration"

    def _run_realtime(self) -> str:
        """Wall-clock pacing. Each physics step is computed as soon as it begins (with the
        commands read by then) and its outputs are held until its end time has come on the wall
        clock: the sensor frame then goes out at its due time, late only by the wake-up, not by
        the step's computation. A command therefore acts from the first physics step that begins
        after its arrival (causal, at most one step late, like a 1 kHz flight-controller loop).
        Armed, the loop wakes at every physics step; disarmed (commands are ignored anyway) only
        for the steps that end with a sensor frame, which saves CPU."""
        if self.options.wait_for_companion:
            self._handshake()
        plant, fc = self.plant, self.fc
        max_lag = fc.p.realtime_max_lag_s
        anchor_wall = self._t_wall0 = time.monotonic()
        anchor_sim = plant.t_s
        lateness = self._lateness
        while not self._stop and not self._done:
            self.fcl.poll()
            out = fc.step()
            t_due = anchor_wall + (plant.t_s - anchor_sim)  # the step's end on the wall clock
            if out.sensor is not None or fc.armed:
                wait = t_due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                elif -wait > max_lag:  # descheduled: slip instead of replaying the lag as a burst
                    anchor_wall -= wait
                    t_due -= wait
                    self.slips += 1
            self._emit(out)
            if out.sensor is not None:  # frame sent: how late against its due wall time
                lateness.append((self._t_frame_sent - t_due) * 1e3)
        return "stopped" if self._stop else "duration"

    def run(self) -> RunSummary:
        self._t_wall0 = time.monotonic()
        cpu0 = time.process_time()
        reason, message = "duration", ""
        try:
            if self.options.clock == "lockstep":
                reason = self._run_lockstep()
            else:
                reason = self._run_realtime()
        except SitlTimeout as exc:
            reason, message = exc.reason, str(exc)
        wall = time.monotonic() - self._t_wall0
        rest = self.plant.sensors().truth  # truth of the steps after the last frame
        if rest is not None and len(rest) and self._truth is not None:
            self._write_truth(rest)
        st = self.link.stats
        return RunSummary(
            clock=self.options.clock,
            exit_reason=reason,
            message=message,
            sim_time_s=self.plant.t_s,
            wall_time_s=wall,
            frames=self.fc.stats.frames,
            mocap_published=self.mocap_published,
            slips=self.slips,
            lockstep_resends=self.lockstep_resends,
            lockstep_acks_foreign=self.lockstep_acks_foreign,
            lockstep_acks_other=self.lockstep_acks_other,
            lateness_ms=_percentiles(self._lateness),
            ack_wait_ms=_percentiles(self._ack_wait),
            fc=self.fc.stats.as_dict(),
            link={
                "frames_sent": st.frames_sent,
                "bytes_sent": st.bytes_sent,
                "tx_failed": st.tx_failed,
                "frames_received": st.parser.get("frames_accepted", 0),
                "frames_dropped": st.parser.get("frames_dropped", 0),
                "link_lost_events": st.link_lost_events,
                "timesync_requests_answered": st.timesync_requests_answered,
                # the link's source and budget policy (frames it dropped before the emulator)
                **{
                    k: getattr(st, k, 0)
                    for k in ("foreign_source", "own_id_spoof", "foreign_address", "shed_datagrams")
                },
            },
            cpu_s=time.process_time() - cpu0,
        )

    def close(self, summary: RunSummary | None = None) -> None:
        """Write ``summary.json`` (when given and logging), close the logs, the link and Zenoh."""
        try:
            if summary is not None and self.log is not None:
                path = Path(self.log.run_dir) / "summary.json"
                path.write_text(json.dumps(summary.as_dict(), indent=2, default=float) + "\n")
        finally:
            try:
                if self.log is not None:
                    self.log.close()
            finally:
                try:
                    self.link.close()
                finally:
                    if self.mocap is not None:
                        self.mocap.close()


__all__ = [
    "ConnectTimeout",
    "LockstepTimeout",
    "OperatorBarrier",
    "RunSummary",
    "ServerOptions",
    "SitlServer",
    "SitlTimeout",
    "has_matching_subscriber",
    "lossless_mocap_publisher",
]
