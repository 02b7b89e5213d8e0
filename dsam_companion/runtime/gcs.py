"""The ground station's side of the companion: the operator commands as MAVLink COMMAND_LONGs
(the one table both ends use) and :class:`GroundStation`, which sends them, waits for their
COMMAND_ACK and reads what the companion says about itself.

The companion never kills motors in flight: ``abort`` (MAV_CMD_DO_FLIGHTTERMINATION) lands
the vehicle, or disarms it while it is armed on the ground.
"""

from __future__ import annotations

import math
import re
import select
import time
from collections.abc import Callable
from dataclasses import dataclass

from ..io.mavlink import MavlinkLink, dialect
from .statemachine import Command, State
from .telemetry import CODE_STATE, mode_name

# name -> (MAV_CMD, its seven params); ARM and DISARM share MAV_CMD_COMPONENT_ARM_DISARM (param1)
COMMAND_LONGS: dict[str, tuple[int, list[float]]] = {
    "arm": (dialect.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0]),
    "disarm": (dialect.MAV_CMD_COMPONENT_ARM_DISARM, [0, 0, 0, 0, 0, 0, 0]),
    "takeoff": (dialect.MAV_CMD_NAV_TAKEOFF, [0] * 7),
    "start": (dialect.MAV_CMD_MISSION_START, [0] * 7),
    "land": (dialect.MAV_CMD_NAV_LAND, [0] * 7),
    "abort": (dialect.MAV_CMD_DO_FLIGHTTERMINATION, [1, 0, 0, 0, 0, 0, 0]),
}
OPERATOR_COMMANDS = tuple(COMMAND_LONGS)
# the companion's reading of a COMMAND_LONG other than ARM_DISARM
MAV_CMD_TO_COMMAND = {
    cmd: Command(name) for name, (cmd, _) in COMMAND_LONGS.items() if name not in ("arm", "disarm")
}

_TRANSITION = re.compile(r"^(\w+) -> (\w+):")


def command_long(name: str) -> tuple[int, list[float]]:
    """The COMMAND_LONG (command, params) of an operator command name (``OPERATOR_COMMANDS``)."""
    command, params = COMMAND_LONGS[name]
    return command, list(params)


def operator_command(command: int, param1: float) -> Command | None:
    """The companion's :class:`Command` of a received COMMAND_LONG, None when not supported."""
    if command == dialect.MAV_CMD_COMPONENT_ARM_DISARM:
        return Command.ARM if param1 >= 0.5 else Command.DISARM
    return MAV_CMD_TO_COMMAND.get(command)


@dataclass
class Received:
    """One thing the ground station received: ``kind`` "state" (the heartbeat's state changed;
    value: the :class:`State` or None), "text" (value: (severity, text); a chunked text is
    completed as its chunks come) or "status" (DSAM_CONTROLLER_STATUS; value: (FC time s,
    state code, failsafe_flags)). Times: the kernel's receive time of the batch's first
    datagram, on the unix and on the monotonic clock."""

    t_unix: float
    kind: str
    value: object
    t_mono: float = math.nan


class GroundStation:
    """A ground station on the companion's ground-station link (``params/link/<link_name>``).

    ``poll()`` reads what came: the companion's HEARTBEAT (``state`` from ``custom_mode``,
    ``mode`` its dialect name; ``heartbeat_log`` holds (receive time, state) of every one),
    STATUSTEXT (chunked texts reassembled; ``texts``, ``text_log``), DSAM_CONTROLLER_STATUS
    (``sim_s``: the newest FC time) and COMMAND_ACK (``acks``), each logged with its receive
    time in ``log``. ``send(name)`` sends an operator command, ``command(name)`` also waits for
    its ACK, ``wait_for(states, ...)`` for the companion to reach a state."""

    def __init__(self, link_name: str = "gcs_client", link: MavlinkLink | None = None):
        if link is None:
            from ..config.link import load_link

            link = MavlinkLink(load_link(link_name))
        self.link = link
        self.state: State | None = None
        self.mode: str | None = None
        self.heartbeats = 0
        self.heartbeat_log: list[tuple[float, State | None]] = []  # (monotonic receive time, state)
        self.log: list[Received] = []
        self.acks: list[tuple[float, int, int]] = []  # (monotonic receive time, command, result)
        self.sent: list[tuple[float, str]] = []  # (unix time, name) of every command sent
        self.sim_s = -math.inf  # the newest DSAM_CONTROLLER_STATUS time (the FC's clock)
        self._chunks: dict[int, Received] = {}

    # -- receiving ------------------------------------------------------------------------------
    def _receive_times(self) -> tuple[float, float]:
        now_u, now_m = time.time(), time.monotonic()
        rx = getattr(self.link, "rx_time_monotonic_s", None)
        if rx is None:
            rx = getattr(self.link.transport, "rx_time_monotonic_s", None)
        if rx is None:
            return now_u, now_m
        return now_u - max(0.0, now_m - rx), min(rx, now_m)

    def poll(self) -> list:
        """Read and log every frame waiting; returns them."""
        msgs = self.link.poll()
        if not msgs:
            return msgs
        t_u, t_m = self._receive_times()
        for m in msgs:
            mid = m.get_msgId()
            if mid == dialect.MAVLINK_MSG_ID_HEARTBEAT:
                if m.get_srcComponent() == self.link.params.peer.component_id:
                    self._heartbeat(t_u, t_m, m)
            elif mid == dialect.MAVLINK_MSG_ID_STATUSTEXT:
                self._statustext(t_u, t_m, m)
            elif mid == dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS:
                self.sim_s = max(self.sim_s, m.time_boot_ms * 1e-3)
                self.log.append(
                    Received(t_u, "status", (m.time_boot_ms * 1e-3, m.state, m.failsafe_flags), t_m)
                )
            elif mid == dialect.MAVLINK_MSG_ID_COMMAND_ACK:
                self.acks.append((t_m, m.command, m.result))
        return msgs

    def _heartbeat(self, t_u: float, t_m: float, m) -> None:
        self.heartbeats += 1
        st = CODE_STATE.get(m.custom_mode)
        self.heartbeat_log.append((t_m, st))
        self.mode = mode_name(m.custom_mode)
        st = self.state if st is None else st
        if st is not self.state:
            self.log.append(Received(t_u, "state", st, t_m))
        self.state = st

    def _statustext(self, t_u: float, t_m: float, m) -> None:
        raw = (m.text if isinstance(m.text, bytes) else m.text.encode()).rstrip(b"\x00")
        text = raw.decode(errors="replace")
        tid, seq = int(getattr(m, "id", 0)), int(getattr(m, "chunk_seq", 0))
        if tid == 0:
            self.log.append(Received(t_u, "text", (int(m.severity), text), t_m))
            return
        # a chunked text is logged at its first chunk's time and completed as the others come
        # (a lost last chunk leaves it partial, not missing)
        if seq == 0 or tid not in self._chunks:
            self._chunks[tid] = entry = Received(t_u, "text", (int(m.severity), ""), t_m)
            self.log.append(entry)
        entry = self._chunks[tid]
        entry.value = (entry.value[0], entry.value[1] + text)

    @property
    def texts(self) -> list[str]:
        return [r.value[1] for r in self.log if r.kind == "text"]

    @property
    def text_log(self) -> list[tuple[float, str]]:
        """(monotonic receive time, text) of every STATUSTEXT."""
        return [(r.t_mono, r.value[1]) for r in self.log if r.kind == "text"]

    def pump(self, timeout_s: float, until: Callable[[], bool] | None = None, alive=None) -> bool:
        """Receive for up to ``timeout_s`` (select on the socket, no sleeping past a datagram);
        True as soon as ``until()`` holds, False at the timeout or when ``alive()`` fails."""
        end = time.monotonic() + timeout_s
        fd = self.link.transport.fileno()
        while True:
            self.poll()
            if until is not None and until():
                return True
            if alive is not None and not alive():
                return False
            left = end - time.monotonic()
            if left <= 0:
                return False
            select.select([fd], [], [], min(left, 0.02))

    def wait_for(self, states: set[State], timeout_s: float, alive=None) -> State | None:
        """The companion's state once it is one of ``states``; None after ``timeout_s`` or when
        ``alive()`` fails first."""
        ok = self.pump(timeout_s, lambda: self.state in states, alive)
        return self.state if ok else None

    # -- sending --------------------------------------------------------------------------------
    def send(self, name: str) -> float:
        """Send an operator command (``OPERATOR_COMMANDS``) to the companion; its unix send time."""
        command, params = command_long(name)
        peer = self.link.params.peer
        t = time.time()
        self.link.send_command_long(
            command, params, target_system=peer.system_id, target_component=peer.component_id
        )
        self.sent.append((t, name))
        return t

    def command(self, name: str, timeout_s: float = 2.0, settle_s: float = 0.05) -> tuple[bool, str]:
        """Send an operator command and wait for its COMMAND_ACK: (accepted, the texts that came
        meanwhile and within ``settle_s`` after the ACK, joined by "; ")."""
        command, _ = command_long(name)
        n_texts, n_acks = len(self.texts), len(self.acks)
        self.send(name)

        def acked() -> bool:
            return any(c == command for _, c, _ in self.acks[n_acks:])

        if not self.pump(timeout_s, acked):
            return False, f"no answer from the companion within {timeout_s:g} s"
        ok = next(r for _, c, r in self.acks[n_acks:] if c == command) == dialect.MAV_RESULT_ACCEPTED
        self.pump(settle_s)
        texts = self.texts[n_texts:]
        return ok, "; ".join(texts) or ("accepted" if ok else "refused")

    # -- what was received ----------------------------------------------------------------------
    def transitions(self) -> list[tuple[float, str, str, str]]:
        """(unix receive time, from, to, text) of every state-change STATUSTEXT."""
        out = []
        for r in self.log:
            if r.kind == "text" and (mt := _TRANSITION.match(r.value[1])):
                out.append((r.t_unix, mt.group(1), mt.group(2), r.value[1]))
        return out

    def seen(self, to: str) -> bool:
        """A state-change text to state ``to`` (its value, e.g. "land") has come."""
        return any(b == to for _, _, b, _ in self.transitions())

    def close(self) -> None:
        self.link.close()
