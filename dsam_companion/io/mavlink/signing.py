"""MAVLink 2 signing: the signing clock, a signature check that verifies before it trusts the
timestamp, and the file that keeps the signing timestamps across restarts.

The timestamp file (``signing.timestamp_file`` of a link) is JSON in the format
``dsam-mavlink-signing-timestamps/1``: our outgoing timestamp, the last verified timestamp of
every incoming stream and a floor that a new stream must exceed. It is written atomically
(temporary file, then ``os.replace``; mode 0600), so a crash never leaves a half-written file.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ...config.core import ParameterError
from ..dialect.generated import dsam as dialect

if TYPE_CHECKING:
    from .codec import MavlinkCodec

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, MAVLink signing timestamp epoch
SIGNING_NEW_STREAM_MAX_AGE_10US = 60 * 100_000  # a new stream may be at most 60 s behind us


def signing_timestamp_now() -> int:
    """The MAVLink signing clock: 10 us units since 2015-01-01 UTC."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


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


TIMESTAMP_FILE_FORMAT = "dsam-mavlink-signing-timestamps/1"


def restore_timestamp_file(codec: MavlinkCodec, path: Path) -> None:
    """Restore ``codec``'s signing timestamps from ``path`` (a missing file is a first start).

    Raises :class:`ParameterError` (key ``signing.timestamp_file``) if the file cannot be read
    or is not a timestamp file: deleting it would let old signed frames be replayed."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise ParameterError(path, "signing.timestamp_file", f"cannot be read: {exc.strerror}") from None
    try:
        doc = json.loads(raw)
        if doc.get("format") != TIMESTAMP_FILE_FORMAT:
            raise ValueError("format")
        outgoing = int(doc["outgoing"])
        streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in doc["streams"]}
        floor = int(doc.get("floor", 0))
    except (ValueError, TypeError, KeyError, AttributeError):
        raise ParameterError(
            path,
            "signing.timestamp_file",
            f"not a signing timestamp file ({TIMESTAMP_FILE_FORMAT}); delete it only if no old signed frame "
            "can be replayed",
        ) from None
    codec.restore_signing_timestamps(outgoing, streams, max([floor, *streams.values()]))


def timestamp_state(codec: MavlinkCodec) -> tuple[int, tuple[tuple[tuple[int, int, int], int], ...], int]:
    """What the timestamp file holds for ``codec``: ``(outgoing, sorted streams, floor)``; equal
    states need no new write."""
    outgoing, streams = codec.signing_timestamps()
    floor = max([codec.mav.new_stream_floor, *streams.values()])
    return (outgoing, tuple(sorted(streams.items())), floor)


def write_timestamp_file(
    path: Path, state: tuple[int, tuple[tuple[tuple[int, int, int], int], ...], int]
) -> None:
    """Write a :func:`timestamp_state` to ``path`` atomically (temporary file, ``os.replace``;
    mode 0600). Raises what the file system raises."""
    outgoing, streams, floor = state
    doc = {
        "format": TIMESTAMP_FILE_FORMAT,
        "outgoing": outgoing,
        "floor": floor,
        "streams": [[*k, t] for k, t in streams],
    }
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, json.dumps(doc).encode("ascii"))
    finally:
        os.close(fd)
    os.replace(tmp, path)
