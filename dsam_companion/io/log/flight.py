"""One run's log: :class:`FlightLog`, a tlog and a structured log sharing one flusher thread,
one byte budget and one stop state."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .structured import Channel, Field, StructuredLog
from .tlog import TlogWriter
from .writer import DEFAULT_FLUSH_INTERVAL_S, _Flusher, _Guard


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
