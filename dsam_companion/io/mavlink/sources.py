"""The receive side of :class:`~dsam_companion.io.mavlink.MavlinkLink`: who may act through the
link. Frames the codec accepted pass the source allowlist (``peer.allowed_system_ids``, never
our own system+component id); UDP datagrams are parsed one by one within the per-poll budget,
the reply peer's first, and the reply peer is learnt only from datagrams that carried an
accepted frame from an allowed source (sticky while it is alive). The package docstring of
:mod:`dsam_companion.io.mavlink` has the whole policy.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..dialect.generated import dsam as dialect
from .framing import _mavlink1_heartbeat_source
from .messages import MAVLink_message

if TYPE_CHECKING:
    from ...config.link import LinkParams
    from .codec import MavlinkCodec

_COMMAND_IDS = frozenset((dialect.MAVLINK_MSG_ID_COMMAND_LONG, dialect.MAVLINK_MSG_ID_COMMAND_INT))


class _SourcePolicy:
    """Mixin of :class:`~dsam_companion.io.mavlink.MavlinkLink` (which sets these attributes
    and provides ``_handle_timesync``): the source allowlist, the UDP budget and the reply peer."""

    params: LinkParams
    codec: MavlinkCodec
    transport: Any
    tlog: Any
    peer_heartbeat: MAVLink_message | None
    reply_peer: tuple[str, int] | None

    def _handle_timesync(self, m: MAVLink_message, now: int, send_now: bool = True) -> None:
        raise NotImplementedError

    def _is_peer(self, m: MAVLink_message) -> bool:
        p = self.params.peer
        return m.get_srcSystem() == p.system_id and (
            p.component_id == 0 or m.get_srcComponent() == p.component_id
        )

    def _poll_datagrams(
        self, read_datagrams: Callable[..., list], now: int, service: bool, out: list[MAVLink_message]
    ) -> None:
        """Parse each datagram on its own, within the budget, the reply peer's first. Every queued
        datagram is read (the socket's receive buffer bounds how many), so what is over the
        budget is dropped here instead of filling the kernel's queue and pushing out genuine
        frames that arrive later."""
        got = read_datagrams()
        if not got:
            return
        if self._learn_reply:
            reply = self.reply_peer
            if reply is not None and got[0][1] != reply:
                got = [d for d in got if d[1] == reply] + [d for d in got if d[1] != reply]
        else:
            fixed = getattr(self.transport, "remote", None)
            if fixed is not None:
                n = len(got)
                got = [d for d in got if d[1] == fixed]
                self.foreign_address += n - len(got)
        n_left, b_left = self._max_dg, self._max_bytes
        first_rx: float | None = None
        codec = self.codec
        for data, addr, t_rx in got:
            size = len(data)
            if n_left <= 0 or size > b_left:
                self.shed_datagrams += 1
                self.shed_bytes += size
                continue
            n_left -= 1
            b_left -= size
            n = len(out)
            good = self._admit(codec.feed_datagram(data), now, service, out)
            if not good and self._learn_reply and not codec.signing_enabled:
                # discovery: a ground station that starts in MAVLink 1 (MAVProxy, mavutil) and
                # switches to MAVLink 2 once it hears us: its HEARTBEAT teaches the reply peer
                # (it is still dropped: we speak MAVLink 2 only)
                good = _mavlink1_heartbeat_source(data) in self._allowed
            if good:
                if first_rx is None and len(out) > n:
                    first_rx = t_rx
                if self._learn_reply:
                    self._note_reply_candidate(addr, now)
            elif first_rx is None and len(out) > n:
                first_rx = t_rx
        if first_rx is not None:
            self._rx_time_s = first_rx

    def _note_reply_candidate(self, addr: tuple[str, int], now: int) -> None:
        """``addr`` sent an accepted frame from an allowed source: it becomes the reply peer if
        there is none, or if the current one has been silent for ``heartbeat_timeout_s``."""
        if addr == self.reply_peer:
            self._reply_last_ns = now
            return
        if self.reply_peer is None or (
            self._reply_last_ns is not None and now - self._reply_last_ns > self._hb_timeout_ns
        ):
            self.reply_peer = addr
            self._reply_last_ns = now
            self.reply_peer_changes += 1
            self.transport.remote = addr  # type: ignore[attr-defined]

    def _admit(
        self, msgs: list[MAVLink_message], now: int, service: bool, out: list[MAVLink_message]
    ) -> bool:
        """Apply the source policy to frames the codec accepted; log, handle and return the rest
        (into ``out``). True if one of them may teach the reply peer (signed, with signing on)."""
        if not msgs:
            return False
        signing = self.codec.signing_enabled
        allowed, own = self._allowed, self._own
        tlog = self.tlog
        t_us = int(time.time() * 1e6) if tlog is not None else 0
        good = False
        for m in msgs:
            src = m.get_srcSystem()
            if src == own[0] and m.get_srcComponent() == own[1]:
                self.own_id_spoof += 1
                continue
            if src not in allowed:
                self.foreign_source += 1
                continue
            if tlog is not None:
                tlog.write_frame(bytes(m.get_msgbuf()), t_us)
            signed = m._signed
            if signed or not signing:
                good = True
            mid = m.get_msgId()
            if signed and mid in _COMMAND_IDS:
                self._command_arrived = True
            if self._is_peer(m) and (signed or not signing):
                if self._last_peer_frame_ns is None:
                    self._hb_ref_ns = now  # the heartbeat timeout runs from the first frame
                self._last_peer_frame_ns = now
                if mid == dialect.MAVLINK_MSG_ID_HEARTBEAT:
                    self._hb_ref_ns = now
                    self.peer_heartbeat = m
            if mid == dialect.MAVLINK_MSG_ID_TIMESYNC:
                self._handle_timesync(m, now, service)
                continue
            out.append(m)
        return good
