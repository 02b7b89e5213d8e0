"""The write path every log file shares: an append-only file with an in-memory buffer
(:class:`_AppendFile`), the byte budget and stop state of one log (:class:`_Guard`) and the
background thread that writes and fsyncs the buffers on a fixed schedule (:class:`_Flusher`).
Crash safety and disk-error handling are described in the package docstring of
:mod:`dsam_companion.io.log`."""

from __future__ import annotations

import atexit
import errno
import os
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path

DEFAULT_FLUSH_INTERVAL_S = 0.02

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
