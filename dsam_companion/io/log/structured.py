"""The structured log: one append-only ``<channel>.dslog`` file of fixed-size numpy records per
channel (:class:`StructuredLog`, :class:`Channel`, :class:`Field`) and its readers. The file
layout is in the package docstring of :mod:`dsam_companion.io.log`."""

from __future__ import annotations

import json
import re
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .writer import DEFAULT_FLUSH_INTERVAL_S, LogError, _AppendFile, _Flusher, _Guard, _os_error_text

_MAGIC = b"DSAMSLOG"
_FORMAT = "dsam-structured-log"
_VERSION = 1
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]*$")
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ALLOWED_DTYPES = ("f8", "f4", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "b1")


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
