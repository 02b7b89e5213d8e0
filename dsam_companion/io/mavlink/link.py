"""The MAVLink link: :class:`MavlinkLink`, a :class:`~.codec.MavlinkCodec` on a transport,
configured by a ``params/link`` file (heartbeats, link-loss state, TIMESYNC, the ``send_*``
API, source policy, persistent signing timestamps and an optional tlog)."""

from __future__ import annotations

import enum
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from ...config.link import LinkParams, load_signing_key
from ..dialect.generated import dsam as dialect
from .codec import MavlinkCodec
from .messages import MAVLink_message
from .sending import _Sender
from .signing import restore_timestamp_file, timestamp_state, write_timestamp_file
from .sources import _SourcePolicy
from .timesync import TimesyncEstimator
from .transport import Transport, open_transport


class LinkState(enum.Enum):
    WAITING = "waiting"  # nothing heard from the peer yet
    ALIVE = "alive"
    LOST = "lost"  # heard before, silent for longer than a timeout


class FrameSink(Protocol):
    def write_frame(self, frame: bytes, t_unix_us: int | None = None) -> None: ...


@dataclass
class LinkStats:
    parser: dict[str, int]
    frames_sent: int
    bytes_sent: int
    tx_failed: int
    link_lost_events: int
    timesync_accepted: int
    timesync_rejected: int
    timesync_requests_answered: int
    state: str
    # source policy: frames the codec accepted that the link dropped (never returned, never logged)
    foreign_source: int = 0  # source system not in peer.allowed_system_ids
    own_id_spoof: int = 0  # claimed our own system and component id
    # UDP datagrams
    foreign_address: int = 0  # from another address than transport.udp_remote: dropped unparsed
    shed_datagrams: int = 0  # over the per-poll budget: read and dropped
    shed_bytes: int = 0
    reply_peer_changes: int = 0  # the reply address was learnt or moved
    sequence_restarts: int = 0  # = parser["sequence_restarts"]
    # signing timestamps on disk
    signing_persists: int = 0
    signing_persist_errors: int = 0


class MavlinkLink(_SourcePolicy, _Sender):
    """A MAVLink 2 link configured by a :class:`LinkParams` (``params/link/*.toml``).

    ``poll()`` is non-blocking: it reads what the transport has, parses it, answers TIMESYNC
    requests, feeds TIMESYNC responses to :attr:`timesync`, sends the heartbeat and TIMESYNC
    requests when due, and returns the other accepted messages (TIMESYNC is consumed).

    Sources: only frames whose source system is in ``peer.allowed_system_ids`` (empty: the
    peer's system) are returned; with signing on only signed ones, except the
    ``accept_unsigned`` messages. Frames from other systems (``foreign_source``) and frames
    claiming our own system+component id (``own_id_spoof``) are counted and dropped, never
    returned and never written to the tlog. On UDP every datagram is parsed on its own, within
    the per-poll budget, and the reply peer is learnt and kept as the package docstring says.

    Liveness: a frame from the peer (``peer.system_id``/``component_id``; component 0 = any)
    refreshes the link; with signing on, only signed frames do (an unsigned HEARTBEAT is
    delivered but proves nothing). :attr:`state` is LOST when no peer frame arrived for
    ``timing.frame_timeout_s`` or no peer HEARTBEAT for ``timing.heartbeat_timeout_s``.

    Signing timestamps persist in ``signing.timestamp_file`` (restored here; an unreadable file
    raises :class:`ParameterError` naming it). A failed write is counted in
    ``signing_persist_errors`` and never raises. Writes are atomic (temporary file, then
    ``os.replace``; mode 0600): a crash never leaves a half-written file.

    ``clock_ns`` is our clock (monotonic by default; the SITL passes its simulated clock). It
    times the heartbeats, the link-loss timeouts and TIMESYNC.
    """

    def __init__(
        self,
        params: LinkParams,
        transport: Transport | None = None,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        tlog: FrameSink | None = None,
    ) -> None:
        self.params = params
        key = None
        if params.signing_enabled:
            path = params.key_path()
            assert path is not None
            key = load_signing_key(path)  # raises ParameterError naming the file and the rule
        self.codec = MavlinkCodec(
            params.identity.system_id,
            params.identity.component_id,
            signing_key=key,
            signing_link_id=params.signing.link_id,
            accept_unsigned=params.signing.accept_unsigned,
            reorder_window=params.parser.reorder_window,
        )
        self.transport = transport if transport is not None else open_transport(params)
        self.clock_ns = clock_ns
        self.tlog = tlog
        ts = params.timesync
        self.timesync = TimesyncEstimator(ts.window, ts.best_of, int(ts.max_rtt_s * 1e9), ts.min_samples)
        tm = params.timing
        self._hb_period_ns = int(1e9 / tm.heartbeat_rate_hz)
        self._ts_period_ns = int(1e9 / tm.timesync_rate_hz) if tm.timesync_rate_hz > 0 else None
        self._frame_timeout_ns = int(tm.frame_timeout_s * 1e9)
        self._hb_timeout_ns = int(tm.heartbeat_timeout_s * 1e9)
        self._next_hb_ns: int | None = None
        self._next_ts_ns: int | None = None
        self._ts_outstanding: deque[int] = deque(maxlen=16)
        self._last_peer_frame_ns: int | None = None
        self._hb_ref_ns: int | None = None  # last peer HEARTBEAT (or first frame if none yet)
        self._was_lost = False
        self.link_lost_events = 0
        self.tx_failed = 0
        self.timesync_requests_answered = 0
        self.peer_heartbeat: MAVLink_message | None = None
        ident = params.identity
        self._hb_type = getattr(dialect, ident.mav_type)
        self._hb_autopilot = getattr(dialect, ident.autopilot)
        self.base_mode = 0
        self.custom_mode = 0
        self.system_status = dialect.MAV_STATE_STANDBY
        self._statustext_id = 0
        self._batch: list[bytes] | None = None
        self._held_answers: list[MAVLink_message] = []
        self._command_arrived = False
        # sources
        self._allowed = params.peer.allowed_sources
        self._own = (ident.system_id, ident.component_id)
        self.foreign_source = 0
        self.own_id_spoof = 0
        # UDP: reply peer and budget
        self._learn_reply = getattr(self.transport, "remote", False) is None
        self.reply_peer: tuple[str, int] | None = None
        self._reply_last_ns: int | None = None
        self.reply_peer_changes = 0
        self.foreign_address = 0
        self.shed_datagrams = 0
        self.shed_bytes = 0
        self._max_dg = params.parser.max_datagrams_per_poll
        self._max_bytes = params.parser.max_bytes_per_poll
        self._rx_time_s: float | None = None
        # signing timestamps on disk
        self.signing_persists = 0
        self.signing_persist_errors = 0
        self._ts_path = params.timestamp_path() if key is not None else None
        self._persist_period_ns = int(params.signing.persist_period_s * 1e9)
        self._next_persist_ns: int | None = None
        self._persisted: tuple | None = None
        if self._ts_path is not None:
            self._restore_signing_timestamps(self._ts_path)

    @property
    def rx_time_monotonic_s(self) -> float | None:
        """When the first frame of the last non-empty ``poll`` arrived (monotonic clock, s): the
        transport's receive timestamp (the kernel's for UDP), None if it has none."""
        if self._rx_time_s is not None:
            return self._rx_time_s
        return getattr(self.transport, "rx_time_monotonic_s", None)

    def poll(self, *, service: bool = True) -> list[MAVLink_message]:
        """Read, parse and return the accepted messages. ``service=False`` (a control loop that
        answers a sensor frame first): TIMESYNC answers are queued (stamped now, when the request
        is handled) and the heartbeat/TIMESYNC requests are not sent until :meth:`service`. The
        delay d before a queued answer goes out biases the peer's offset estimate by d/2 at most
        (its minimum-RTT filter prefers the least delayed)."""
        now = self.clock_ns()
        out: list[MAVLink_message] = []
        self._command_arrived = False
        read_datagrams = getattr(self.transport, "read_datagrams", None)
        if read_datagrams is not None:
            self._poll_datagrams(read_datagrams, now, service, out)
        else:
            data = self.transport.read()
            if data:
                n = len(out)
                self._admit(self.codec.feed(data), now, service, out)
                if len(out) > n:
                    self._rx_time_s = getattr(self.transport, "rx_time_monotonic_s", None)
        if self._command_arrived:
            self._persist_signing()  # before the command is acted on
        if service:
            self._housekeeping(now)
        return out

    def service(self) -> None:
        """Send what ``poll(service=False)`` held back: TIMESYNC answers, heartbeat, TIMESYNC
        requests when due."""
        answers, self._held_answers = self._held_answers, []
        for msg in answers:
            self.send(msg)
        self._housekeeping(self.clock_ns())

    def _handle_timesync(self, m: MAVLink_message, now: int, send_now: bool = True) -> None:
        if m.tc1 == 0:  # a request: answer with our clock, mirror ts1
            self.timesync_requests_answered += 1
            answer = dialect.MAVLink_timesync_message(max(1, self.clock_ns()), m.ts1)
            if send_now:
                self.send(answer)
            else:
                self._held_answers.append(answer)
            return
        if self._is_peer(m) and m.ts1 in self._ts_outstanding:
            self._ts_outstanding.remove(m.ts1)
            self.timesync.add(m.ts1, m.tc1, now)

    def _housekeeping(self, now: int) -> None:
        if self._ts_path is not None:
            if self._next_persist_ns is None:
                self._next_persist_ns = now + self._persist_period_ns
            elif now >= self._next_persist_ns:
                self._persist_signing()
                self._next_persist_ns = now + self._persist_period_ns
        if self._next_hb_ns is None or now >= self._next_hb_ns:
            self.send_heartbeat()
            self._next_hb_ns = now + self._hb_period_ns
        if self._ts_period_ns is not None and (self._next_ts_ns is None or now >= self._next_ts_ns):
            t0 = self.clock_ns()
            self._ts_outstanding.append(t0)
            self.send(dialect.MAVLink_timesync_message(0, t0))
            self._next_ts_ns = now + self._ts_period_ns
        lost = self._state(now) is LinkState.LOST
        if lost and not self._was_lost:
            self.link_lost_events += 1
            p = self.params.peer
            self.codec.reset_sequence(p.system_id, p.component_id or None)
        self._was_lost = lost

    def _state(self, now: int) -> LinkState:
        if self._last_peer_frame_ns is None:
            return LinkState.WAITING
        if now - self._last_peer_frame_ns > self._frame_timeout_ns:
            return LinkState.LOST
        if self._hb_ref_ns is not None and now - self._hb_ref_ns > self._hb_timeout_ns:
            return LinkState.LOST
        return LinkState.ALIVE

    @property
    def state(self) -> LinkState:
        return self._state(self.clock_ns())

    @property
    def stats(self) -> LinkStats:
        return LinkStats(
            parser=self.codec.stats.as_dict(),
            frames_sent=self.codec.frames_sent,
            bytes_sent=self.codec.bytes_sent,
            tx_failed=self.tx_failed,
            link_lost_events=self.link_lost_events,
            timesync_accepted=self.timesync.accepted,
            timesync_rejected=self.timesync.rejected,
            timesync_requests_answered=self.timesync_requests_answered,
            state=self.state.value,
            foreign_source=self.foreign_source,
            own_id_spoof=self.own_id_spoof,
            foreign_address=self.foreign_address,
            shed_datagrams=self.shed_datagrams,
            shed_bytes=self.shed_bytes,
            reply_peer_changes=self.reply_peer_changes,
            sequence_restarts=self.codec.stats.sequence_restarts,
            signing_persists=self.signing_persists,
            signing_persist_errors=self.signing_persist_errors,
        )

    # -- signing timestamps on disk -------------------------------------------------------
    def _restore_signing_timestamps(self, path: Path) -> None:
        restore_timestamp_file(self.codec, path)

    def _persist_signing(self) -> bool:
        """Write the signing timestamps now (atomically, mode 0600) if they changed; never raises."""
        path = self._ts_path
        if path is None:
            return False
        try:
            state = timestamp_state(self.codec)
            if state == self._persisted:
                return True
            write_timestamp_file(path, state)
        except Exception:  # a full or read-only disk must not take the link down
            self.signing_persist_errors += 1
            return False
        self._persisted = state
        self.signing_persists += 1
        return True

    def peer_time_to_local_ns(self, t_peer_ns: int) -> int:
        """A time on the peer's clock (ns) on ours, from the TIMESYNC estimate."""
        return self.timesync.peer_to_local_ns(t_peer_ns)

    def close(self) -> None:
        """Write the signing timestamps (if signing is on) and close the transport."""
        self._persist_signing()
        self.transport.close()
