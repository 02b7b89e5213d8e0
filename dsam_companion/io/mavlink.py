"""The MAVLink 2 link between companion and flight controller (and the SITL's emulator of it).

Layers, bottom up:

* :class:`MavlinkCodec` — transport-free: ``feed(bytes) -> [messages]`` and ``encode(message) ->
  bytes``, built on pymavlink's generated ``MAVLink`` class for the DSAM dialect (its
  ``parse_char`` with ``robust_parsing``, its CRC and its signing). It never raises on input:
  every byte fed is accounted for in :class:`ParserStats` as part of an accepted frame, dropped,
  or still pending (``bytes_in == bytes_accepted + bytes_dropped + pending_bytes``).
  What it adds to pymavlink:

  - *Resynchronisation*: pymavlink drops the whole claimed length of a frame whose CRC fails
    (a corrupted length byte or a truncated frame then swallows the good frames behind it).
    The codec drops only the start byte and rescans the rest. Frames of unknown message ids
    cannot be CRC-checked (no CRC_EXTRA), so their boundaries are not trusted either: the
    codec counts ``unknown_id`` when the CRC is consistent with some CRC_EXTRA (a plausible
    frame of a foreign dialect), else ``bad_crc``, and resynchronises the same way.
    *Lookahead*: while pymavlink waits for the rest of a frame whose (possibly corrupted)
    header claims more bytes than have arrived, a complete CRC-valid frame of a known message
    already inside those bytes means the awaited frame was cut short (``truncated``): the codec
    resynchronises at once instead of holding the good frame back. (A genuine frame that
    tunnels another complete MAVLink frame in its payload would be misread this way; our
    traffic does not tunnel frames.)
  - *MAVLink 2 only*: MAVLink 1 frames are counted (``mavlink1``) and dropped; their start
    byte is resynchronised like a bad CRC (random bytes after a 0xFE pass a MAVLink 1 CRC far
    more often than a MAVLink 2 one: 1-byte ids are nearly all known).
  - *Sequence check* per sender (system, component): a repeated sequence number is a
    ``duplicate``, one up to ``reorder_window`` behind the newest is ``late``; both are dropped.
    Gaps are counted (``seq_gaps`` events, ``frames_lost`` total) and the frame is accepted.
    *Restart policy*: a sender whose sequence jumps back (a late or duplicate frame) and whose
    next frame is exactly +1 of that frame has restarted (or the newest number was a spoofed
    jump): the second in-order frame becomes the new baseline and is accepted
    (``sequence_restarts``). A restarted peer so loses at most its first frame, and one spoofed
    frame with a sequence jump cannot lock the genuine stream out for more than one frame.
    With signing on, a signed frame that verified is accepted whatever its sequence number says
    (also counted ``sequence_restarts``): its timestamp, newer than the stream's last, is the
    replay protection, so a signed peer that restarts loses nothing.
  - *Datagrams* (:meth:`MavlinkCodec.feed_datagram`, what the link uses on UDP, where each
    datagram carries whole frames): each datagram is parsed on its own, so bytes of one sender
    never join another's frame. A pre-filter finds the candidate frames (a 0xFD start byte,
    incompat flags 0 or 1, a known message id, a payload length that id allows, the whole frame
    inside the datagram) with ``bytes.find`` and hands only those slices to the classification
    above; the bytes between are dropped as garbage and a header that claims more bytes than
    the datagram holds is ``datagram_truncated``. Nothing stays pending after a datagram.
    MAVLink 1 frames and frames of unknown ids are garbage on this path (``feed`` still counts
    them as ``mavlink1`` / ``unknown_id``).
  - *Signing* (when a key is given; a frame whose signature does not verify is resynchronised
    like a bad CRC, as the CRC does not cover the signature block): outgoing frames signed with a timestamp that tracks the wall
    clock (10 us units since 2015-01-01, as the MAVLink signing spec asks; pymavlink only adds
    1 per frame). Incoming signatures are verified *before* the per-stream timestamp is
    updated (pymavlink updates it first, so one forged frame with a future timestamp would
    lock out the genuine stream). Failures are classified: ``unsigned_rejected``,
    ``bad_signature``, ``replayed`` (timestamp not newer than the stream's last),
    ``stale_stream`` (a new stream more than 60 s behind our clock). Unsigned frames pass only
    if their message is in ``accept_unsigned`` (HEARTBEAT, RADIO_STATUS); they are counted as
    ``unsigned_accepted`` and carry ``get_signed() == False``. The timestamps can be exported
    and restored (:meth:`MavlinkCodec.signing_timestamps`, :meth:`~MavlinkCodec.restore_signing_timestamps`);
    a restored floor refuses, as ``replayed``, a new stream not newer than the newest stream
    timestamp the link had seen before it restarted.

* Transports: :class:`UdpTransport` and :class:`SerialTransport` (termios, raw 8N1, no
  dependency), both non-blocking ``read() -> bytes`` / ``write(bytes)``; UDP also reads
  datagram by datagram with each one's source address and arrival time (``read_datagrams``).

* :class:`MavlinkLink` — a codec on a transport, configured by a ``params/link`` file:
  heartbeats, link-loss state, TIMESYNC (answers requests, sends its own, filters the offset
  to the peer's clock), the ``send_*`` API and an optional tlog (:mod:`.log`). What it adds on
  top of the codec, so that no stranger can act through it:

  - *Source allowlist*: only frames from ``peer.allowed_system_ids`` (default: the peer's
    system) are returned; others are counted (``foreign_source``), and frames claiming our own
    system+component id (``own_id_spoof``) too; neither is written to the tlog.
  - *Reply peer* (UDP, ``transport.udp_remote = ''``): learnt only from a datagram that carried
    an accepted frame from an allowed source (signed, with signing on) and sticky: another
    address takes it only after the current one sent no such frame for
    ``timing.heartbeat_timeout_s`` (``reply_peer_changes``). With ``udp_remote`` set, datagrams
    from any other address are dropped unparsed (``foreign_address``).
  - *Bounded work*: a poll parses at most ``parser.max_datagrams_per_poll`` datagrams and
    ``parser.max_bytes_per_poll`` bytes, the reply peer's first, then the others in arrival
    order; the rest is read and dropped (``shed_datagrams``, ``shed_bytes``), never queued.
  - *Persistent signing timestamps* (``signing.timestamp_file``), restored at construction and
    written atomically every ``signing.persist_period_s``, at once after an accepted signed
    COMMAND_LONG/COMMAND_INT and at :meth:`~MavlinkLink.close`.

Wire conventions (see ``dialect/dsam.xml``): body frame B is FLU; rotor speeds travel as
unsigned 16-bit values in 0.1 rad/s; times on the flight controller's clock are ``uint32`` us
and wrap (:class:`SampleTimeUnwrapper`).
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import json
import math
import os
import socket
import struct
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..config.core import ParameterError
from ..config.link import LinkParams, load_signing_key
from .dialect.generated import dsam as dialect

MAVLink_message = dialect.MAVLink_message

DECIRAD_PER_RAD = 10.0
ROTOR_SPEED_MAX_RAD_S = 65534 / DECIRAD_PER_RAD  # 65535 (UINT16_MAX) is reserved for "invalid"
ROTOR_SPEED_INVALID = 65535
UINT32_WRAP = 1 << 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink signing timestamp epoch
SIGNING_NEW_STREAM_MAX_AGE_10US = 60 * 100_000  # a new stream may be at most 60 s behind us
_MAGIC_V1 = dialect.PROTOCOL_MARKER_V1
_MAGIC_V2 = dialect.PROTOCOL_MARKER_V2
_SIGNED = dialect.MAVLINK_IFLAG_SIGNED

MSG_ID_ROTOR_SPEED_CMD = dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD
MSG_ID_JOINT_POSITION_CMD = dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD
MSG_ID_SENSOR = dialect.MAVLINK_MSG_ID_DSAM_SENSOR
MSG_ID_CONTROLLER_STATUS = dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS


class NonFiniteCommandError(ValueError):
    """A command holds NaN or Inf; nothing was sent."""


def signing_timestamp_now() -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01 UTC."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


# --------------------------------------------------------------------------------------------
# Message construction and decoding (pure functions)
# --------------------------------------------------------------------------------------------
def _finite(name: str, values: Any, n: int) -> list[float]:
    """``values`` as ``n`` finite Python floats (plain lists, fast for these tiny vectors)."""
    if isinstance(values, np.ndarray):
        if values.shape != (n,):
            raise ValueError(f"{name} must have {n} elements, got shape {values.shape}")
        vals = values.tolist()
    else:
        try:
            vals = [float(v) for v in values]
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be {n} numbers, got {values!r}") from None
        if len(vals) != n:
            raise ValueError(f"{name} must have {n} elements, got {len(vals)}")
    for v in vals:
        if not math.isfinite(v):
            raise NonFiniteCommandError(f"{name} holds a non-finite value: {vals}")
    return vals


def rad_s_to_decirad_s(rotor_speed_rad_s: Any) -> list[int]:
    """Rotor speeds rad/s -> wire units (0.1 rad/s), rounded and clipped to [0, 6553.4 rad/s].
    Raises :class:`NonFiniteCommandError` on NaN/Inf."""
    return [
        min(max(round(v * DECIRAD_PER_RAD), 0), 65534)
        for v in _finite("rotor_speed_rad_s", rotor_speed_rad_s, 4)
    ]


def decirad_s_to_rad_s(values: Sequence[int]) -> np.ndarray:
    """Wire units (0.1 rad/s) -> rad/s; the reserved value 65535 becomes NaN."""
    return np.array([math.nan if v == ROTOR_SPEED_INVALID else v / DECIRAD_PER_RAD for v in values])


def rotor_speed_cmd(
    target_system: int, target_component: int, sample_time_us: int, rotor_speed_rad_s: Any
) -> MAVLink_message:
    return dialect.MAVLink_dsam_rotor_speed_cmd_message(
        target_system,
        target_component,
        int(sample_time_us) % UINT32_WRAP,
        rad_s_to_decirad_s(rotor_speed_rad_s),
    )


def joint_position_cmd(
    target_system: int, target_component: int, sample_time_us: int, joint_pos_rad: Any
) -> MAVLink_message:
    q = _finite("joint_pos_rad", joint_pos_rad, 2)
    return dialect.MAVLink_dsam_joint_position_cmd_message(
        target_system, target_component, int(sample_time_us) % UINT32_WRAP, q
    )


def sensor_msg(
    sample_time_us: int,
    gyro_body_rad_s: Any,
    specific_force_body_m_s2: Any,
    rotor_speed_rad_s: Any,
    joint_angle_rad: Any,
    status_flags: int = 0,
) -> MAVLink_message:
    """A DSAM_SENSOR frame (flight controller / SITL side). Non-finite rotor speeds are sent as
    the reserved 'invalid' value; non-finite IMU or joint values are refused."""
    w = np.asarray(rotor_speed_rad_s, dtype=float).reshape(-1)
    if w.shape != (4,):
        raise ValueError(f"rotor_speed_rad_s must have 4 elements, got shape {np.shape(rotor_speed_rad_s)}")
    wire_w = [
        ROTOR_SPEED_INVALID if not math.isfinite(v) else int(min(max(round(v * DECIRAD_PER_RAD), 0), 65534))
        for v in w.tolist()
    ]
    return dialect.MAVLink_dsam_sensor_message(
        int(sample_time_us) % UINT32_WRAP,
        _finite("gyro_body_rad_s", gyro_body_rad_s, 3),
        _finite("specific_force_body_m_s2", specific_force_body_m_s2, 3),
        wire_w,
        _finite("joint_angle_rad", joint_angle_rad, 2),
        int(status_flags),
    )


def controller_status_msg(
    time_boot_ms: int,
    state: int,
    failsafe_flags: int,
    ee_pos_err_m: float,
    tick_latency_ms: float,
    nmpc_solve_ms: float,
    deadline_misses: int,
) -> MAVLink_message:
    return dialect.MAVLink_dsam_controller_status_message(
        int(time_boot_ms) % UINT32_WRAP,
        int(state),
        int(failsafe_flags),
        float(ee_pos_err_m),
        float(tick_latency_ms),
        float(nmpc_solve_ms),
        min(int(deadline_misses), 65535),
    )


@dataclass(frozen=True)
class SensorSample:
    """A decoded DSAM_SENSOR frame in SI units (body frame B, FLU)."""

    sample_time_us: int  # flight controller clock, wraps at 2^32 (see SampleTimeUnwrapper)
    gyro_body_rad_s: np.ndarray  # (3,)
    specific_force_body_m_s2: np.ndarray  # (3,)
    rotor_speed_rad_s: np.ndarray  # (4,), NaN where the FC reported 'invalid'
    joint_angle_rad: np.ndarray  # (2,)
    status_flags: int


def decode_sensor(msg: MAVLink_message) -> SensorSample:
    return SensorSample(
        msg.sample_time_us,
        np.array(msg.gyro_body_rad_s, dtype=float),
        np.array(msg.specific_force_body_m_s2, dtype=float),
        decirad_s_to_rad_s(msg.rotor_speed_decirad_s),
        np.array(msg.joint_angle_rad, dtype=float),
        msg.status_flags,
    )


@dataclass(frozen=True)
class RotorCommand:
    sample_time_us: int
    rotor_speed_rad_s: np.ndarray  # (4,)
    target_system: int
    target_component: int


def decode_rotor_cmd(msg: MAVLink_message) -> RotorCommand:
    return RotorCommand(
        msg.sample_time_us,
        np.asarray(msg.rotor_speed_cmd_decirad_s, dtype=float) / DECIRAD_PER_RAD,
        msg.target_system,
        msg.target_component,
    )


@dataclass(frozen=True)
class JointCommand:
    sample_time_us: int
    joint_pos_rad: np.ndarray  # (2,)
    target_system: int
    target_component: int


def decode_joint_cmd(msg: MAVLink_message) -> JointCommand:
    return JointCommand(
        msg.sample_time_us,
        np.array(msg.joint_pos_cmd_rad, dtype=float),
        msg.target_system,
        msg.target_component,
    )


class SampleTimeUnwrapper:
    """Unwraps the flight controller's ``uint32`` microsecond clock into a monotonic int.

    A step back of less than half the range is taken as a late sample (returned as it is, not
    unwrapped); a step back of more than half the range is a wrap.
    """

    def __init__(self) -> None:
        self._epoch = 0
        self._last: int | None = None

    def unwrap(self, t_us: int) -> int:
        t_us = int(t_us) % UINT32_WRAP
        if self._last is None:
            self._last = t_us
            return t_us
        d = (t_us - self._last) % UINT32_WRAP
        if d < UINT32_WRAP // 2:  # forward (possibly across a wrap)
            if t_us < self._last:
                self._epoch += UINT32_WRAP
            self._last = t_us
            return self._epoch + t_us
        return self._epoch + self._last - (UINT32_WRAP - d)  # a late sample: behind the newest


# --------------------------------------------------------------------------------------------
# The transport-free codec
# --------------------------------------------------------------------------------------------
@dataclass
class ParserStats:
    """Counters of a :class:`MavlinkCodec`. Byte accounting:
    ``bytes_in == bytes_accepted + bytes_dropped + pending`` (pending: still buffered)."""

    bytes_in: int = 0
    bytes_accepted: int = 0
    bytes_dropped: int = 0
    frames_accepted: int = 0
    # input that never was a frame
    garbage_runs: int = 0  # runs of bytes before a start byte
    # frames whose boundaries could not be trusted (start byte dropped, rest rescanned)
    bad_crc: int = 0
    malformed: int = 0
    unknown_id: int = 0
    truncated: int = 0  # waited-for frame cut short by a complete valid frame inside it
    mavlink1: int = 0  # we speak MAVLink 2 only
    bad_signature: int = 0  # the CRC does not cover the signature block
    # intact frames refused by policy (dropped whole)
    unsigned_rejected: int = 0
    replayed: int = 0
    stale_stream: int = 0
    duplicate: int = 0
    late: int = 0
    datagram_truncated: int = 0  # a frame header claiming more bytes than its datagram held
    # informational
    unsigned_accepted: int = 0
    seq_gaps: int = 0
    frames_lost: int = 0
    sequence_restarts: int = 0  # a sender re-baselined (see the restart policy)
    datagrams_in: int = 0  # datagrams parsed by feed_datagram
    internal_errors: int = 0  # exceptions from pymavlink that were caught (should stay 0)

    @property
    def frames_dropped(self) -> int:
        return (
            self.bad_crc
            + self.malformed
            + self.unknown_id
            + self.truncated
            + self.mavlink1
            + self.unsigned_rejected
            + self.bad_signature
            + self.replayed
            + self.stale_stream
            + self.duplicate
            + self.late
            + self.datagram_truncated
        )

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["frames_dropped"] = self.frames_dropped
        return d


class _DsamMAVLink(dialect.MAVLink):
    """pymavlink's MAVLink with a signature check that verifies before it trusts the
    timestamp, and that says why it failed (``sig_failure``)."""

    sig_failure: str | None = None
    new_stream_floor: int = 0  # a stream we do not know must be newer than this (restored)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        assert key is not None
        link_id = msgbuf[-13]
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            self.sig_failure = "bad_signature"
            return False
        stream_key = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                self.sig_failure = "replayed"
                return False
        else:
            if timestamp <= self.new_stream_floor:
                self.sig_failure = "replayed"
                return False
            ours = max(self.signing.timestamp, signing_timestamp_now())
            if timestamp + SIGNING_NEW_STREAM_MAX_AGE_10US < ours:
                self.sig_failure = "stale_stream"
                return False
        self.signing.stream_timestamps[stream_key] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True


_HEARTBEAT_CRC_EXTRA = dialect.MAVLink_heartbeat_message.crc_extra


def _mavlink1_heartbeat_source(data: bytes) -> int | None:
    """The source system of the first CRC-valid MAVLink 1 HEARTBEAT in a datagram, or None."""
    j = data.find(b"\xfe")
    n = len(data)
    while 0 <= j <= n - 17:
        if data[j + 1] == 9 and data[j + 5] == dialect.MAVLINK_MSG_ID_HEARTBEAT:
            crc = dialect.x25crc(data[j + 1 : j + 15])
            crc.accumulate(bytes([_HEARTBEAT_CRC_EXTRA]))
            if crc.crc == data[j + 15] | (data[j + 16] << 8):
                return data[j + 3]
        j = data.find(b"\xfe", j + 1)
    return None


def _x25_table_entry(t: int) -> int:
    t = (t ^ (t << 4)) & 0xFF
    return ((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF


# One X.25 step from state c with byte b gives (c >> 8) ^ E[b ^ (c & 0xFF)]; as b runs over all
# 256 values so does the index, so the CRCs reachable with *some* CRC_EXTRA are (c >> 8) ^ E.
_X25_LAST_STEP = frozenset(_x25_table_entry(t) for t in range(256))


def _crc_consistent_with_some_extra(frame: bytes | bytearray) -> bool:
    """For a frame of an unknown message id: is its CRC that of *some* CRC_EXTRA byte?"""
    if len(frame) < 12:
        return False
    signed = frame[0] == _MAGIC_V2 and frame[2] & _SIGNED
    end = len(frame) - (13 if signed else 0)
    crc_wire = frame[end - 2] | (frame[end - 1] << 8)
    crc = dialect.x25crc(bytes(frame[1 : end - 2])).crc
    return (crc_wire ^ (crc >> 8)) in _X25_LAST_STEP


# Pre-filter of feed_datagram: the largest payload each known message id may carry (MAVLink 2
# trims trailing zeros, so 1..size bytes).
_MAX_PAYLOAD: dict[int, int] = {mid: cls.unpacker.size for mid, cls in dialect.mavlink_map.items()}
_COMMAND_IDS = frozenset((dialect.MAVLINK_MSG_ID_COMMAND_LONG, dialect.MAVLINK_MSG_ID_COMMAND_INT))


def _complete_valid_frame(buf: bytearray, j: int, n: int) -> bool:
    """Does ``buf[j:n]`` begin with a complete MAVLink 2 frame of a known message whose CRC is
    valid?"""
    if j + 12 > n or buf[j] != _MAGIC_V2:
        return False
    body = 10 + buf[j + 1]
    msg_id = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
    if j + body + 2 > n:
        return False
    cls = dialect.mavlink_map.get(msg_id)
    if cls is None:
        return False
    crc = dialect.x25crc(bytes(buf[j + 1 : j + body]))
    crc.accumulate(bytes([cls.crc_extra]))
    return crc.crc == buf[j + body] | (buf[j + body + 1] << 8)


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
        accepted messages and never raises. Only the slices the pre-filter finds (see the module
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
        st = self.stats
        if isinstance(m, (dialect.MAVLink_bad_data, dialect.MAVLink_unknown)):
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
                why = self.mav.sig_failure
                if data[0] == _MAGIC_V1:  # MAVLink 1 cannot be signed; see below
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
            elif reason.startswith("invalid MAVLink CRC"):
                st.bad_crc += 1
                self._resync(data)
            else:
                st.malformed += 1
                self._resync(data)
            return
        frame = m._msgbuf
        if frame[0] == _MAGIC_V1:
            # We speak MAVLink 2 only. A MAVLink 1 frame's boundary is not trusted either: its
            # 1-byte message ids are nearly all known, so random bytes after a 0xFE pass its
            # CRC-16 far more often than a MAVLink 2 header with its sparse 3-byte ids does.
            st.mavlink1 += 1
            self._resync(frame)
            return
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
                    st.sequence_restarts += 1  # re-baselined here (module docstring: restart policy)
                else:
                    self._seq_probe[key] = hdr.seq
                    if d == 0:
                        st.duplicate += 1
                    else:
                        st.late += 1
                    st.bytes_dropped += len(frame)
                    return
            else:
                if self._seq_probe:
                    self._seq_probe.pop(key, None)
                if d > 1:
                    st.seq_gaps += 1
                    st.frames_lost += d - 1
        self._last_seq[key] = hdr.seq
        if self.signing_enabled and not m._signed:
            st.unsigned_accepted += 1
        st.frames_accepted += 1
        st.bytes_accepted += len(frame)
        out.append(m)


# --------------------------------------------------------------------------------------------
# Transports
# --------------------------------------------------------------------------------------------
class Transport(Protocol):
    def read(self) -> bytes: ...
    def write(self, data: bytes) -> bool: ...
    def fileno(self) -> int: ...
    def close(self) -> None: ...


def _split_host_port(value: str) -> tuple[str, int]:
    host, _, port = value.rpartition(":")
    return host, int(port)


# Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; asm-generic and x86: 35), not exported by Python's
# socket module: the kernel stamps each datagram with CLOCK_REALTIME (struct timespec) on arrival.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


class UdpTransport:
    """Non-blocking UDP datagram transport. ``remote`` is where ``write`` sends (None: nothing is
    sent, counted in ``tx_no_peer``). :meth:`read_datagrams` returns each datagram with its
    source address and never changes ``remote``: :class:`MavlinkLink` decides who the reply peer
    is. The byte-stream :meth:`read` of a transport made with ``remote=None`` answers whoever
    sent the last datagram (for simple tools; a link never uses it on UDP).

    ``rx_time_monotonic_s``: when the first datagram of the last non-empty ``read`` arrived, on
    the monotonic clock -- the kernel's receive timestamp (SO_TIMESTAMPNS, CLOCK_REALTIME mapped
    to CLOCK_MONOTONIC at the read) where the platform has it, else the time of the read. Time
    spent waiting in the socket buffer while the process was busy is therefore counted."""

    def __init__(
        self, local: tuple[str, int], remote: tuple[str, int] | None = None, rcvbuf_bytes: int = 1 << 20
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        self.kernel_rx_timestamps = False
        if sys.platform.startswith("linux"):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_rx_timestamps = True
            except OSError:
                pass
        self._anc_size = socket.CMSG_SPACE(_TIMESPEC.size)
        self.rx_time_monotonic_s: float | None = None
        try:
            self.sock.bind(local)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {local[0]}:{local[1]}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.remote = remote
        self._learn = remote is None
        self.tx_errors = 0
        self.tx_no_peer = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_datagrams(self, max_count: int | None = None) -> list[tuple[bytes, tuple[str, int], float]]:
        """Up to ``max_count`` (None: all) queued datagrams, oldest first, each as ``(data,
        source address, arrival time on the monotonic clock in s)``. The arrival time is the
        kernel's receive timestamp where the platform has it, else the time of this read;
        ``rx_time_monotonic_s`` becomes the first datagram's."""
        got: list[tuple[bytes, tuple[str, int], int]] = []
        recvmsg, anc_size = self.sock.recvmsg, self._anc_size
        while max_count is None or len(got) < max_count:
            try:
                data, anc, _flags, addr = recvmsg(65535, anc_size)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported from an earlier send
                break
            stamp = -1
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    stamp = sec * 1_000_000_000 + nsec
            got.append((data, addr, stamp))
        if not got:
            return []
        mono_ns, real_ns = time.monotonic_ns(), time.time_ns()
        out = [
            (
                data,
                addr,
                (mono_ns - min(max(real_ns - stamp, 0), 10**9)) * 1e-9 if stamp > 0 else mono_ns * 1e-9,
            )
            for data, addr, stamp in got
        ]
        self.rx_time_monotonic_s = out[0][2]
        return out

    def read(self) -> bytes:
        chunks = []
        first_ns = None
        while True:
            try:
                data, anc, _flags, addr = self.sock.recvmsg(65535, self._anc_size)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported from an earlier send
                break
            chunks.append(data)
            if first_ns is None:
                for level, kind, payload in anc:
                    if (
                        level == socket.SOL_SOCKET
                        and kind == _SO_TIMESTAMPNS
                        and len(payload) >= _TIMESPEC.size
                    ):
                        sec, nsec = _TIMESPEC.unpack_from(payload)
                        first_ns = sec * 1_000_000_000 + nsec
                if first_ns is None:
                    first_ns = -1  # no stamp: the time of the read below
            if self._learn:
                self.remote = addr
        if chunks:
            mono_ns, real_ns = time.monotonic_ns(), time.time_ns()
            if first_ns is not None and first_ns > 0:
                self.rx_time_monotonic_s = (mono_ns - min(max(real_ns - first_ns, 0), 10**9)) * 1e-9
            else:
                self.rx_time_monotonic_s = mono_ns * 1e-9
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if self.remote is None:
            self.tx_no_peer += 1
            return False
        try:
            self.sock.sendto(data, self.remote)
            return True
        except OSError:
            self.tx_errors += 1
            return False

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """Raw 8N1 UART through termios (no pyserial), non-blocking. Writes that the kernel cannot
    take at once are queued (up to ``max_queue_bytes``; whole frames beyond that are dropped and
    counted in ``tx_dropped``) and retried on every read/write. ``rx_time_monotonic_s``: the
    time of the last non-empty read (a UART has no per-byte kernel timestamp)."""

    def __init__(self, device: str, baud: int, rtscts: bool = False, max_queue_bytes: int = 16384):
        import termios

        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise ValueError(f"{device}: baud rate {baud} is not supported by this system's termios")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot open serial device {device}: {exc.strerror}") from None
        try:
            attrs = termios.tcgetattr(self.fd)
            iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
            iflag &= ~(
                termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
                | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY | termios.INPCK
            )  # fmt: skip
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            if rtscts:
                cflag |= termios.CRTSCTS
            attrs[0], attrs[1], attrs[2], attrs[3] = iflag, oflag, cflag, lflag
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
            termios.tcflush(self.fd, termios.TCIOFLUSH)
        except Exception:
            os.close(self.fd)
            raise
        self.device = device
        self.baud = baud
        self._queue = bytearray()
        self.max_queue_bytes = max_queue_bytes
        self.tx_errors = 0
        self.tx_dropped = 0
        self.rx_errors = 0
        self.rx_time_monotonic_s: float | None = None

    def fileno(self) -> int:
        return self.fd

    def _drain(self) -> None:
        while self._queue:
            try:
                n = os.write(self.fd, self._queue)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.tx_errors += 1
                self._queue.clear()
                return
            if n <= 0:
                return
            del self._queue[:n]

    def read(self) -> bytes:
        self._drain()
        chunks = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # device gone (EIO/ENXIO): counted; link-loss detection reports it
                self.rx_errors += 1
                break
            if not data:
                break
            chunks.append(data)
        if chunks:
            self.rx_time_monotonic_s = time.monotonic()
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if len(self._queue) + len(data) > self.max_queue_bytes:
            self._drain()
            if len(self._queue) + len(data) > self.max_queue_bytes:
                self.tx_dropped += 1
                return False
        self._queue += data
        self._drain()
        return True

    def close(self) -> None:
        with _suppress_oserror():
            os.close(self.fd)


class _suppress_oserror:
    def __enter__(self) -> None:
        return None

    def __exit__(self, et: Any, ev: Any, tb: Any) -> bool:
        return et is not None and issubclass(et, OSError)


def open_transport(params: LinkParams) -> UdpTransport | SerialTransport:
    t = params.transport
    if t.kind == "udp":
        remote = _split_host_port(t.udp_remote) if t.udp_remote else None
        return UdpTransport(_split_host_port(t.udp_local), remote)
    return SerialTransport(t.serial_device, t.serial_baud, t.serial_rtscts)


# --------------------------------------------------------------------------------------------
# TIMESYNC offset filter
# --------------------------------------------------------------------------------------------
class TimesyncEstimator:
    """Offset of the peer's clock relative to ours from TIMESYNC round trips.

    One sample: we send ``ts1 = t0`` (our clock), the peer answers ``tc1 = t_peer``, it arrives
    at ``t1``. With symmetric path delays ``offset = t_peer - (t0 + t1) / 2``; the error of a
    sample is at most half its round trip ``t1 - t0``. The estimate is the median offset of the
    ``best_of`` lowest-RTT samples among the newest ``window`` (queueing only adds delay, so the
    fastest round trips are the least asymmetric); samples with RTT above ``max_rtt_ns`` are
    rejected. ``error_bound_ns`` is half the largest RTT among the samples used.
    """

    def __init__(
        self, window: int = 32, best_of: int = 8, max_rtt_ns: int = 20_000_000, min_samples: int = 5
    ):
        self.window = window
        self.best_of = best_of
        self.max_rtt_ns = max_rtt_ns
        self.min_samples = min_samples
        self._samples: deque[tuple[int, int]] = deque(maxlen=window)  # (rtt_ns, offset_ns)
        self.offset_ns: int | None = None
        self.error_bound_ns: int | None = None
        self.accepted = 0
        self.rejected = 0

    def add(self, t0_local_ns: int, t_peer_ns: int, t1_local_ns: int) -> bool:
        rtt = t1_local_ns - t0_local_ns
        if rtt < 0 or rtt > self.max_rtt_ns:
            self.rejected += 1
            return False
        offset = t_peer_ns - (t0_local_ns + t1_local_ns) // 2
        self._samples.append((rtt, offset))
        self.accepted += 1
        best = sorted(self._samples)[: self.best_of]
        offsets = sorted(o for _, o in best)
        n = len(offsets)
        self.offset_ns = offsets[n // 2] if n % 2 else (offsets[n // 2 - 1] + offsets[n // 2]) // 2
        self.error_bound_ns = max(r for r, _ in best) // 2
        return True

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    @property
    def converged(self) -> bool:
        return self.offset_ns is not None and len(self._samples) >= self.min_samples

    def reset(self) -> None:
        self._samples.clear()
        self.offset_ns = None
        self.error_bound_ns = None

    def peer_to_local_ns(self, t_peer_ns: int) -> int:
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC estimate yet")
        return t_peer_ns - self.offset_ns

    def local_to_peer_ns(self, t_local_ns: int) -> int:
        if self.offset_ns is None:
            raise RuntimeError("no TIMESYNC estimate yet")
        return t_local_ns + self.offset_ns


# --------------------------------------------------------------------------------------------
# The link
# --------------------------------------------------------------------------------------------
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


class MavlinkLink:
    """A MAVLink 2 link configured by a :class:`LinkParams` (``params/link/*.toml``).

    ``poll()`` is non-blocking: it reads what the transport has, parses it, answers TIMESYNC
    requests, feeds TIMESYNC responses to :attr:`timesync`, sends the heartbeat and TIMESYNC
    requests when due, and returns the other accepted messages (TIMESYNC is consumed).

    Sources: only frames whose source system is in ``peer.allowed_system_ids`` (empty: the
    peer's system) are returned; with signing on only signed ones, except the
    ``accept_unsigned`` messages. Frames from other systems (``foreign_source``) and frames
    claiming our own system+component id (``own_id_spoof``) are counted and dropped, never
    returned and never written to the tlog. On UDP every datagram is parsed on its own, within
    the per-poll budget, and the reply peer is learnt and kept as the module docstring says.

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

    # -- receive --------------------------------------------------------------------------
    def _is_peer(self, m: MAVLink_message) -> bool:
        p = self.params.peer
        return m.get_srcSystem() == p.system_id and (
            p.component_id == 0 or m.get_srcComponent() == p.component_id
        )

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
    _TS_FORMAT = "dsam-mavlink-signing-timestamps/1"

    def _restore_signing_timestamps(self, path: Path) -> None:
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            return
        except OSError as exc:
            raise ParameterError(path, "signing.timestamp_file", f"cannot be read: {exc.strerror}") from None
        try:
            doc = json.loads(raw)
            if doc.get("format") != self._TS_FORMAT:
                raise ValueError("format")
            outgoing = int(doc["outgoing"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in doc["streams"]}
            floor = int(doc.get("floor", 0))
        except (ValueError, TypeError, KeyError, AttributeError):
            raise ParameterError(
                path,
                "signing.timestamp_file",
                f"not a signing timestamp file ({self._TS_FORMAT}); delete it only if no old signed frame "
                "can be replayed",
            ) from None
        self.codec.restore_signing_timestamps(outgoing, streams, max([floor, *streams.values()]))

    def _persist_signing(self) -> bool:
        """Write the signing timestamps now (atomically, mode 0600) if they changed; never raises."""
        path = self._ts_path
        if path is None:
            return False
        try:
            outgoing, streams = self.codec.signing_timestamps()
            floor = max([self.codec.mav.new_stream_floor, *streams.values()])
            state = (outgoing, tuple(sorted(streams.items())), floor)
            if state == self._persisted:
                return True
            doc = {
                "format": self._TS_FORMAT,
                "outgoing": outgoing,
                "floor": floor,
                "streams": [[*k, t] for k, t in sorted(streams.items())],
            }
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.fchmod(fd, 0o600)
                os.write(fd, json.dumps(doc).encode("ascii"))
            finally:
                os.close(fd)
            os.replace(tmp, path)
        except Exception:  # a full or read-only disk must not take the link down
            self.signing_persist_errors += 1
            return False
        self._persisted = state
        self.signing_persists += 1
        return True

    def peer_time_to_local_ns(self, t_peer_ns: int) -> int:
        """A time on the peer's clock (ns) on ours, from the TIMESYNC estimate."""
        return self.timesync.peer_to_local_ns(t_peer_ns)

    # -- send -----------------------------------------------------------------------------
    def send(self, msg: MAVLink_message) -> bytes:
        """Encode, write to the transport and (if it went out) to the tlog; returns the frame.
        Inside :meth:`batched` the frame is queued and written with the others at its end."""
        buf = self.codec.encode(msg)
        if self._batch is not None:
            self._batch.append(buf)
        else:
            self._write((buf,))
        return buf

    def _write(self, frames: Sequence[bytes]) -> None:
        if not self.transport.write(frames[0] if len(frames) == 1 else b"".join(frames)):
            self.tx_failed += len(frames)  # not in the tlog: they never left
        elif self.tlog is not None:
            for f in frames:
                self.tlog.write_frame(f)

    @contextlib.contextmanager
    def batched(self) -> Iterator[None]:
        """Frames sent inside the block go out together at its end, in order: one datagram on
        UDP (a MAVLink stream may carry several frames per datagram), one write on a serial
        line. One system call per control tick instead of one per command: each send on a busy
        loopback costs a wake-up of the receiver. Frames queued before an exception are still
        sent."""
        if self._batch is not None:  # nested: the outer block writes
            yield
            return
        self._batch = []
        try:
            yield
        finally:
            frames, self._batch = self._batch, None
            if frames:
                self._write(frames)

    def _target(self, target_system: int | None, target_component: int | None) -> tuple[int, int]:
        p = self.params.peer
        return (
            p.system_id if target_system is None else target_system,
            p.component_id if target_component is None else target_component,
        )

    def send_heartbeat(self) -> bytes:
        return self.send(
            dialect.MAVLink_heartbeat_message(
                self._hb_type, self._hb_autopilot, self.base_mode, self.custom_mode, self.system_status, 3
            )
        )

    def set_heartbeat_status(
        self, base_mode: int | None = None, custom_mode: int | None = None, system_status: int | None = None
    ) -> None:
        if base_mode is not None:
            self.base_mode = int(base_mode)
        if custom_mode is not None:
            self.custom_mode = int(custom_mode)
        if system_status is not None:
            self.system_status = int(system_status)

    def send_rotor_speeds(self, rotor_speed_rad_s: Any, sample_time_us: int) -> bytes:
        """DSAM_ROTOR_SPEED_CMD to the peer. Raises :class:`NonFiniteCommandError` (nothing sent)
        on NaN/Inf; speeds are clipped to [0, 6553.4] rad/s."""
        ts, tc = self._target(None, None)
        return self.send(rotor_speed_cmd(ts, tc, sample_time_us, rotor_speed_rad_s))

    def send_joint_positions(self, joint_pos_rad: Any, sample_time_us: int) -> bytes:
        """DSAM_JOINT_POSITION_CMD to the peer. Raises :class:`NonFiniteCommandError` on NaN/Inf."""
        ts, tc = self._target(None, None)
        return self.send(joint_position_cmd(ts, tc, sample_time_us, joint_pos_rad))

    def send_sensor(
        self,
        sample_time_us: int,
        gyro_body_rad_s: Any,
        specific_force_body_m_s2: Any,
        rotor_speed_rad_s: Any,
        joint_angle_rad: Any,
        status_flags: int = 0,
    ) -> bytes:
        """DSAM_SENSOR (flight controller / SITL side)."""
        return self.send(
            sensor_msg(
                sample_time_us,
                gyro_body_rad_s,
                specific_force_body_m_s2,
                rotor_speed_rad_s,
                joint_angle_rad,
                status_flags,
            )
        )

    def send_controller_status(
        self,
        time_boot_ms: int,
        state: int,
        failsafe_flags: int,
        ee_pos_err_m: float,
        tick_latency_ms: float,
        nmpc_solve_ms: float,
        deadline_misses: int,
    ) -> bytes:
        return self.send(
            controller_status_msg(
                time_boot_ms,
                state,
                failsafe_flags,
                ee_pos_err_m,
                tick_latency_ms,
                nmpc_solve_ms,
                deadline_misses,
            )
        )

    def send_statustext(self, text: str, severity: int = dialect.MAV_SEVERITY_INFO) -> list[bytes]:
        """STATUSTEXT; texts longer than 50 bytes go out in chunks (id / chunk_seq)."""
        raw = text.encode("utf-8", errors="replace")
        if len(raw) <= 50:
            return [self.send(dialect.MAVLink_statustext_message(severity, raw, 0, 0))]
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)][:256]
        return [
            self.send(dialect.MAVLink_statustext_message(severity, c, self._statustext_id, i))
            for i, c in enumerate(chunks)
        ]

    def send_command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        target_system: int | None = None,
        target_component: int | None = None,
        confirmation: int = 0,
    ) -> bytes:
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 parameters, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if not all(math.isfinite(v) for v in p):
            raise NonFiniteCommandError(f"COMMAND_LONG parameters must be finite, got {p}")
        ts, tc = self._target(target_system, target_component)
        return self.send(dialect.MAVLink_command_long_message(ts, tc, command, confirmation, *p))

    def send_arm(self, arm: bool, **target: int) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1 arm, 0 disarm)."""
        return self.send_command_long(dialect.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if arm else 0.0], **target)

    def send_command_ack(
        self, command: int, result: int, *, target_system: int, target_component: int, progress: int = 0
    ) -> bytes:
        return self.send(
            dialect.MAVLink_command_ack_message(command, result, progress, 0, target_system, target_component)
        )

    def close(self) -> None:
        """Write the signing timestamps (if signing is on) and close the transport."""
        self._persist_signing()
        self.transport.close()


__all__ = [
    "DECIRAD_PER_RAD",
    "JointCommand",
    "LinkState",
    "LinkStats",
    "MavlinkCodec",
    "MavlinkLink",
    "NonFiniteCommandError",
    "ParserStats",
    "RotorCommand",
    "SampleTimeUnwrapper",
    "SensorSample",
    "SerialTransport",
    "TimesyncEstimator",
    "UdpTransport",
    "controller_status_msg",
    "decode_joint_cmd",
    "decode_rotor_cmd",
    "decode_sensor",
    "dialect",
    "joint_position_cmd",
    "open_transport",
    "rotor_speed_cmd",
    "sensor_msg",
    "signing_timestamp_now",
]
