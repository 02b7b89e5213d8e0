"""The MAVLink 2 link between companion and flight controller (and the SITL's emulator of it).

Layers, bottom up (the modules of this package: ``messages``, ``framing``, ``signing``,
``codec``, ``transport``, ``timesync``, ``sources``, ``sending``, ``link``):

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
  to the peer's clock), the ``send_*`` API and an optional tlog (:mod:`dsam_companion.io.log`). What it adds on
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

from ..dialect.generated import dsam as dialect
from .codec import MavlinkCodec
from .framing import ParserStats
from .link import FrameSink, LinkState, LinkStats, MavlinkLink
from .messages import (
    DECIRAD_PER_RAD,
    MSG_ID_CONTROLLER_STATUS,
    MSG_ID_JOINT_POSITION_CMD,
    MSG_ID_ROTOR_SPEED_CMD,
    MSG_ID_SENSOR,
    ROTOR_SPEED_INVALID,
    ROTOR_SPEED_MAX_RAD_S,
    UINT32_WRAP,
    JointCommand,
    MAVLink_message,
    NonFiniteCommandError,
    RotorCommand,
    SampleTimeUnwrapper,
    SensorSample,
    controller_status_msg,
    decirad_s_to_rad_s,
    decode_joint_cmd,
    decode_rotor_cmd,
    decode_sensor,
    joint_position_cmd,
    rad_s_to_decirad_s,
    rotor_speed_cmd,
    sensor_msg,
)
from .signing import SIGNING_EPOCH_UNIX_S, SIGNING_NEW_STREAM_MAX_AGE_10US, signing_timestamp_now
from .timesync import TimesyncEstimator
from .transport import SerialTransport, Transport, UdpTransport, open_transport

__all__ = [
    "DECIRAD_PER_RAD",
    "MSG_ID_CONTROLLER_STATUS",
    "MSG_ID_JOINT_POSITION_CMD",
    "MSG_ID_ROTOR_SPEED_CMD",
    "MSG_ID_SENSOR",
    "ROTOR_SPEED_INVALID",
    "ROTOR_SPEED_MAX_RAD_S",
    "SIGNING_EPOCH_UNIX_S",
    "SIGNING_NEW_STREAM_MAX_AGE_10US",
    "UINT32_WRAP",
    "FrameSink",
    "JointCommand",
    "LinkState",
    "LinkStats",
    "MAVLink_message",
    "MavlinkCodec",
    "MavlinkLink",
    "NonFiniteCommandError",
    "ParserStats",
    "RotorCommand",
    "SampleTimeUnwrapper",
    "SensorSample",
    "SerialTransport",
    "TimesyncEstimator",
    "Transport",
    "UdpTransport",
    "controller_status_msg",
    "decirad_s_to_rad_s",
    "decode_joint_cmd",
    "decode_rotor_cmd",
    "decode_sensor",
    "dialect",
    "joint_position_cmd",
    "open_transport",
    "rad_s_to_decirad_s",
    "rotor_speed_cmd",
    "sensor_msg",
    "signing_timestamp_now",
]
