"""MAVLink frames in pymavlink's tlog format: :class:`TlogWriter` and :func:`iter_tlog`."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .writer import DEFAULT_FLUSH_INTERVAL_S, _AppendFile, _Flusher


class TlogWriter:
    """Writes MAVLink frames in pymavlink's tlog format (8-byte big-endian Unix-epoch
    microseconds + raw frame). Thread-safe; see the package docstring of
    :mod:`dsam_companion.io.log` for crash safety and for what happens on a disk error
    (:meth:`write_frame` never raises because of the disk)."""

    def __init__(
        self,
        path: str | Path,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        fsync_interval_s: float | None = None,
        *,
        _flusher: _Flusher | None = None,
    ):
        self.path = Path(path)
        self._own_flusher = _flusher is None
        self._flusher = _flusher if _flusher is not None else _Flusher(flush_interval_s, fsync_interval_s)
        self._file = _AppendFile(self.path, flush_interval_s, guard=self._flusher.guard)
        self._flusher.add(self._file)
        self.frames = 0  # frames accepted into the log

    @property
    def stopped_reason(self) -> str | None:
        """Why this writer's log stopped writing (size limit, disk error), or None."""
        return self._file.guard.reason

    def write_frame(self, frame: bytes | bytearray, t_unix_us: int | None = None) -> None:
        if self._file.guard.reason is not None:
            return
        t = int(time.time() * 1e6) if t_unix_us is None else int(t_unix_us)
        if self._file.append(struct.pack(">Q", t) + bytes(frame)):
            self.frames += 1

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
        if self._own_flusher:
            self._flusher.stop()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _frame_len(buf: bytes | memoryview, i: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[i]`` from its header, or None."""
    if i + 3 > len(buf):
        return None
    magic = buf[i]
    if magic == 0xFD:
        return 10 + buf[i + 1] + 2 + (13 if buf[i + 2] & 0x01 else 0)
    if magic == 0xFE:
        return 6 + buf[i + 1] + 2
    return None


def iter_tlog(path: str | Path) -> Iterator[tuple[int, bytes]]:
    """Yield ``(t_unix_us, frame)`` from a tlog written by :class:`TlogWriter`; stops at a torn
    tail (a crash mid-write) or at the first record that is not a MAVLink frame."""
    data = Path(path).read_bytes()
    i = 0
    while i + 8 <= len(data):
        (t,) = struct.unpack_from(">Q", data, i)
        n = _frame_len(data, i + 8)
        if n is None or i + 8 + n > len(data):
            return
        yield t, data[i + 8 : i + 8 + n]
        i += 8 + n
