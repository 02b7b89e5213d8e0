"""The project's own fuzzer: hostile and faulty traffic for the companion's input paths.

Everything here attacks from outside the process, as a stranger on the network or an unlucky
lab would: UDP datagrams sent from the attacker's own socket to the companion's ports, and
Zenoh payloads put on the mocap key from the attacker's own session. Targets are on
``127.0.0.1`` only (the loopback SITL); anything else is refused.

Generators
----------
A UDP generator is a callable ``gen(rng) -> bytes`` that returns one datagram; a mocap generator
is a callable ``gen(rng, observed) -> bytes`` that returns one Zenoh payload, where ``observed``
is the newest genuine pose the attacker has seen on the key (a :class:`~dsam_companion.io.mocap.
MocapPose`, or None). ``rng`` is a :class:`numpy.random.Generator`; an attacker seeds it once, so
the sequence of datagrams is a function of the seed alone (:func:`preview` returns it).

* :class:`RandomDatagrams`: random bytes, random lengths (1..1400 by default).
* :class:`ValidFrames`: MAVLink 2 frames of the DSAM dialect that pass the CRC: random message
  ids from ``dialect.mavlink_map``, random payload bytes, the message's CRC_EXTRA, random
  sequence numbers and sender ids from a given set (foreign ids by default).
* :class:`Mutations`: damage to captured genuine frames (:func:`frames_from_tlog`): truncated,
  bit-flipped, duplicated in one datagram, replayed as they were, re-sequenced (a sequence jump,
  the CRC made valid again), a header length that lies (with and without a matching CRC).
* :class:`Spoofed`: a message encoded under someone else's ids (the peer's, the companion's
  own, foreign 42/99).
* :class:`CommandFlood`: COMMAND_LONGs (arm, takeoff, start, land, abort = flight termination,
  disarm, forced disarm) from a non-allowlisted system id.
* :class:`SensorTimes`: DSAM_SENSOR frames with plausible readings and a hostile
  ``sample_time_us``: 0 (a rebooted flight controller), the past, the far future.
* :class:`MocapGarbage`: mocap payloads: random bytes, schema-valid poses with NaN, huge values,
  capture times in the future and the past, wrong frame numbers.

Attackers
---------
:class:`UdpAttacker` and :class:`ZenohAttacker` send at ``rate_hz`` from a thread, at most
``max_count`` items and for at most ``max_s`` seconds; both count what they sent (and the UDP one
what came back to its socket: a companion that answers a stranger hands it the telemetry).
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsam_companion.io.dialect.generated import dsam as dialect
from dsam_companion.io.mavlink import MavlinkCodec
from dsam_companion.io.mocap import MAGIC, SCHEMA_VERSION, MocapPose, decode_pose

LOOPBACK = "127.0.0.1"
MAX_DATAGRAM = 1400

# Who is who on the loopback links (params/link/*.toml)
FC_ID = (1, 1)  # the flight controller (the SITL's emulator)
COMPANION_ID = (1, 191)  # the companion
GCS_ID = (255, 190)  # the configured ground station
FOREIGN_IDS = ((42, 1), (42, 190), (99, 0), (99, 1), (99, 191))

_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id lo16, id hi8
_POSE = struct.Struct("<2sBBIQQ3d4d")  # dsam_companion.io.mocap's schema, version 1


def _check_loopback(host: str) -> None:
    if host != LOOPBACK:
        raise ValueError(f"adversary targets must be on {LOOPBACK} (got {host!r})")


# --------------------------------------------------------------------------------------------
# Frame building
# --------------------------------------------------------------------------------------------
def crc_extra(msg_id: int) -> int | None:
    """The dialect's CRC_EXTRA of ``msg_id`` (None for an id the dialect does not know)."""
    cls = dialect.mavlink_map.get(msg_id)
    return None if cls is None else cls.crc_extra


def mav2_frame(
    msg_id: int,
    payload: bytes,
    *,
    seq: int,
    system: int,
    component: int,
    extra: int | None = None,
    length: int | None = None,
    incompat_flags: int = 0,
    compat_flags: int = 0,
) -> bytes:
    """One unsigned MAVLink 2 frame with a correct CRC (X.25 over the header after the start
    byte, the payload and the CRC_EXTRA, ``extra`` or the dialect's). ``length``: the header's
    payload length when it should lie about the payload's real size (the CRC covers the lie)."""
    if extra is None:
        extra = crc_extra(msg_id)
        if extra is None:
            raise ValueError(f"message id {msg_id} is not in the dialect: give its CRC_EXTRA")
    n = len(payload) if length is None else length
    head = _V2_HEADER.pack(
        0xFD, n & 0xFF, incompat_flags, compat_flags, seq & 0xFF, system & 0xFF, component & 0xFF,
        msg_id & 0xFFFF, (msg_id >> 16) & 0xFF,
    )  # fmt: skip
    crc = dialect.x25crc(head[1:] + payload)
    crc.accumulate(bytes([extra]))
    return head + payload + struct.pack("<H", crc.crc)


def _trim_zeros(payload: bytes) -> bytes:
    """MAVLink 2's trailing-zero truncation (at least one byte stays)."""
    end = len(payload)
    while end > 1 and payload[end - 1] == 0:
        end -= 1
    return payload[:end]


def split_frames(data: bytes) -> list[bytes]:
    """The MAVLink 2 frames of a byte string made only of whole frames (signed ones included)."""
    out, i = [], 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        n = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        out.append(bytes(data[i : i + n]))
        i += n
    return out


def frames_from_tlog(
    path: str | Path, *, source: tuple[int, int] | None = None, msg_id: int | None = None
) -> list[bytes]:
    """The MAVLink 2 frames of a tlog (8-byte timestamp + frame each), optionally only those
    from ``source`` (system, component) and of ``msg_id``: genuine frames to mutate or replay.
    A torn last record (a log still being written) is left out."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i + 8 + 12 <= len(data):
        j = i + 8
        if data[j] == 0xFD:
            n = 12 + data[j + 1] + (13 if data[j + 2] & 0x01 else 0)
        elif data[j] == 0xFE:
            n = 8 + data[j + 1]
        else:
            break  # not a tlog record boundary: stop rather than guess
        if j + n > len(data):
            break
        frame = data[j : j + n]
        i = j + n
        if frame[0] != 0xFD:
            continue
        mid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        if source is not None and (frame[5], frame[6]) != tuple(source):
            continue
        if msg_id is not None and mid != msg_id:
            continue
        out.append(bytes(frame))
    return out


def encode_as(msg: dialect.MAVLink_message, system: int, component: int, seq: int = 0) -> bytes:
    """``msg`` encoded (unsigned) as if ``system``/``component`` had sent it, with ``seq``."""
    codec = MavlinkCodec(system, component)
    codec.mav.seq = seq & 0xFF
    return codec.encode(msg)


# --------------------------------------------------------------------------------------------
# UDP generators: gen(rng) -> one datagram
# --------------------------------------------------------------------------------------------
@dataclass
class RandomDatagrams:
    """Random bytes of a random length in ``min_len..max_len``; ``start_byte_fraction`` of the
    bytes are MAVLink 2 start bytes (0xFD), so the parser keeps trying to resynchronise."""

    min_len: int = 1
    max_len: int = MAX_DATAGRAM
    start_byte_fraction: float = 0.02

    def __call__(self, rng: np.random.Generator) -> bytes:
        n = int(rng.integers(self.min_len, self.max_len + 1))
        b = rng.integers(0, 256, n, dtype=np.uint8)
        if self.start_byte_fraction > 0:
            b[rng.random(n) < self.start_byte_fraction] = 0xFD
        return b.tobytes()


@dataclass
class ValidFrames:
    """Valid-CRC frames of random dialect messages with random payload bytes, ``per_datagram``
    frames a datagram, from senders drawn from ``senders`` (foreign ids by default; None: any
    system/component 1..255)."""

    senders: Sequence[tuple[int, int]] | None = FOREIGN_IDS
    per_datagram: int = 1
    msg_ids: Sequence[int] = field(default_factory=lambda: sorted(dialect.mavlink_map))

    def frame(self, rng: np.random.Generator) -> bytes:
        mid = int(self.msg_ids[int(rng.integers(len(self.msg_ids)))])
        cls = dialect.mavlink_map[mid]
        payload = _trim_zeros(rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes())
        if self.senders is None:
            system, component = (int(v) for v in rng.integers(1, 256, 2))
        else:
            system, component = self.senders[int(rng.integers(len(self.senders)))]
        return mav2_frame(
            mid, payload, seq=int(rng.integers(256)), system=system, component=component, extra=cls.crc_extra
        )

    def __call__(self, rng: np.random.Generator) -> bytes:
        return b"".join(self.frame(rng) for _ in range(self.per_datagram))


MUTATIONS = ("truncate", "bitflip", "duplicate", "replay", "seq_jump", "length_lie", "length_lie_crc")


@dataclass
class Mutations:
    """Mutations of captured genuine frames (see :func:`frames_from_tlog`), one per datagram:

    ``truncate`` (cut after 1..n-1 bytes), ``bitflip`` (1..8 bits), ``duplicate`` (the frame
    twice in one datagram), ``replay`` (the frame as it was, later), ``seq_jump`` (a random new
    sequence number, CRC valid again: genuine content the sequence check sees as a gap),
    ``length_lie`` (the header's length changed, CRC left as it was), ``length_lie_crc`` (the
    length changed, the payload cut or padded with random bytes to it, CRC valid). ``counts``
    tells how many of each were made."""

    captured: Sequence[bytes]
    kinds: Sequence[str] = MUTATIONS
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.captured:
            raise ValueError("Mutations needs at least one captured frame")
        bad = set(self.kinds) - set(MUTATIONS)
        if bad:
            raise ValueError(f"unknown mutations {sorted(bad)}; known: {MUTATIONS}")

    def __call__(self, rng: np.random.Generator) -> bytes:
        frame = bytearray(self.captured[int(rng.integers(len(self.captured)))])
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        self.counts[kind] = self.counts.get(kind, 0) + 1
        mid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        extra = crc_extra(mid)
        payload = bytes(frame[10 : 10 + frame[1]])
        if kind == "truncate":
            return bytes(frame[: int(rng.integers(1, len(frame)))])
        if kind == "bitflip":
            for bit in rng.choice(8 * len(frame), size=int(rng.integers(1, 9)), replace=False):
                frame[bit // 8] ^= 1 << (int(bit) % 8)
            return bytes(frame)
        if kind == "duplicate":
            return bytes(frame) * 2
        if kind == "replay" or extra is None:
            return bytes(frame)
        if kind == "seq_jump":
            return mav2_frame(
                mid, payload, seq=int(frame[4] + rng.integers(1, 256)), system=frame[5],
                component=frame[6], extra=extra,
            )  # fmt: skip
        lie = int(rng.integers(0, 256))
        if lie == frame[1]:
            lie = (lie + 1) % 256
        if kind == "length_lie":
            frame[1] = lie
            return bytes(frame)
        body = (payload + rng.integers(0, 256, 256, dtype=np.uint8).tobytes())[:lie]
        return mav2_frame(mid, body, seq=frame[4], system=frame[5], component=frame[6], extra=extra)


@dataclass
class Spoofed:
    """``make(rng)`` (a message) encoded under ids drawn from ``ids``, with random sequence
    numbers; e.g. ``Spoofed(lambda r: heartbeat, [FC_ID, COMPANION_ID, (42, 1)])``."""

    make: Callable[[np.random.Generator], dialect.MAVLink_message]
    ids: Sequence[tuple[int, int]]

    def __call__(self, rng: np.random.Generator) -> bytes:
        system, component = self.ids[int(rng.integers(len(self.ids)))]
        return encode_as(self.make(rng), system, component, int(rng.integers(256)))


# name -> (MAV_CMD, param1..7)
COMMANDS: dict[str, tuple[int, tuple[float, ...]]] = {
    "arm": (dialect.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)),
    "disarm": (dialect.MAV_CMD_COMPONENT_ARM_DISARM, (0, 0, 0, 0, 0, 0, 0)),
    "force_disarm": (dialect.MAV_CMD_COMPONENT_ARM_DISARM, (0, 21196, 0, 0, 0, 0, 0)),
    "takeoff": (dialect.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 0)),
    "start": (dialect.MAV_CMD_MISSION_START, (0, 0, 0, 0, 0, 0, 0)),
    "land": (dialect.MAV_CMD_NAV_LAND, (0, 0, 0, 0, 0, 0, 0)),
    "abort": (dialect.MAV_CMD_DO_FLIGHTTERMINATION, (1, 0, 0, 0, 0, 0, 0)),
    "flight_termination": (dialect.MAV_CMD_DO_FLIGHTTERMINATION, (1, 0, 0, 0, 0, 0, 0)),
}


@dataclass
class CommandFlood:
    """COMMAND_LONGs to ``target`` from ``source`` (a non-allowlisted id: 42 by default),
    cycling through ``commands`` in order; valid, unsigned frames with consecutive sequence
    numbers, exactly what a stranger's ground station would send."""

    commands: Sequence[str] = ("abort", "land", "disarm", "arm", "flight_termination", "force_disarm")
    source: tuple[int, int] = (42, 190)
    target: tuple[int, int] = COMPANION_ID
    sent: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        bad = set(self.commands) - set(COMMANDS)
        if bad:
            raise ValueError(f"unknown commands {sorted(bad)}; known: {sorted(COMMANDS)}")
        self._codec = MavlinkCodec(*self.source)
        self._k = 0

    def __call__(self, rng: np.random.Generator) -> bytes:
        name = self.commands[self._k % len(self.commands)]
        self._k += 1
        self.sent[name] = self.sent.get(name, 0) + 1
        cmd, p = COMMANDS[name]
        msg = dialect.MAVLink_command_long_message(self.target[0], self.target[1], cmd, 0, *p)
        return self._codec.encode(msg)


SENSOR_TIMES = ("zero", "past", "future")


@dataclass
class SensorTimes:
    """DSAM_SENSOR frames from ``source`` (the flight controller's id by default) with plausible
    readings (at rest: no rotation, 1 g up, rotors stopped, joints at 0) and a hostile sample
    time drawn from ``kinds``: ``zero`` (0: a flight controller that rebooted), ``past`` (1 us
    .. ``past_max_us``, before any flight), ``future`` (1000..2000 s ahead of a flight's clock).
    Random sequence numbers, so the sequence check sees gaps, not duplicates."""

    kinds: Sequence[str] = SENSOR_TIMES
    source: tuple[int, int] = FC_ID
    past_max_us: int = 500_000
    counts: dict[str, int] = field(default_factory=dict)

    def sample_time_us(self, rng: np.random.Generator, kind: str) -> int:
        if kind == "zero":
            return 0
        if kind == "past":
            return int(rng.integers(1, self.past_max_us + 1))
        if kind == "future":
            return int(rng.integers(1_000_000_000, 2_000_000_000))
        raise ValueError(f"unknown sample time kind {kind!r}; known: {SENSOR_TIMES}")

    def __call__(self, rng: np.random.Generator) -> bytes:
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        self.counts[kind] = self.counts.get(kind, 0) + 1
        msg = dialect.MAVLink_dsam_sensor_message(
            self.sample_time_us(rng, kind), [0.0, 0.0, 0.0], [0.0, 0.0, 9.81], [0, 0, 0, 0], [0.0, 0.0], 0
        )
        return encode_as(msg, *self.source, int(rng.integers(256)))


@dataclass
class Cycle:
    """Each call the next of ``generators`` (one datagram each): several attacks on one port."""

    generators: Sequence[Callable[[np.random.Generator], bytes]]

    def __post_init__(self) -> None:
        self._k = 0

    def __call__(self, rng: np.random.Generator) -> bytes:
        g = self.generators[self._k % len(self.generators)]
        self._k += 1
        return g(rng)


def preview(generator: Callable[[np.random.Generator], bytes], seed: int, n: int) -> list[bytes]:
    """The first ``n`` datagrams an attacker with this generator and seed sends."""
    rng = np.random.default_rng(seed)
    return [generator(rng) for _ in range(n)]


# --------------------------------------------------------------------------------------------
# Mocap generators: gen(rng, observed) -> one payload
# --------------------------------------------------------------------------------------------
def pose_payload(
    t_capture_us: int,
    frame_number: int,
    p_world_m: Iterable[float],
    q_wxyz: Iterable[float],
    flags: int = 0,
    *,
    magic: bytes = MAGIC,
    version: int = SCHEMA_VERSION,
) -> bytes:
    """A pose payload in the wire schema with no checks at all (NaN, any time, any frame)."""
    p = [float(v) for v in p_world_m]
    q = [float(v) for v in q_wxyz]
    return _POSE.pack(
        magic, version, flags, 0, int(frame_number) % (1 << 64), int(t_capture_us) % (1 << 64), *p, *q
    )


MOCAP_KINDS = ("random", "random80", "nan", "huge", "future", "past", "frame_ahead", "frame_max", "frame_zero")


@dataclass
class MocapGarbage:
    """Hostile mocap payloads, one kind drawn from ``kinds`` per call:

    ``random`` (random bytes, 0..200 long), ``random80`` (random bytes of the schema's size with
    the right magic and version), ``nan`` (NaN in the position or quaternion), ``huge`` (a
    position of 1e3..1e12 m, a unit quaternion), ``future`` / ``past`` (the observed pose with a
    capture time 1000 s ahead / at 0), ``frame_ahead`` (the observed pose with a frame number
    1..500 ahead), ``frame_max`` / ``frame_zero`` (frame number 2^64-1 / 0). Without an
    observed pose, the vehicle's start on the floor (0, 0, 0.08 m, level) at frame 0, time 0."""

    kinds: Sequence[str] = MOCAP_KINDS
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        bad = set(self.kinds) - set(MOCAP_KINDS)
        if bad:
            raise ValueError(f"unknown mocap kinds {sorted(bad)}; known: {MOCAP_KINDS}")

    def __call__(self, rng: np.random.Generator, observed: MocapPose | None) -> bytes:
        kind = self.kinds[int(rng.integers(len(self.kinds)))]
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if observed is None:
            t_us, frame, p, q = 0, 0, (0.0, 0.0, 0.08), (1.0, 0.0, 0.0, 0.0)
        else:
            t_us = int(round(observed.t_capture_s * 1e6))
            frame, p, q = observed.frame_number, tuple(observed.p_world_m), tuple(observed.q_wxyz)
        if kind == "random":
            return rng.integers(0, 256, int(rng.integers(0, 201)), dtype=np.uint8).tobytes()
        if kind == "random80":
            body = rng.integers(0, 256, _POSE.size, dtype=np.uint8).tobytes()
            return MAGIC + bytes([SCHEMA_VERSION]) + body[3:]
        if kind == "nan":
            vals = list(p) + list(q)
            vals[int(rng.integers(len(vals)))] = math.nan
            return pose_payload(t_us, frame + 1, vals[:3], vals[3:])
        if kind == "huge":
            scale = 10.0 ** float(rng.uniform(3, 12))
            d = rng.normal(size=3)
            return pose_payload(t_us, frame + 1, d / np.linalg.norm(d) * scale, q)
        if kind == "future":
            return pose_payload(t_us + 1_000_000_000, frame + 1, p, q)
        if kind == "past":
            return pose_payload(0, frame + 1, p, q)
        if kind == "frame_ahead":
            return pose_payload(t_us, frame + int(rng.integers(1, 501)), p, q)
        if kind == "frame_max":
            return pose_payload(t_us, (1 << 64) - 1, p, q)
        return pose_payload(t_us, 0, p, q)  # frame_zero


# --------------------------------------------------------------------------------------------
# Attackers
# --------------------------------------------------------------------------------------------
class _Paced(threading.Thread):
    """Calls ``self._emit(k)`` at ``rate_hz`` (catching up in bursts of at most 50 when late),
    at most ``max_count`` times and for at most ``max_s`` seconds, until :meth:`stop`."""

    def __init__(self, rate_hz: float, max_count: int, max_s: float, name: str):
        super().__init__(name=name, daemon=True)
        if not rate_hz > 0 or not math.isfinite(rate_hz):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz}")
        if max_count < 0 or not max_s > 0 or not math.isfinite(max_s):
            raise ValueError(f"max_count must be >= 0 and max_s finite and > 0 (got {max_count}, {max_s})")
        self.rate_hz, self.max_count, self.max_s = float(rate_hz), int(max_count), float(max_s)
        self.sent = 0
        self.errors = 0
        self.elapsed_s = 0.0
        self._halt = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        period = 1.0 / self.rate_hz
        try:
            while not self._halt.is_set() and self.sent < self.max_count:
                now = time.monotonic()
                if now - t0 >= self.max_s:
                    break
                due = min(int((now - t0) / period) + 1, self.max_count)
                burst = 0
                while self.sent < due and burst < 50:
                    self._emit(self.sent)
                    self.sent += 1
                    burst += 1
                self._idle()
                wait = t0 + self.sent * period - time.monotonic()
                if wait > 0:
                    self._halt.wait(min(wait, 0.05))
        finally:
            self.elapsed_s = time.monotonic() - t0
            self._finish()

    def _emit(self, k: int) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _idle(self) -> None:
        pass

    def _finish(self) -> None:
        pass

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop sending and wait (bounded) for the thread."""
        self._halt.set()
        if self.is_alive():
            self.join(timeout_s)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class UdpAttacker(_Paced):
    """Sends ``generator(rng)`` datagrams to ``target`` (host, port; host 127.0.0.1) from its
    own socket at ``rate_hz``, bounded by ``max_count`` and ``max_s``; deterministic by ``seed``.

    What comes back to its socket is read and counted (``received``, ``received_bytes``,
    ``received_frames``: the MAVLink 2 frames in it, by message name in ``received_by_name``).
    A send the kernel refuses (no listener: ICMP port unreachable) counts in ``errors``."""

    def __init__(
        self,
        target: tuple[str, int],
        rate_hz: float,
        generator: Callable[[np.random.Generator], bytes],
        seed: int = 0,
        max_count: int = 1000,
        max_s: float = 10.0,
        *,
        name: str = "udp-attacker",
    ):
        host, port = target
        _check_loopback(host)
        super().__init__(rate_hz, max_count, max_s, name)
        self.target = (host, int(port))
        self.generator = generator
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.bytes_sent = 0
        self.received = 0
        self.received_bytes = 0
        self.received_frames = 0
        self.received_by_name: dict[str, int] = {}
        self._parser = MavlinkCodec(0, 0)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _emit(self, k: int) -> None:
        data = self.generator(self.rng)
        try:
            self.sock.sendto(data, self.target)
            self.bytes_sent += len(data)
        except OSError:
            self.errors += 1

    def _idle(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error from an earlier send
                self.errors += 1
                continue
            self.received += 1
            self.received_bytes += len(data)
            for m in self._parser.feed(data):
                self.received_frames += 1
                name = m.get_type()
                self.received_by_name[name] = self.received_by_name.get(name, 0) + 1

    def _finish(self) -> None:
        if self.sock.fileno() < 0:
            return
        time.sleep(0.05)  # answers still in flight
        self._idle()
        self.sock.close()

    def close(self) -> None:
        """Stop (bounded) and close the socket (also for an attacker never started)."""
        self.stop()
        if not self.is_alive():
            self._finish()


def _zenoh_client_config(endpoints: Sequence[str]):
    import zenoh

    for ep in endpoints:
        host = ep.split("/", 1)[-1].rsplit(":", 1)[0]
        _check_loopback(host)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("client"))
    cfg.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/delay", "0")
    return cfg


class ZenohAttacker(_Paced):
    """Puts ``generator(rng, observed)`` payloads on ``key_expr`` at ``rate_hz`` from its own Zenoh
    session (a client of ``endpoints``, e.g. the mocap publisher's listen endpoint
    ``tcp/127.0.0.1:PORT``), bounded by ``max_count`` and ``max_s``; deterministic by ``seed``
    given the same observations. It also subscribes to the key (remote puts only, so not its
    own) and keeps the newest valid genuine pose in :attr:`observed` (``genuine_seen`` of them):
    a stranger on the network sees the stream it spoofs."""

    def __init__(
        self,
        endpoints: Sequence[str],
        key_expr: str,
        rate_hz: float,
        generator: Callable[[np.random.Generator, MocapPose | None], bytes],
        seed: int = 0,
        max_count: int = 1000,
        max_s: float = 10.0,
        *,
        name: str = "zenoh-attacker",
    ):
        import zenoh

        cfg = _zenoh_client_config(endpoints)
        super().__init__(rate_hz, max_count, max_s, name)
        self.key_expr = key_expr
        self.generator = generator
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.observed: MocapPose | None = None
        self.genuine_seen = 0
        self._session = zenoh.open(cfg)
        try:
            self._pub = self._session.declare_publisher(
                key_expr, congestion_control=zenoh.CongestionControl.DROP
            )
            self._sub = self._session.declare_subscriber(
                key_expr, zenoh.handlers.RingChannel(64), allowed_origin=zenoh.Locality.REMOTE
            )
        except BaseException:
            self._session.close()
            raise

    def connected(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until someone subscribes to the key through our session."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._pub.matching_status.matching:
                return True
            time.sleep(0.01)
        return bool(self._pub.matching_status.matching)

    def observe(self) -> MocapPose | None:
        """Take the genuine poses queued on our subscriber; the newest valid one (or None)."""
        self._observe()
        return self.observed

    def close(self) -> None:
        """Stop (bounded) and close the session (also for an attacker never started)."""
        self.stop()
        if not self.is_alive() and not self._session.is_closed():
            self._finish()

    def _observe(self) -> None:
        while (sample := self._sub.try_recv()) is not None:
            try:
                pose = decode_pose(sample.payload.to_bytes())
            except Exception:
                continue
            if not pose.occluded:
                self.observed = pose
                self.genuine_seen += 1

    def _emit(self, k: int) -> None:
        self._observe()
        try:
            self._pub.put(self.generator(self.rng, self.observed))
        except Exception:
            self.errors += 1

    def _finish(self) -> None:
        if self._session.is_closed():
            return
        try:
            self._sub.undeclare()
            self._pub.undeclare()
        finally:
            self._session.close()
