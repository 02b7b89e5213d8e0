"""A flight's logs as one MCAP file (``dsam-companion export LOGDIR --mcap``), for Foxglove and
the other MCAP tools.

What goes in, one JSON-encoded channel (``jsonschema`` schema) per kind of message:

- every frame of every ``flight.tlog`` found: ``/<part>/mavlink/<MESSAGE_NAME>``, the decoded
  fields (pymavlink's names and units, DSAM dialect) plus ``_sysid``, ``_compid``, ``_seq`` and
  ``_frame_hex``, the raw frame as it is in the tlog (its signature included), so that the export
  loses nothing; a frame the dialect cannot decode goes to ``/<part>/mavlink/UNDECODED``;
- every channel of every structured log: ``/<part>/<channel>`` (``/companion/tick``, the SITL's
  ``/sitl/truth`` ground truth, ...), one message per record, vectors as arrays, NaN as null.

``<part>`` is ``companion`` or ``sitl`` for a loopback run directory (``companion/``,
``sitl/``), else the run directory's own name (``fly --log-dir``: ``companion``).

Times: a MAVLink message's log time is its tlog timestamp (Unix time, ns). A structured record
is stamped on the flight controller's clock (``t_fc_s``, ``t_s``); it is put on Unix time through
the ``DSAM_SENSOR`` frames of the same run's tlog (their ``sample_time_us`` against their tlog
time, interpolated: lockstep runs faster than the wall clock), or, without them, through the
log's creation time. Publish time = log time. Messages are written in log-time order, so every
channel is monotonic in time.

Needs the ``mcap`` package (``pip install 'dsam_companion[log]'``); it is imported only here.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .structured import read_channel, read_channel_header
from .tlog import iter_tlog

PROFILE = ""  # no ROS profile: plain JSON messages
MISSING_EXTRA = "the MCAP export needs the 'mcap' package: pip install 'dsam_companion[log]'"


class ExportError(ValueError):
    """A log directory that cannot be exported (the text says which and why)."""


def log_parts(log_dir: str | Path) -> list[tuple[str, Path]]:
    """``[(part name, run directory)]`` of a log directory: a loopback run directory's
    ``companion/`` and ``sitl/``, or the directory itself (a run with ``flight.tlog`` or
    ``structured/``)."""
    d = Path(log_dir)
    if not d.is_dir():
        raise ExportError(f"{d}: not a directory")
    parts = [(n, d / n) for n in ("companion", "sitl") if _is_run(d / n)]
    if not parts and _is_run(d):
        parts = [(d.resolve().name or "flight", d)]
    if not parts:
        raise ExportError(f"{d}: no flight log here (flight.tlog or structured/*.dslog)")
    return parts


def _is_run(d: Path) -> bool:
    return (d / "flight.tlog").is_file() or any((d / "structured").glob("*.dslog"))


_DECODE_ERRORS = (struct.error, IndexError, ValueError, TypeError, KeyError)


def _dialect():
    from ..dialect.generated import dsam

    mav = dsam.MAVLink(None)
    mav.robust_parsing = True
    return dsam, mav


def _clean(v):
    """JSON-safe: NaN/inf -> None, bytes -> list of ints, numpy -> Python."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        return _clean(v.item())
    return v


def _json_type(value) -> dict:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, (int, float)) or value is None:
        return {"type": ["number", "null"]}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, list):
        return {"type": "array", "items": _json_type(value[0]) if value else {}}
    return {}


def _schema(title: str, sample: dict) -> bytes:
    props = {k: _json_type(v) for k, v in sample.items()}
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def tlog_messages(tlog: Path) -> Iterator[tuple[str, int, dict]]:
    """``(message name, log time ns, JSON dict)`` for every frame of a tlog, in file order."""
    dsam, mav = _dialect()
    for t_us, frame in iter_tlog(tlog):
        try:
            msg = mav.decode(bytearray(frame))
            name = msg.get_type()
            body = {k: _clean(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
            body.update(_sysid=msg.get_srcSystem(), _compid=msg.get_srcComponent(), _seq=msg.get_seq())
        except (dsam.MAVError, *_DECODE_ERRORS):
            name, body = "UNDECODED", {}
        body["_frame_hex"] = frame.hex()
        yield name, int(t_us) * 1000, body


def fc_to_unix_ns(tlog: Path | None):
    """A function FC time (s, array) -> Unix time (ns, int64 array) from a tlog's DSAM_SENSOR
    frames (their ``sample_time_us`` against their tlog time, piecewise linear, made
    non-decreasing; slope 1 beyond the ends), or None when the tlog has fewer than two."""
    if tlog is None or not tlog.is_file():
        return None
    dsam, mav = _dialect()
    fc_us, unix_us = [], []
    for t_us, frame in iter_tlog(tlog):
        if len(frame) < 10 or frame[0] != 0xFD:
            continue
        if frame[7] | frame[8] << 8 | frame[9] << 16 != dsam.MAVLINK_MSG_ID_DSAM_SENSOR:
            continue
        try:
            m = mav.decode(bytearray(frame))
        except (dsam.MAVError, *_DECODE_ERRORS):  # a frame the dialect refuses carries no time
            continue
        fc_us.append(m.sample_time_us)
        unix_us.append(t_us)
    if len(fc_us) < 2:
        return None
    base_us = int(unix_us[0])
    fc = np.unwrap(np.asarray(fc_us, dtype=float), period=float(2**32))
    order = np.argsort(fc, kind="stable")
    xp = fc[order]
    fp = np.maximum.accumulate(np.asarray(unix_us, dtype=np.int64)[order] - base_us).astype(float)

    def convert(t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, float) * 1e6
        rel = np.interp(t, xp, fp)
        rel = np.where(t < xp[0], fp[0] + (t - xp[0]), rel)
        rel = np.where(t > xp[-1], fp[-1] + (t - xp[-1]), rel)
        return base_us * 1000 + np.round(rel * 1000).astype(np.int64)

    return convert


def structured_messages(path: Path, to_unix_ns) -> tuple[str, list[tuple[int, dict]]]:
    """``(channel name, [(log time ns, JSON dict)])`` of one ``.dslog`` file."""
    header = read_channel_header(path)
    data = read_channel(path)
    names = data.dtype.names
    t_name = next((n for n in ("t_fc_s", "t_s") if n in names), None)
    created_ns = int(round(header["created_unix_s"] * 1e9))
    if t_name is None or len(data) == 0:
        t_ns = np.full(len(data), created_ns, dtype=np.int64)
    elif to_unix_ns is not None:
        t_ns = to_unix_ns(data[t_name])
    else:
        t_ns = created_ns + np.round((data[t_name] - data[t_name][0]) * 1e9).astype(np.int64)
    cols = {}
    for n in names:
        vals = data[n].tolist()
        if data[n].dtype.kind == "f" and not np.all(np.isfinite(data[n])):
            vals = _clean(vals)
        cols[n] = vals
    rows = [{n: cols[n][i] for n in names} for i in range(len(data))]
    return header["channel"], list(zip(t_ns.tolist(), rows, strict=True))


def collect(log_dir: str | Path) -> dict[str, list[tuple[int, dict]]]:
    """Every message of a log directory by topic, each list in log-time order (stable: equal
    times keep file order)."""
    topics: dict[str, list[tuple[int, dict]]] = {}
    parts = log_parts(log_dir)
    tlogs = {name: d / "flight.tlog" for name, d in parts if (d / "flight.tlog").is_file()}
    clocks = {name: fc_to_unix_ns(p) for name, p in tlogs.items()}
    fallback = next((c for c in clocks.values() if c is not None), None)
    for name, d in parts:
        if name in tlogs:
            for msg_name, t_ns, body in tlog_messages(tlogs[name]):
                topics.setdefault(f"/{name}/mavlink/{msg_name}", []).append((t_ns, body))
        to_unix = clocks.get(name) or fallback
        for p in sorted((d / "structured").glob("*.dslog")):
            ch, msgs = structured_messages(p, to_unix)
            topics.setdefault(f"/{name}/{ch}", []).extend(msgs)
    for msgs in topics.values():
        msgs.sort(key=lambda m: m[0])
    return topics


def export_mcap(log_dir: str | Path, out: str | Path | None = None) -> tuple[Path, dict[str, int]]:
    """Write the MCAP file of a log directory (default ``LOGDIR/flight.mcap``); returns its path
    and the message count per topic. Raises :class:`ExportError` for a directory without logs
    and ImportError (text :data:`MISSING_EXTRA`) without the ``mcap`` package."""
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError:
        raise ImportError(MISSING_EXTRA) from None
    topics = collect(log_dir)
    out = Path(out) if out is not None else Path(log_dir) / "flight.mcap"
    tmp = out.with_name(out.name + ".part")
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="dsam_companion")
        ids = {}
        for topic, msgs in topics.items():
            sample = msgs[0][1] if msgs else {}
            sid = w.register_schema(name=topic.strip("/").replace("/", "."), encoding="jsonschema",
                                    data=_schema(topic, sample))  # fmt: skip
            ids[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        merged = sorted(
            ((t, topic, i) for topic, msgs in topics.items() for i, (t, _) in enumerate(msgs)),
            key=lambda x: x[0],
        )
        seq: dict[str, int] = {}
        for t_ns, topic, i in merged:
            n = seq.get(topic, 0)
            seq[topic] = n + 1
            data = json.dumps(topics[topic][i][1], allow_nan=False, separators=(",", ":")).encode()
            w.add_message(ids[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=n)
        w.finish()
    tmp.replace(out)
    return out, {k: len(v) for k, v in topics.items()}


__all__ = ["MISSING_EXTRA", "ExportError", "collect", "export_mcap", "fc_to_unix_ns", "log_parts"]
