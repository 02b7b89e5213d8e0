"""Flight log: every MAVLink frame in and out as a ``.tlog``, plus a structured, numpy-friendly log
of estimator and controller internals.

Crash safety: writers append to an in-memory buffer (cheap, no system call in the control
thread) and a background thread writes the buffers to the files every ``flush_interval_s / 2``
on a fixed schedule (and the writing thread itself flushes a buffer older than 1.5 x
``flush_interval_s``, should the background thread be starved). A process that dies (SIGKILL
included) therefore loses the records of the last ``flush_interval_s / 2`` plus however long the
flusher waits for a CPU (default ``flush_interval_s`` = 0.02 s: 10 ms plus scheduling): written
bytes are in the kernel's page cache and survive the process. Surviving a power cut needs
``fsync``: set ``fsync_interval_s`` (the background thread calls it; default: every 1 s for
:class:`FlightLog`).

Bounds and disk errors: a :class:`FlightLog` counts every byte of its files against
``max_bytes`` and stops, with one ``on_error(reason)`` call, at that limit or at the first
OSError (full disk, I/O error, read-only file system); the writers then do nothing and never
raise because of the disk (see :class:`FlightLog`). :func:`new_run_dir` makes one directory per
run under a log root and :func:`prune_log_root` keeps the root within a total size by deleting
the oldest runs.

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
import errno
import json
import os
import re
import shutil
import struct
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_FLUSH_INTERVAL_S = 0.02
_MAGIC = b"DSAMSLOG"
_FORMAT = "dsam-structured-log"
_VERSION = 1
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ALLOWED_DTYPES = ("f8", "f4", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "b1")

_open_files: weakref.WeakSet[_AppendFile] = weakref.WeakSet()


class LogError(ValueError):
    """A structured-log file or field definition is invalid."""


def _os_error_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0)
    return f"{exc.strerror or exc}" + (f" ({name})" if name else "")


class _Guard:
    """The byte budget and stop state shared by every file of one log (one flusher).

    :meth:`reserve` counts a record's bytes before it is buffered; the first refusal (budget
    exceeded) or disk error (:meth:`stop`) sets :attr:`reason` for good and calls ``on_error``
    once, outside every lock of the log (it may log, e.g. send a STATUSTEXT that lands in the
    tlog: that write is a no-op)."""

    def __init__(self, name: str, max_bytes: int | None, on_error: Callable[[str], None] | None):
        if max_bytes is not None and (
            isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 0
        ):
            raise ValueError(f"{name}: max_bytes must be an int >= 0 or None (got {max_bytes!r})")
        self.name = name
        self.max_bytes = max_bytes
        self.on_error = on_error
        self.total_bytes = 0
        self.reason: str | None = None
        self._lock = threading.Lock()
        self._notified = False

    def reserve(self, n: int) -> bool:
        with self._lock:
            if self.reason is not None:
                return False
            if self.max_bytes is not None and self.total_bytes + n > self.max_bytes:
                self.reason = f"log stopped: size limit of {self.max_bytes} bytes reached in {self.name}"
            else:
                self.total_bytes += n
                return True
        self.notify()
        return False

    def stop(self, reason: str) -> None:
        with self._lock:
            if self.reason is None:
                self.reason = reason
        self.notify()

    def notify(self) -> None:
        with self._lock:
            if self._notified or self.reason is None:
                return
            self._notified = True
            reason, cb = self.reason, self.on_error
        if cb is not None:
            try:
                cb(reason)
            except Exception:  # noqa: BLE001 - the caller's handler must not break the log
                pass


class _AppendFile:
    """An append-only file with an in-memory buffer, flushed by time. A file whose write fails
    is cut back to its last whole record and takes nothing more; its guard stops the log."""

    def __init__(
        self,
        path: Path,
        flush_interval_s: float,
        header: bytes = b"",
        truncate: bool = True,
        guard: _Guard | None = None,
    ):
        self.path = path
        self.flush_interval_s = flush_interval_s
        self.guard = guard if guard is not None else _Guard(str(path), None, None)
        self._buf = bytearray()
        self._buf_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._first_unflushed = 0.0  # monotonic time of the oldest buffered byte
        self.closed = False
        self.failed = False
        self.bytes_written = 0  # by this writer, header included
        self._size = 0  # the file's length: whole records only
        self.fd = -1
        if self.guard.reason is not None or not self.guard.reserve(len(header)):
            self.closed = True  # the log has stopped: an inert file
            return
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | (os.O_TRUNC if truncate else 0)
        try:
            self.fd = os.open(path, flags, 0o644)
            self._size = os.lseek(self.fd, 0, os.SEEK_END)
        except OSError as exc:
            if self.fd >= 0:
                os.close(self.fd)
                self.fd = -1
            self.closed = True
            self.guard.stop(f"log stopped: {_os_error_text(exc)} opening {path}")
            return
        _open_files.add(self)
        if header:
            self._write_buf(header)

    def _write_buf(self, data: bytes | bytearray) -> bool:
        """Write ``data`` (whole records) at the end; on an OSError cut the file back to where
        it was, mark it failed and stop the log. Call with ``_write_lock`` held (or alone)."""
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                n = os.write(self.fd, view[done:])
                if n <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += n
        except OSError as exc:
            self.failed = True
            if done:
                try:
                    os.ftruncate(self.fd, self._size)
                except OSError:
                    pass
            self.guard.stop(f"log stopped: {_os_error_text(exc)} writing {self.path}")
            return False
        finally:
            view.release()
        self._size += len(data)
        self.bytes_written += len(data)
        return True

    def append(self, data: bytes | bytearray) -> bool:
        """Buffer one or more whole records; False (and nothing buffered) once the log stopped."""
        guard = self.guard
        if guard.reason is not None or not guard.reserve(len(data)):
            return False
        now = time.monotonic()
        with self._buf_lock:
            if self.closed:
                if guard.reason is not None or self.failed:
                    return False
                raise ValueError(f"{self.path}: log is closed")
            if not self._buf:
                self._first_unflushed = now
            self._buf += data
            stale = now - self._first_unflushed >= 1.5 * self.flush_interval_s
        if stale:
            self.flush(wait=False)
        return True

    def age_s(self, now: float) -> float:
        with self._buf_lock:
            return now - self._first_unflushed if self._buf else 0.0

    def flush(self, wait: bool = True) -> None:
        """Write the buffer. ``wait=False`` (the writer's own stale-buffer flush): return at once
        if another thread is writing or fsyncing this file -- a control loop must not wait on
        the disk; that thread's write, or the next, takes the buffer. Never raises OSError."""
        if not self._write_lock.acquire(blocking=wait):
            return
        try:
            with self._buf_lock:
                if not self._buf or self.fd < 0:
                    return
                buf, self._buf = self._buf, bytearray()
            if not self.failed:
                self._write_buf(buf)
        finally:
            self._write_lock.release()

    def fsync(self) -> None:
        with self._write_lock:
            if self.fd >= 0 and not self.failed:
                try:
                    os.fsync(self.fd)
                except OSError as exc:
                    self.failed = True
                    self.guard.stop(f"log stopped: {_os_error_text(exc)} syncing {self.path}")

    def close(self) -> None:
        """Write what is buffered and close; never raises OSError."""
        if self.closed:
            return
        self.flush()
        with self._write_lock, self._buf_lock:
            if self.closed:
                return
            self.closed = True
            self._buf = bytearray()
            fd, self.fd = self.fd, -1
        if fd >= 0:
            try:
                os.close(fd)
            except OSError as exc:
                self.guard.stop(f"log stopped: {_os_error_text(exc)} closing {self.path}")
        _open_files.discard(self)


class _Flusher:
    """Background thread writing the buffers of its files every ``flush_interval_s / 2`` (on a
    fixed schedule, so a slow write does not push the next one back). Once its guard stops the
    log it writes what was accepted, closes every file and ends. No error ends it earlier: an
    unexpected one stops the log with its reason."""

    def __init__(
        self,
        flush_interval_s: float,
        fsync_interval_s: float | None,
        guard: _Guard | None = None,
    ):
        if not (flush_interval_s > 0.0):
            raise ValueError(f"flush_interval_s must be > 0 s (got {flush_interval_s})")
        self.files: list[_AppendFile] = []
        self.guard = guard if guard is not None else _Guard("log", None, None)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.period_s = flush_interval_s / 2
        self.fsync_interval_s = fsync_interval_s
        self._thread = threading.Thread(target=self._run, name="dsam-log-flusher", daemon=True)
        self._thread.start()

    def add(self, f: _AppendFile) -> None:
        with self._lock:
            self.files.append(f)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        last_fsync = next_t = time.monotonic()
        while True:
            next_t += self.period_s
            now = time.monotonic()
            if next_t < now:  # starved: write now, do not try to catch up
                next_t = now
            if self._stop.wait(next_t - now):
                return
            try:
                with self._lock:
                    files = [f for f in self.files if not f.closed]
                if self.guard.reason is None:
                    for f in files:
                        f.flush()
                    if (
                        self.fsync_interval_s is not None
                        and time.monotonic() - last_fsync >= self.fsync_interval_s
                    ):
                        last_fsync = time.monotonic()
                        for f in files:
                            f.fsync()
                if self.guard.reason is not None:
                    self._close_all()
                    return
            except Exception as exc:  # noqa: BLE001 - the flusher must not die silently
                self.guard.stop(f"log stopped: flusher error {exc!r}")

    def _close_all(self) -> None:
        with self._lock:
            files = list(self.files)
        for f in files:
            try:
                f.close()
            except Exception:  # noqa: BLE001 - close the others anyway
                pass

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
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
    microseconds + raw frame). Thread-safe; see the module docstring for crash safety and for
    what happens on a disk error (:meth:`write_frame` never raises because of the disk)."""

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
    name) or ``write_values(v1, v2, ...)`` (in field order); ``write_array`` for many rows.
    Once the log has stopped (size limit, disk error) the writes are cheap no-ops; they raise
    :class:`LogError` for a wrong record, never because of the disk."""

    def __init__(
        self,
        path: Path,
        name: str,
        fields: Sequence[Field],
        flush_interval_s: float,
        *,
        _guard: _Guard | None = None,
    ):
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
        self._file = _AppendFile(
            path, flush_interval_s, _MAGIC + struct.pack("<I", len(js)) + js, guard=_guard
        )
        self.path = path
        self.records = 0  # records accepted into the log

    def write(self, **values: Any) -> None:
        if self._file.guard.reason is not None:
            return
        missing = [f.name for f in self.fields if f.name not in values]
        extra = [k for k in values if k not in self.dtype.names]
        if missing or extra:
            raise LogError(f"channel {self.name!r}: missing fields {missing}, unknown fields {extra}")
        row = self._row
        for k, v in values.items():
            row[k] = v
        if self._file.append(row.tobytes()):
            self.records += 1

    def write_values(self, *values: Any) -> None:
        if self._file.guard.reason is not None:
            return
        if len(values) != len(self.fields):
            raise LogError(f"channel {self.name!r}: expected {len(self.fields)} values, got {len(values)}")
        row = self._row
        for f, v in zip(self.fields, values, strict=True):
            row[f.name] = v
        if self._file.append(row.tobytes()):
            self.records += 1

    def write_array(self, rows: np.ndarray) -> None:
        if self._file.guard.reason is not None:
            return
        arr = np.asarray(rows)
        if arr.dtype != self.dtype:
            try:
                arr = arr.astype(self.dtype, casting="same_kind")
            except (TypeError, ValueError) as exc:
                raise LogError(f"channel {self.name!r}: rows do not match the channel dtype: {exc}") from None
        if self._file.append(np.ascontiguousarray(arr).tobytes()):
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
        self.flush_interval_s = flush_interval_s
        self._own_flusher = _flusher is None
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            if self._own_flusher:
                raise
            _flusher.guard.stop(f"log stopped: {_os_error_text(exc)} creating {self.directory}")
        self._flusher = _flusher if _flusher is not None else _Flusher(flush_interval_s, fsync_interval_s)
        self.channels: dict[str, Channel] = {}

    def channel(self, name: str, fields: Sequence[Field | tuple]) -> Channel:
        """Create channel ``name`` (``fields``: :class:`Field` or ``(name, unit[, shape[, dtype]])``)."""
        if name in self.channels:
            raise LogError(f"channel {name!r} already exists in {self.directory}")
        fs = [f if isinstance(f, Field) else Field(*f) for f in fields]
        ch = Channel(
            self.directory / f"{name}.dslog", name, fs, self.flush_interval_s, _guard=self._flusher.guard
        )
        self._flusher.add(ch._file)
        self.channels[name] = ch
        return ch

    @property
    def stopped_reason(self) -> str | None:
        """Why this log stopped writing (size limit, disk error), or None."""
        return self._flusher.guard.reason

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

    Bounds and failures: every byte accepted into any of its files (headers included) counts
    towards ``max_bytes`` (None: no limit; :attr:`bytes_written`). The record that would exceed
    it, or the first OSError of a write, open, fsync or close (ENOSPC, EIO, EROFS...), stops the
    whole log: :attr:`stopped_reason` is set, ``on_error(reason)`` is called once, from whichever
    thread noticed (the control thread included: it must be cheap; what it raises is ignored;
    what it logs is dropped), the flusher writes what was accepted and closes the files, and every
    later write is a cheap no-op. Files keep their headers and whole records only (a failed
    write is cut back). No write method raises because of the disk, and no error ends the
    flusher early. A log that cannot even be started (its files cannot be created) is stopped
    from the constructor, which calls ``on_error``; only a run directory that cannot be created
    raises.
    """

    def __init__(
        self,
        run_dir: str | Path,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        fsync_interval_s: float | None = 1.0,
        max_bytes: int | None = None,
        on_error: Callable[[str], None] | None = None,
    ):
        self.run_dir = Path(run_dir)
        guard = _Guard(str(self.run_dir), max_bytes, on_error)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._flusher = _Flusher(flush_interval_s, fsync_interval_s, guard)
        self.tlog = TlogWriter(self.run_dir / "flight.tlog", flush_interval_s, _flusher=self._flusher)
        self.structured = StructuredLog(self.run_dir / "structured", flush_interval_s, _flusher=self._flusher)

    @property
    def tlog_path(self) -> Path:
        return self.tlog.path

    @property
    def max_bytes(self) -> int | None:
        return self._flusher.guard.max_bytes

    @property
    def bytes_written(self) -> int:
        """Bytes accepted into the log's files so far (written or about to be)."""
        return self._flusher.guard.total_bytes

    @property
    def stopped_reason(self) -> str | None:
        """Why the log stopped writing (size limit, disk error), or None while it writes."""
        return self._flusher.guard.reason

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


# --------------------------------------------------------------------------------------------
# Run directories and retention
# --------------------------------------------------------------------------------------------
def new_run_dir(root: str | Path) -> Path:
    """Create and return ``root/<UTC time %Y%m%dT%H%M%SZ>`` (``-1``, ``-2``... appended when
    that name exists), a fresh directory for one run's logs; ``root`` is created if needed."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    n = 0
    while True:
        path = root / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            n += 1


def _tree_size_and_mtime(path: Path) -> tuple[int, float]:
    """Total apparent size (bytes) of the files under ``path`` and the newest mtime in it,
    without following symbolic links."""
    st = path.lstat()
    size, newest = 0, st.st_mtime
    for dirpath, dirnames, filenames in os.walk(path, followlinks=False):
        for name in dirnames + filenames:
            try:
                s = os.lstat(os.path.join(dirpath, name))
            except OSError:
                continue
            newest = max(newest, s.st_mtime)
            if name in filenames:
                size += s.st_size
    return size, newest


def prune_log_root(root: str | Path, max_total_bytes: int, keep: str | Path | None = None) -> list[Path]:
    """Delete whole run directories under ``root``, least recently written first (the newest
    mtime of anything in a run), until the files under ``root`` total at most
    ``max_total_bytes``; never ``keep`` (the run being written) nor a directory holding it.
    Files directly in ``root`` count but are not deleted. Returns the directories deleted; one
    that cannot be deleted (permissions) is left and counted."""
    if isinstance(max_total_bytes, bool) or not isinstance(max_total_bytes, int) or max_total_bytes < 0:
        raise ValueError(f"prune_log_root: max_total_bytes must be an int >= 0 (got {max_total_bytes!r})")
    root = Path(root)
    keep_r = Path(keep).resolve() if keep is not None else None
    runs: list[tuple[float, str, Path, int]] = []
    total = 0
    for entry in sorted(root.iterdir()):
        if entry.is_dir() and not entry.is_symlink():
            size, newest = _tree_size_and_mtime(entry)
            total += size
            r = entry.resolve()
            if keep_r is None or not (keep_r == r or r in keep_r.parents):
                runs.append((newest, entry.name, entry, size))
        else:
            try:
                total += entry.lstat().st_size
            except OSError:
                pass
    deleted: list[Path] = []
    for _, _, path, size in sorted(runs):
        if total <= max_total_bytes:
            break
        shutil.rmtree(path, ignore_errors=True)
        if path.exists():
            total -= size - _tree_size_and_mtime(path)[0]  # what went before the error
        else:
            total -= size
            deleted.append(path)
    return deleted


__all__ = [
    "Channel",
    "Field",
    "FlightLog",
    "LogError",
    "StructuredLog",
    "TlogWriter",
    "iter_tlog",
    "new_run_dir",
    "prune_log_root",
    "read_channel",
    "read_channel_header",
    "read_structured_log",
]
