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

from .flight import FlightLog
from .rundir import new_run_dir, prune_log_root
from .structured import Channel, Field, StructuredLog, read_channel, read_channel_header, read_structured_log
from .tlog import TlogWriter, iter_tlog
from .writer import DEFAULT_FLUSH_INTERVAL_S, LogError

__all__ = [
    "DEFAULT_FLUSH_INTERVAL_S",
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
