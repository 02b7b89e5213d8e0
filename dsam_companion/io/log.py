"""Flight log: every MAVLink frame in and out as a ``.tlog``, plus a structured, numpy-friendly log
of estimator and controller internals.

Crash safety: writers append to an in-memory buffer (cheap, no system call in the control
thread) and a background thread writes the buffers to the files every ``flush_interval_s / 2``
(and the writing thread itself flushes a buffer older than 1.5 x ``flush_interval_s``, should
the background thread be starved). A process that dies (SIGKILL included) therefore loses at
most about ``flush_interval_s`` (default 0.05 s) of data: written bytes are in the kernel's page
cache and survive the process. Surviving a power cut needs ``fsync``: set
``fsync_interval_s`` (the background thread calls it; default: every 1 s for :class:`FlightLog`).

**tlog** (pymavlink's format, readable by ``mavlogdump.py --dialect dsam``, MAVProxy, QGC):
for each frame an 8-byte big-endian timestamp (microseconds since the Unix epoch) followed by
the raw frame. :class:`~dsam_companion.io.mavlink.MavlinkLink` writes every frame it sends and
every frame it accepts; frames refused by the parser (bad CRC, unsigned commands, replays,
duplicates...) are not in the tlog, they are counted in the link's statistics.

**Structured log**: a directory with one append-only file ``<channel>.dslog`` per named
channel. File layout::

    b"DSAMSLOG"                     8 bytes magic
    uint32 little-endian N          length of the JSON header (padded so records start at a
                                    multiple of 8 bytes)
    N bytes JSON                    {"format": "dsam-structured-log", "version": 1,
                                     "channel": name, "itemsize": bytes per record,
                                     "fields": [{"name", "dtype", "shape", "unit"}, ...],
                                     "created_unix_s": ...}
    records                         fixed-size packed little-endian numpy records

:func:`read_structured_log` loads a directory into ``{channel: numpy structured array}``
(a torn last record, from a crash mid-write, is dropped); :func:`read_channel_header` gives the
field names, units and dtypes.
"""

from __future__ import annotations

import atexit
import json
import os
import re
import struct
import threading
import time
import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_FLUSH_INTERVAL_S = 0.05
_MAGIC = b"DSAMSLOG"
_FORMAT = "dsam-structured-log"
_VERSION = 1
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ALLOWED_DTYPES = ("f8", "f4", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "b1")

_open_files: weakref.WeakSet[_AppendFile] = weakref.WeakSet()


class LogError(ValueError):
    """A structured-log file or field definition is invalid."""


class _AppendFile:
    """An append-only file with an in-memory buffer, flushed by time."""

    def __init__(self, path: Path, flush_interval_s: float, header: bytes = b"", truncate: bool = True):
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if truncate else 0)
        self.path = path
        self.fd = os.open(path, flags, 0o644)
        self.flush_interval_s = flush_interval_s
        self._buf = bytearray()
        self._buf_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._first_unflushed = 0.0  # monotonic time of the oldest buffered byte
        self.closed = False
        self.bytes_written = 0
        if header:
            self._write_all(header)
        _open_files.add(self)

    def _write_all(self, data: bytes | bytearray) -> None:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.bytes_written += len(data)

    def append(self, data: bytes | bytearray) -> None:
        now = time.monotonic()
        with self._buf_lock:
            if self.closed:
                raise ValueError(f"{self.path}: log is closed")
            if not self._buf:
                self._first_unflushed = now
            self._buf += data
            stale = now - self._first_unflushed >= 1.5 * self.flush_interval_s
        if stale:
            self.flush(wait=False)

    def age_s(self, now: float) -> float:
        with self._buf_lock:
            return now - self._first_unflushed if self._buf else 0.0

    def flush(self, wait: bool = True) -> None:
        """Write the buffer. ``wait=False`` (the writer's own stale-buffer flush): return at once
        if another thread is writing or fsyncing this file -- a control loop must not wait on
        the disk; that thread's write, or the next, takes the buffer."""
        if not self._write_lock.acquire(blocking=wait):
            return
        try:
            with self._buf_lock:
                if not self._buf or self.fd < 0:
                    return
                buf, self._buf = self._buf, bytearray()
            self._write_all(buf)
        finally:
            self._write_lock.release()

    def fsync(self) -> None:
        with self._write_lock:
            if self.fd >= 0:
                os.fsync(self.fd)

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        with self._write_lock, self._buf_lock:
            self.closed = True
            os.close(self.fd)
            self.fd = -1
        _open_files.discard(self)


class _Flusher:
    """Background thread writing the buffers of its files every ``flush_interval_s / 2``."""

    def __init__(self, flush_interval_s: float, fsync_interval_s: float | None):
        self.files: list[_AppendFile] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.period_s = flush_interval_s / 2
        self.fsync_interval_s = fsync_interval_s
        self._thread = threading.Thread(target=self._run, name="dsam-log-flusher", daemon=True)
        self._thread.start()

    def add(self, f: _AppendFile) -> None:
        with self._lock:
            self.files.append(f)

    def _run(self) -> None:
        last_fsync = time.monotonic()
        while not self._stop.wait(self.period_s):
            with self._lock:
                files = [f for f in self.files if not f.closed]
            for f in files:
                try:
                    f.flush()
                except (OSError, ValueError):
                    pass
            if self.fsync_interval_s is not None and time.monotonic() - last_fsync >= self.fsync_interval_s:
                last_fsync = time.monotonic()
                for f in files:
                    try:
                        f.fsync()
                    except (OSError, ValueError):
                        pass

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@atexit.register
def _flush_all_at_exit() -> None:
    for f in list(_open_files):
        try:
            f.flush()
        except (OSError, ValueError):
            pass


# --------------------------------------------------------------------------------------------
# tlog
# --------------------------------------------------------------------------------------------
class TlogWriter:
    """Writes MAVLink frames in pymavlink's tlog format (8-byte big-endian Unix-epoch
    microseconds + raw frame). Thread-safe; see the module docstring for crash safety."""

    def __init__(
        self,
        path: str | Path,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        fsync_interval_s: float | None = None,
        *,
        _flusher: _Flusher | None = None,
    ):
        self.path = Path(path)
        self._file = _AppendFile(self.path, flush_interval_s)
        self._own_flusher = _flusher is None
        self._flusher = _flusher if _flusher is not None else _Flusher(flush_interval_s, fsync_interval_s)
        self._flusher.add(self._file)
        self.frames = 0

    def write_frame(self, frame: bytes | bytearray, t_unix_us: int | None = None) -> None:
        t = int(time.time() * 1e6) if t_unix_us is None else int(t_unix_us)
        self._file.append(struct.pack(">Q", t) + bytes(frame))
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


# --------------------------------------------------------------------------------------------
# Structured log
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Field:
    """One field of a channel: ``Field("p_b_world_m", "m", shape=(3,))``."""

    name: str
    unit: str = ""
    shape: tuple[int, ...] = ()
    dtype: str = "f8"

    def __post_init__(self) -> None:
        if not _FIELD_RE.match(self.name):
            raise LogError(f"field name {self.name!r} must be an identifier")
        if self.dtype not in _ALLOWED_DTYPES:
            raise LogError(
                f"field {self.name!r}: dtype must be one of {list(_ALLOWED_DTYPES)}, got {self.dtype!r}"
            )
        if not all(isinstance(n, int) and n >= 1 for n in self.shape):
            raise LogError(f"field {self.name!r}: shape must be a tuple of positive ints, got {self.shape!r}")


def _record_dtype(fields: Sequence[Field]) -> np.dtype:
    return np.dtype([(f.name, "<" + f.dtype if f.dtype != "b1" else "?", f.shape) for f in fields])


class Channel:
    """An append-only channel of fixed-size records. ``write(t_s=..., x=...)`` (all fields, by
    name) or ``write_values(v1, v2, ...)`` (in field order); ``write_array`` for many rows."""

    def __init__(self, path: Path, name: str, fields: Sequence[Field], flush_interval_s: float):
        if not _NAME_RE.match(name):
            raise LogError(f"channel name {name!r} must match {_NAME_RE.pattern}")
        names = [f.name for f in fields]
        if not fields or len(set(names)) != len(names):
            raise LogError(f"channel {name!r}: needs at least one field and unique field names, got {names}")
        self.name = name
        self.fields = tuple(fields)
        self.dtype = _record_dtype(fields)
        self._row = np.zeros(1, dtype=self.dtype)
        header = {
            "format": _FORMAT,
            "version": _VERSION,
            "channel": name,
            "itemsize": self.dtype.itemsize,
            "fields": [
                {"name": f.name, "dtype": f.dtype, "shape": list(f.shape), "unit": f.unit} for f in fields
            ],
            "created_unix_s": time.time(),
        }
        js = json.dumps(header).encode()
        pad = (-(len(_MAGIC) + 4 + len(js))) % 8
        js += b" " * pad
        self._file = _AppendFile(path, flush_interval_s, _MAGIC + struct.pack("<I", len(js)) + js)
        self.path = path
        self.records = 0

    def write(self, **values: Any) -> None:
        missing = [f.name for f in self.fields if f.name not in values]
        extra = [k for k in values if k not in self.dtype.names]
        if missing or extra:
            raise LogError(f"channel {self.name!r}: missing fields {missing}, unknown fields {extra}")
        row = self._row
        for k, v in values.items():
            row[k] = v
        self._file.append(row.tobytes())
        self.records += 1

    def write_values(self, *values: Any) -> None:
        if len(values) != len(self.fields):
            raise LogError(f"channel {self.name!r}: expected {len(self.fields)} values, got {len(values)}")
        row = self._row
        for f, v in zip(self.fields, values, strict=True):
            row[f.name] = v
        self._file.append(row.tobytes())
        self.records += 1

    def write_array(self, rows: np.ndarray) -> None:
        arr = np.asarray(rows)
        if arr.dtype != self.dtype:
            try:
                arr = arr.astype(self.dtype, casting="same_kind")
            except (TypeError, ValueError) as exc:
                raise LogError(f"channel {self.name!r}: rows do not match the channel dtype: {exc}") from None
        self._file.append(np.ascontiguousarray(arr).tobytes())
        self.records += len(arr)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class StructuredLog:
    """A directory of channels sharing one background flusher."""

    def __init__(
        self,
        directory: str | Path,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        fsync_interval_s: float | None = None,
        *,
        _flusher: _Flusher | None = None,
    ):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = flush_interval_s
        self._own_flusher = _flusher is None
        self._flusher = _flusher if _flusher is not None else _Flusher(flush_interval_s, fsync_interval_s)
        self.channels: dict[str, Channel] = {}

    def channel(self, name: str, fields: Sequence[Field | tuple]) -> Channel:
        """Create channel ``name`` (``fields``: :class:`Field` or ``(name, unit[, shape[, dtype]])``)."""
        if name in self.channels:
            raise LogError(f"channel {name!r} already exists in {self.directory}")
        fs = [f if isinstance(f, Field) else Field(*f) for f in fields]
        ch = Channel(self.directory / f"{name}.dslog", name, fs, self.flush_interval_s)
        self._flusher.add(ch._file)
        self.channels[name] = ch
        return ch

    def flush(self) -> None:
        for ch in self.channels.values():
            ch.flush()

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
        if self._own_flusher:
            self._flusher.stop()

    def __enter__(self) -> StructuredLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def read_channel_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of one ``.dslog`` file (plus ``data_offset``)."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:8] != _MAGIC:
            raise LogError(f"{path}: not a DSAM structured log (bad magic)")
        (n,) = struct.unpack("<I", head[8:12])
        js = fh.read(n)
    if len(js) != n:
        raise LogError(f"{path}: truncated header")
    try:
        header = json.loads(js)
    except json.JSONDecodeError as exc:
        raise LogError(f"{path}: header is not valid JSON: {exc}") from None
    if header.get("format") != _FORMAT or header.get("version") != _VERSION:
        raise LogError(
            f"{path}: unsupported format {header.get('format')!r} version {header.get('version')!r}"
        )
    header["data_offset"] = 12 + n
    return header


def read_channel(path: str | Path) -> np.ndarray:
    """One ``.dslog`` file as a numpy structured array (a torn last record is dropped)."""
    header = read_channel_header(path)
    fields = [Field(f["name"], f["unit"], tuple(f["shape"]), f["dtype"]) for f in header["fields"]]
    dtype = _record_dtype(fields)
    if dtype.itemsize != header["itemsize"]:
        raise LogError(f"{path}: itemsize {header['itemsize']} does not match its fields ({dtype.itemsize})")
    raw = Path(path).read_bytes()[header["data_offset"] :]
    n = len(raw) // dtype.itemsize
    return np.frombuffer(raw[: n * dtype.itemsize], dtype=dtype).copy()


def read_structured_log(path: str | Path) -> dict[str, np.ndarray]:
    """Load a structured-log directory (or a :class:`FlightLog` run directory, or one
    ``.dslog`` file) into ``{channel name: numpy structured array}``."""
    path = Path(path)
    if path.is_file():
        return {read_channel_header(path)["channel"]: read_channel(path)}
    if (path / "structured").is_dir():
        path = path / "structured"
    if not path.is_dir():
        raise LogError(f"{path}: no structured log here")
    return {read_channel_header(p)["channel"]: read_channel(p) for p in sorted(path.glob("*.dslog"))}


# --------------------------------------------------------------------------------------------
# One run's log
# --------------------------------------------------------------------------------------------
class FlightLog:
    """A run directory: ``flight.tlog`` and ``structured/`` sharing one flusher thread.

    ``log.tlog`` is passed to :class:`~dsam_companion.io.mavlink.MavlinkLink` (``tlog=``);
    ``log.channel(name, fields)`` creates a structured channel.
    """

    def __init__(
        self,
        run_dir: str | Path,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        fsync_interval_s: float | None = 1.0,
    ):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._flusher = _Flusher(flush_interval_s, fsync_interval_s)
        self.tlog = TlogWriter(self.run_dir / "flight.tlog", flush_interval_s, _flusher=self._flusher)
        self.structured = StructuredLog(self.run_dir / "structured", flush_interval_s, _flusher=self._flusher)

    @property
    def tlog_path(self) -> Path:
        return self.tlog.path

    def channel(self, name: str, fields: Sequence[Field | tuple]) -> Channel:
        return self.structured.channel(name, fields)

    def flush(self) -> None:
        self.tlog.flush()
        self.structured.flush()

    def close(self) -> None:
        self.tlog.close()
        self.structured.close()
        self._flusher.stop()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = [
    "Channel",
    "Field",
    "FlightLog",
    "LogError",
    "StructuredLog",
    "TlogWriter",
    "iter_tlog",
    "read_channel",
    "read_channel_header",
    "read_structured_log",
]
