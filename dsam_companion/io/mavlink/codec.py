"""The transport-free MAVLink 2 codec (:class:`MavlinkCodec`): ``feed`` for a byte stream,
``feed_datagram`` for one UDP datagram (with its pre-filter), ``encode`` for outgoing frames.
Its policies (resynchronisation, lookahead, MAVLink 2 only, the sequence check and restart
policy, signing) are described in the package docstring of :mod:`dsam_companion.io.mavlink`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from ..dialect.generated import dsam as dialect
from .framing import (
    _MAGIC_V1,
    _MAGIC_V2,
    _MAX_PAYLOAD,
    _SIGNED,
    ParserStats,
    _complete_valid_frame,
    _crc_consistent_with_some_extra,
)
from .messages import MAVLink_message
from .signing import _DsamMAVLink, signing_timestamp_now


class MavlinkCodec:
    """Transport-free MAVLink 2 encoder/parser for the DSAM dialect.

    ``feed(data)`` returns the accepted messages (pymavlink message objects; ``get_signed()``
    tells whether a frame was signed and verified) and never raises; ``encode(msg)`` returns
    the frame bytes (signed when a key is set) and advances the sequence number.
    """

    def __init__(
        self,
        src_system: int,
        src_component: int,
        *,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        accept_unsigned: Iterable[str] = ("HEARTBEAT", "RADIO_STATUS"),
        reorder_window: int = 16,
    ) -> None:
        if not 0 <= reorder_window <= 127:
            raise ValueError(f"reorder_window must be in 0..127, got {reorder_window}")
        self.mav = _DsamMAVLink(None, src_system, src_component)
        self.mav.robust_parsing = True
        self.stats = ParserStats()
        self.reorder_window = reorder_window
        self._last_seq: dict[tuple, int] = {}
        self._seq_probe: dict[tuple, int] = {}  # a sender's last late/duplicate sequence number
        self._unsigned_ids: frozenset[int] = frozenset()
        self.signing_enabled = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
            ids = []
            for name in accept_unsigned:
                mid = getattr(dialect, f"MAVLINK_MSG_ID_{name}", None)
                if mid is None:
                    raise ValueError(f"accept_unsigned: unknown message {name!r}")
                ids.append(mid)
            self._unsigned_ids = frozenset(ids)
            s = self.mav.signing
            s.secret_key = bytes(signing_key)
            s.sign_outgoing = True
            s.link_id = signing_link_id
            s.timestamp = signing_timestamp_now()
            s.allow_unsigned_callback = self._allow_unsigned
        self.frames_sent = 0
        self.bytes_sent = 0

    # -- encoding -------------------------------------------------------------------------
    def encode(self, msg: MAVLink_message) -> bytes:
        mav = self.mav
        if self.signing_enabled:
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.frames_sent += 1
        self.bytes_sent += len(buf)
        return buf

    # -- parsing --------------------------------------------------------------------------
    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        return msg_id in self._unsigned_ids

    @property
    def pending_bytes(self) -> int:
        return self.mav.buf_len()

    def reset_sequence(self, system: int | None = None, component: int | None = None) -> None:
        """Forget the last sequence numbers of one sender (``component=None``: every component of
        ``system``; ``system=None``: everyone); its next frame is a new baseline."""
        for table in (self._last_seq, self._seq_probe):
            for k in list(table):
                if system is None or (k[0] == system and (component is None or k[1] == component)):
                    del table[k]

    # -- signing timestamps across restarts -----------------------------------------------
    def signing_timestamps(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        """Our outgoing signing timestamp (the next one is larger) and the last verified
        timestamp of every incoming stream, keyed (link_id, system, component)."""
        s = self.mav.signing
        return int(s.timestamp), {tuple(int(v) for v in k): int(t) for k, t in s.stream_timestamps.items()}

    def restore_signing_timestamps(
        self, outgoing: int, streams: dict[tuple[int, int, int], int], floor: int | None = None
    ) -> None:
        """Continue after a restart: our next outgoing timestamp exceeds ``outgoing``, every known
        stream must exceed its stored timestamp, and a stream not in ``streams`` must exceed
        ``floor`` (default: the largest stored stream timestamp)."""
        if not self.signing_enabled:
            raise RuntimeError("signing is off: no timestamps to restore")
        s = self.mav.signing
        s.timestamp = max(int(s.timestamp), int(outgoing) + 1)
        for k, t in streams.items():
            s.stream_timestamps[k] = max(int(t), s.stream_timestamps.get(k, 0))
        if floor is None:
            floor = max(streams.values(), default=0)
        self.mav.new_stream_floor = max(self.mav.new_stream_floor, int(floor))

    def _resync(self, frame: bytes | bytearray) -> None:
        """Drop the start byte of ``frame`` and put the rest back in front of the buffer."""
        mav = self.mav
        rest = mav.buf[mav.buf_index :]
        mav.buf = bytearray(frame[1:]) + rest
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2
        self.stats.bytes_dropped += 1

    def feed(self, data: bytes | bytearray | memoryview) -> list[MAVLink_message]:
        """Parse ``data`` (any split of the byte stream); returns the accepted messages."""
        st = self.stats
        st.bytes_in += len(data)
        out: list[MAVLink_message] = []
        mav = self.mav
        chunk: bytes | bytearray | memoryview = data
        while True:
            mav.sig_failure = None
            try:
                m = mav.parse_char(chunk)
            except Exception:  # pymavlink must not take the link down; count and resync
                st.internal_errors += 1
                n = mav.buf_len()
                mav.buf = bytearray()
                mav.buf_index = 0
                mav.expected_length = dialect.HEADER_LEN_V1 + 2
                st.bytes_dropped += n
                return out
            chunk = b""
            if m is None:
                if self._lookahead():
                    continue
                return out
            self._classify(m, out)
            if not mav.buf_len():  # the common case: the data held whole frames only
                return out

    def feed_datagram(self, data: bytes | bytearray | memoryview) -> list[MAVLink_message]:
        """Parse one datagram on its own (MAVLink over UDP carries whole frames); returns the
        accepted messages and never raises. Only the slices the pre-filter finds (see the package
        docstring) reach pymavlink; everything else is dropped as garbage and nothing is left
        pending. Bytes a previous :meth:`feed` left pending are dropped first."""
        st = self.stats
        mav = self.mav
        if mav.buf_len():  # a stream's partial frame cannot continue in a datagram
            st.bytes_dropped += mav.buf_len()
            self._clear_buffer()
        data = bytes(data)
        n = len(data)
        st.bytes_in += n
        st.datagrams_in += 1
        out: list[MAVLink_message] = []
        sizes = _MAX_PAYLOAD
        i = 0  # bytes before i are accounted for
        j = data.find(b"\xfd")
        while 0 <= j <= n - 12:
            plen = data[j + 1]
            flags = data[j + 2]
            if flags > 1 or not 0 < plen <= sizes.get(
                data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16), 0
            ):
                j = data.find(b"\xfd", j + 1)
                continue
            total = 12 + plen + (13 if flags else 0)
            if j + total > n:  # a (claimed) frame cut by the end of the datagram
                st.datagram_truncated += 1
                j = data.find(b"\xfd", j + 1)
                continue
            if j > i:
                st.garbage_runs += 1
                st.bytes_dropped += j - i
            done = st.bytes_accepted + st.bytes_dropped
            mav.buf = bytearray(data[j : j + total])
            mav.buf_index = 0
            mav.expected_length = dialect.HEADER_LEN_V1 + 2
            mav.sig_failure = None
            try:
                m = mav.parse_char(b"")
            except Exception:  # pymavlink must not take the link down
                st.internal_errors += 1
                m = None
            if m is not None:
                self._classify(m, out)
            self._clear_buffer()  # what a resync put back is rescanned from the datagram itself
            used = st.bytes_accepted + st.bytes_dropped - done
            if used <= 0:  # pymavlink took nothing: drop the start byte
                st.malformed += 1
                st.bytes_dropped += 1
                used = 1
            i = j + used
            j = data.find(b"\xfd", i)
        if i < n:
            st.garbage_runs += 1
            st.bytes_dropped += n - i
        return out

    def _clear_buffer(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = dialect.HEADER_LEN_V1 + 2

    def _lookahead(self) -> bool:
        """The parser waits for the rest of a frame. If a complete frame of a known message
        with a valid CRC already follows inside the bytes it is waiting on, the frame being
        waited for was cut short (or its start byte was not one): resynchronise now instead of
        holding the good frame back until enough further bytes arrive."""
        mav = self.mav
        buf, start = mav.buf, mav.buf_index
        n = len(buf)
        if n - start < 12 or buf[start] not in (_MAGIC_V2, _MAGIC_V1):
            return False
        j = start + 1
        while j < n:
            j = buf.find(b"\xfd", j)  # MAVLink 2 candidates only (see _classify on MAVLink 1)
            if j < 0:
                return False
            if _complete_valid_frame(buf, j, n):
                self.stats.truncated += 1
                self.stats.bytes_dropped += 1  # drop the start byte; the rest is rescanned
                mav.buf_index = start + 1
                mav.expected_length = dialect.HEADER_LEN_V1 + 2
                return True
            j += 1
        return False

    def _classify(self, m: MAVLink_message, out: list[MAVLink_message]) -> None:
        """Count what pymavlink returned and append it to ``out`` if it is accepted."""
        if isinstance(m, (dialect.MAVLink_bad_data, dialect.MAVLink_unknown)):
            self._reject(m)
            return
        st = self.stats
        frame = m._msgbuf
        if frame[0] == _MAGIC_V1:
            # We speak MAVLink 2 only. A MAVLink 1 frame's boundary is not trusted either: its
            # 1-byte message ids are nearly all known, so random bytes after a 0xFE pass its
            # CRC-16 far more often than a MAVLink 2 header with its sparse 3-byte ids does.
            st.mavlink1 += 1
            self._resync(frame)
            return
        if not self._sequence_admits(m, frame):
            return
        if self.signing_enabled and not m._signed:
            st.unsigned_accepted += 1
        st.frames_accepted += 1
        st.bytes_accepted += len(frame)
        out.append(m)

    def _reject(self, m: MAVLink_message) -> None:
        """A frame pymavlink refused (unknown id, bad prefix, signature, CRC, malformed): count
        it and drop it, or resynchronise where its boundary is not trusted."""
        st = self.stats
        if isinstance(m, dialect.MAVLink_unknown):
            frame = m._msgbuf
            if _crc_consistent_with_some_extra(frame):
                st.unknown_id += 1
            else:
                st.bad_crc += 1
            self._resync(frame)
            return
        reason = m.reason
        data = m.data
        if reason == "Bad prefix":
            st.garbage_runs += 1
            st.bytes_dropped += len(data)
        elif reason == "Invalid signature":
            self._reject_signature(data)
        elif reason.startswith("invalid MAVLink CRC"):
            st.bad_crc += 1
            self._resync(data)
        else:
            st.malformed += 1
            self._resync(data)

    def _reject_signature(self, data: bytes | bytearray) -> None:
        """A frame whose signature check failed: say why (``sig_failure``) and drop it whole,
        or resynchronise when its boundary is not trusted."""
        st = self.stats
        why = self.mav.sig_failure
        if data[0] == _MAGIC_V1:  # MAVLink 1 cannot be signed; see _classify
            st.mavlink1 += 1
            self._resync(data)
            return
        if not (data[0] == _MAGIC_V2 and data[2] & _SIGNED):
            st.unsigned_rejected += 1
        elif why == "replayed":
            st.replayed += 1
        elif why == "stale_stream":
            st.stale_stream += 1
        else:
            # The CRC does not cover the 13-byte signature block, so a frame whose
            # signature does not verify may have been cut short and be eating the next
            # frame: its boundary is not trusted.
            st.bad_signature += 1
            self._resync(data)
            return
        st.bytes_dropped += len(data)

    def _sequence_admits(self, m: MAVLink_message, frame: bytes | bytearray) -> bool:
        """The sequence check and restart policy (package docstring) for an intact MAVLink 2
        frame; a refused frame is counted (``duplicate`` / ``late``) and dropped whole."""
        st = self.stats
        hdr = m._header
        # With signing on, unsigned frames (HEARTBEAT, RADIO_STATUS) are sequenced apart from
        # signed ones, so a spoofed unsigned frame cannot make the genuine stream look late.
        key = (
            (hdr.srcSystem, hdr.srcComponent, m._signed)
            if self.signing_enabled
            else (hdr.srcSystem, hdr.srcComponent)
        )
        last = self._last_seq.get(key)
        if last is not None:
            d = (hdr.seq - last) % 256
            if d == 0 or d >= 256 - self.reorder_window:  # duplicate or late
                probe = self._seq_probe.pop(key, None)
                if m._signed or (probe is not None and (hdr.seq - probe) % 256 == 1):
                    st.sequence_restarts += 1  # re-baselined here (package docstring: restart policy)
                else:
                    self._seq_probe[key] = hdr.seq
                    if d == 0:
                        st.duplicate += 1
                    else:
                        st.late += 1
                    st.bytes_dropped += len(frame)
                    return False
            else:
                if self._seq_probe:
                    self._seq_probe.pop(key, None)
                if d > 1:
                    st.seq_gaps += 1
                    st.frames_lost += d - 1
        self._last_seq[key] = hdr.seq
        return True
