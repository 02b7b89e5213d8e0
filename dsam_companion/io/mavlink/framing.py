"""MAVLink 2 framing helpers of the codec: the parser counters and the byte-level checks the
codec and its datagram pre-filter use (CRC consistency, complete valid frames, the largest
payload per message id, MAVLink 1 HEARTBEAT discovery)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..dialect.generated import dsam as dialect

_MAGIC_V1 = dialect.PROTOCOL_MARKER_V1
_MAGIC_V2 = dialect.PROTOCOL_MARKER_V2
_SIGNED = dialect.MAVLINK_IFLAG_SIGNED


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
