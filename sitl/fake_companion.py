"""A minimal companion for tests and benchmarks of ``dsam-sitl`` -- NOT the companion runtime.

It speaks the same wire as the real one (our :class:`~dsam_companion.io.mavlink.MavlinkLink`
and :class:`~dsam_companion.io.mocap.MocapSubscriber`) and follows the lockstep protocol of
:mod:`sitl.lockstep` exactly as documented there, so it doubles as a reference for the
companion side: wait for announced mocap, tick, send commands, LS_ACK.

``policy(t_s, frame, mocap) -> (rotor_speed_rad_s | None, joint_rad | None)`` is called per
sensor frame (``frame`` a decoded :class:`~dsam_companion.io.mavlink.SensorSample`, ``mocap``
the newest :class:`~dsam_companion.io.mocap.MocapReading` or None); it arms at the first frame
with ``t >= arm_at_s`` (COMMAND_LONG, waits for the COMMAND_ACK).
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dsam_companion.io.mavlink import MavlinkLink, decode_sensor, dialect
from dsam_companion.io.mocap import MocapSubscriber

from . import lockstep


def newest_mocap_frame(sub: MocapSubscriber) -> int:
    """Newest frame number the subscriber has seen (visible or occluded), 0 before the first."""
    return max(int(sub.newest_frame_number), 0)


@dataclass
class FakeCompanionLog:
    sample_time_us: list[int] = field(default_factory=list)
    flags: list[int] = field(default_factory=list)
    specific_force: list[np.ndarray] = field(default_factory=list)
    rotor_speed: list[np.ndarray] = field(default_factory=list)
    mocap_frame_at_tick: list[int] = field(default_factory=list)  # newest seen when the tick ran
    mocap_announced_at_tick: list[int] = field(default_factory=list)
    mocap_waits_timed_out: int = 0
    acks: list[dict] = field(default_factory=list)  # COMMAND_ACKs received
    statustext: list[str] = field(default_factory=list)
    tick_wall_s: list[float] = field(default_factory=list)  # frame in -> LS_ACK out


class FakeCompanion:
    def __init__(
        self,
        link_params,
        mocap_params,
        policy: Callable,
        *,
        lockstep_mode: bool = True,
        arm_at_s: float | None = 0.1,
        mocap_wait_s: float = 2.0,
    ):
        self.link = MavlinkLink(link_params)
        self.sub = MocapSubscriber(mocap_params)
        self.policy = policy
        self.lockstep = lockstep_mode
        self.arm_at_s = arm_at_s
        self.mocap_wait_s = mocap_wait_s
        self.armed_sent = False
        self.announced = 0
        self._last_ticked_us: int | None = None
        self.log = FakeCompanionLog()
        self._fd = self.link.transport.fileno()

    def _other(self, m) -> None:
        mid = m.get_msgId()
        if mid == dialect.MAVLINK_MSG_ID_COMMAND_ACK:
            self.log.acks.append({"command": m.command, "result": m.result})
        elif mid == dialect.MAVLINK_MSG_ID_STATUSTEXT:
            t = m.text
            self.log.statustext.append(t.decode() if isinstance(t, bytes) else t)

    def _wait_mocap(self, n: int) -> None:
        deadline = time.monotonic() + self.mocap_wait_s
        while newest_mocap_frame(self.sub) < n:
            if time.monotonic() > deadline:
                self.log.mocap_waits_timed_out += 1
                return
            time.sleep(0.0002)

    def _arm(self) -> None:
        self.link.send_arm(True)
        self.armed_sent = True
        if not self.lockstep:
            return
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            got = False
            for m in self.link.poll():  # the SITL waits for our LS_ACK: only replies arrive
                self._other(m)
                got = got or m.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_ACK
            if got:
                return
            select.select([self._fd], [], [], 0.05)

    def _frame(self, m) -> float:
        t_in = time.monotonic()
        s = decode_sensor(m)
        t = s.sample_time_us * 1e-6
        if self.lockstep and s.sample_time_us == self._last_ticked_us:
            # the SITL re-sent a frame whose ACK it did not get in time: answer it again, do not tick
            self.link.send(lockstep.ack_message(s.sample_time_us))
            return t
        self._last_ticked_us = s.sample_time_us
        if self.lockstep and self.announced:
            self._wait_mocap(self.announced)
        log = self.log
        log.sample_time_us.append(s.sample_time_us)
        log.flags.append(s.status_flags)
        log.specific_force.append(s.specific_force_body_mps2)
        log.rotor_speed.append(s.rotor_speed_rad_s)
        log.mocap_frame_at_tick.append(newest_mocap_frame(self.sub))
        log.mocap_announced_at_tick.append(self.announced)
        if self.arm_at_s is not None and not self.armed_sent and t >= self.arm_at_s - 1e-9:
            self._arm()
        w, eta = self.policy(t, s, self.sub.latest())
        if eta is not None:
            self.link.send_joint_positions(eta, s.sample_time_us)
        if w is not None:
            self.link.send_rotor_speeds(w, s.sample_time_us)
        if self.lockstep:
            self.link.send(lockstep.ack_message(s.sample_time_us))
        log.tick_wall_s.append(time.monotonic() - t_in)
        return t

    def run(self, until_s: float, idle_timeout_s: float = 10.0) -> FakeCompanionLog:
        """Tick on every frame until a frame with t >= until_s was answered, or no frame came
        for ``idle_timeout_s`` (wall)."""
        last = time.monotonic()
        next_hb = 0.0
        got_frame = False
        while True:
            if not got_frame and time.monotonic() >= next_hb:  # be found quickly at start
                self.link.send_heartbeat()
                next_hb = time.monotonic() + 0.2
            for m in self.link.poll():
                mid = m.get_msgId()
                if mid == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                    last = time.monotonic()
                    got_frame = True
                    if self._frame(m) >= until_s - 1e-9:
                        return self.log
                    continue
                r = lockstep.parse(m)
                if r is not None and r[0] == "mocap":
                    self.announced = max(self.announced, r[1])
                    continue
                self._other(m)
            if time.monotonic() - last > idle_timeout_s:
                return self.log
            select.select([self._fd], [], [], 0.05)

    def close(self) -> None:
        self.sub.close()
        self.link.close()
