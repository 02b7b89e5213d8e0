"""Flight log: tlog readable by pymavlink's mavlogdump.py with our dialect, structured log
round trip, crash safety (a SIGKILLed writer loses at most the last 20 ms), the size limit and
disk errors (a full tmpfs, a read-only one, failing writes), and run-directory retention."""

from __future__ import annotations

import calendar
import contextlib
import errno
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dsam_companion.config.link import load_link
from dsam_companion.io import dialect as dialect_pkg
from dsam_companion.io.log import (
    Field,
    FlightLog,
    LogError,
    StructuredLog,
    TlogWriter,
    iter_tlog,
    new_run_dir,
    prune_log_root,
    read_channel_header,
    read_structured_log,
)
from dsam_companion.io.mavlink import MavlinkCodec, MavlinkLink, UdpTransport, dialect, rotor_speed_cmd

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"


def test_tlog_records_are_timestamped_frames(tmp_path: Path) -> None:
    codec = MavlinkCodec(1, 191)
    frames = [codec.encode(rotor_speed_cmd(1, 1, k, [k, k + 1, k + 2, k + 3])) for k in range(50)]
    with TlogWriter(tmp_path / "a.tlog") as tl:
        for k, f in enumerate(frames):
            tl.write_frame(f, t_unix_us=1_700_000_000_000_000 + 2000 * k)
    got = list(iter_tlog(tmp_path / "a.tlog"))
    assert [f for _, f in got] == frames
    assert [t for t, _ in got] == [1_700_000_000_000_000 + 2000 * k for k in range(50)]
    raw = (tmp_path / "a.tlog").read_bytes()
    assert raw[:8] == struct.pack(">Q", 1_700_000_000_000_000) and raw[8:] .startswith(frames[0])  # fmt: skip
    assert len(raw) == sum(8 + len(f) for f in frames)


def test_link_tlog_opens_with_mavlogdump_and_our_dialect(tmp_path: Path) -> None:
    """Both directions of a loopback link go into one tlog; pymavlink's own mavlogdump.py,
    run as a separate program with ``--dialect dsam``, decodes our custom messages."""
    dialect_pkg.install_dialect()
    assert dialect_pkg.dialect_installed()
    fc_t = UdpTransport(("127.0.0.1", 0))
    co_t = UdpTransport(("127.0.0.1", 0), fc_t.local_address)
    fc_t.remote = co_t.local_address
    log = FlightLog(tmp_path / "run")
    fc = MavlinkLink(load_link("sitl_udp"), fc_t)
    co = MavlinkLink(load_link("companion_udp"), co_t, tlog=log.tlog)
    try:
        n = 20
        for k in range(n):
            fc.send_sensor(
                2000 * k,
                [0.01 * k, 0.0, 0.0],
                [0.0, 0.0, 9.81],
                [1000.0 + k, 1000.0, 1000.0, 1000.0],
                [0.1, -0.1],
            )
        got = []
        deadline = time.monotonic() + 2.0
        while (
            len([m for m in got if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR]) < n
            and time.monotonic() < deadline
        ):
            time.sleep(0.002)
            got += co.poll()
        for k in range(n):
            co.send_rotor_speeds([500.0 + k, 500.0, 500.0, 500.0], 2000 * k)
            co.send_joint_positions([0.25, -0.5], 2000 * k)
        co.send_controller_status(123, dialect.DSAM_COMPANION_STATE_HOVER, 0, 0.004, 0.6, 3.2, 1)
    finally:
        fc.close()
        co.close()
        log.close()

    out = subprocess.run(
        [sys.executable, str(MAVLOGDUMP), "--dialect", "dsam", "--format", "json", str(log.tlog_path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    recs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    by_type: dict[str, list[dict]] = {}
    for r in recs:
        by_type.setdefault(r["meta"]["type"], []).append(r["data"])
    sensors = by_type["DSAM_SENSOR"]
    assert [s["sample_time_us"] for s in sensors] == [2000 * k for k in range(n)]
    assert [s["rotor_speed_decirad_s"][0] for s in sensors] == [10 * (1000 + k) for k in range(n)]
    rotor = by_type["DSAM_ROTOR_SPEED_CMD"]
    assert [r["rotor_speed_cmd_decirad_s"][0] for r in rotor] == [10 * (500 + k) for k in range(n)]
    assert all((r["target_system"], r["target_component"]) == (1, 1) for r in rotor)
    joints = by_type["DSAM_JOINT_POSITION_CMD"]
    assert len(joints) == n and np.allclose(joints[0]["joint_pos_cmd_rad"], [0.25, -0.5])
    (status,) = by_type["DSAM_CONTROLLER_STATUS"]
    assert status["state"] == dialect.DSAM_COMPANION_STATE_HOVER and status["deadline_misses"] == 1
    assert "HEARTBEAT" in by_type  # the peer's and our own
    # mavlogdump counted every frame we logged: nothing unreadable in the file
    assert len(recs) == len(list(iter_tlog(log.tlog_path)))


def test_structured_log_round_trip_with_units(tmp_path: Path) -> None:
    fields = [
        Field("t_s", "s"),
        Field("p_b_world_m", "m", (3,)),
        Field("q_b", "", (4,)),
        Field("tick", "", (), "u4"),
        Field("stale", "", (), "b1"),
    ]
    rng = np.random.default_rng(0)
    rows = []
    with StructuredLog(tmp_path / "s") as log:
        ekf = log.channel("ekf", fields)
        ctl = log.channel("control", [("t_s", "s"), ("omega_cmd_rad_s", "rad/s", (4,), "f4")])
        for k in range(300):
            row = (0.002 * k, rng.normal(size=3), rng.normal(size=4), k, k % 7 == 0)
            rows.append(row)
            if k % 2:
                ekf.write_values(*row)
            else:
                ekf.write(t_s=row[0], p_b_world_m=row[1], q_b=row[2], tick=row[3], stale=row[4])
            ctl.write(t_s=0.002 * k, omega_cmd_rad_s=[1, 2, 3, k])
        block = np.zeros(10, dtype=ekf.dtype)
        block["t_s"] = np.arange(10) + 100.0
        ekf.write_array(block)
    logs = read_structured_log(tmp_path / "s")
    assert set(logs) == {"ekf", "control"}
    e = logs["ekf"]
    assert len(e) == 310 and e.dtype.names == ("t_s", "p_b_world_m", "q_b", "tick", "stale")
    assert np.array_equal(e["t_s"][:300], [r[0] for r in rows])
    assert np.array_equal(e["p_b_world_m"][:300], np.array([r[1] for r in rows]))
    assert np.array_equal(e["tick"][:300], np.arange(300)) and e["tick"].dtype == np.uint32
    assert np.array_equal(e["stale"][:300], [r[4] for r in rows])
    assert np.array_equal(e["t_s"][300:], np.arange(10) + 100.0)
    assert logs["control"]["omega_cmd_rad_s"].dtype == np.float32
    assert np.array_equal(logs["control"]["omega_cmd_rad_s"][:, 3], np.arange(300, dtype=np.float32))
    hdr = read_channel_header(tmp_path / "s" / "ekf.dslog")
    assert [(f["name"], f["unit"], f["shape"]) for f in hdr["fields"]][:2] == [
        ("t_s", "s", []),
        ("p_b_world_m", "m", [3]),
    ]
    assert hdr["data_offset"] % 8 == 0


def test_structured_log_drops_a_torn_last_record_and_rejects_bad_input(tmp_path: Path) -> None:
    with StructuredLog(tmp_path) as log:
        ch = log.channel("x", [("t_s", "s"), ("v_m_s", "m/s", (2,))])
        for k in range(5):
            ch.write_values(float(k), [k, -k])
        with pytest.raises(LogError, match="missing fields"):
            ch.write(t_s=1.0)
        with pytest.raises(LogError, match="expected 2 values"):
            ch.write_values(1.0)
        with pytest.raises(LogError, match="already exists"):
            log.channel("x", [("t_s", "s")])
        with pytest.raises(LogError, match="identifier"):
            log.channel("y", [("bad name", "s")])
        with pytest.raises(LogError, match="dtype"):
            log.channel("z", [("t_s", "s", (), "f16")])
    with open(tmp_path / "x.dslog", "ab") as fh:
        fh.write(b"\x01\x02\x03")  # a crash mid-record
    x = read_structured_log(tmp_path)["x"]
    assert np.array_equal(x["t_s"], np.arange(5.0))
    (tmp_path / "junk.dslog").write_bytes(b"not a log at all")
    with pytest.raises(LogError, match="bad magic"):
        read_structured_log(tmp_path)


_WRITER = textwrap.dedent(
    """
    import os, struct, sys, time
    from dsam_companion.io.log import FlightLog
    from dsam_companion.io.mavlink import MavlinkCodec, rotor_speed_cmd

    run_dir, progress_path, mode = sys.argv[1], sys.argv[2], sys.argv[3]
    progress = os.open(progress_path, os.O_WRONLY | os.O_CREAT, 0o644)
    log = FlightLog(run_dir, fsync_interval_s=None)  # the default flush interval
    ch = log.channel("ekf", [("t_unix_s", "s"), ("k", "", (), "i8")])
    codec = MavlinkCodec(1, 191)
    k = 0
    t_next = time.monotonic()
    while True:  # 500 Hz, as the control loop
        t = time.time()
        log.tlog.write_frame(codec.encode(rotor_speed_cmd(1, 1, k, [1, 2, 3, 4])), int(t * 1e6))
        ch.write_values(t, k)
        # unbuffered record of what was produced (survives SIGKILL): count and time
        os.pwrite(progress, struct.pack("<qd", k + 1, t), 0)
        k += 1
        if mode == "idle" and k == 200:
            while True:
                time.sleep(1.0)  # no more writes: only the time-based flush can save the tail
        t_next += 0.002
        time.sleep(max(0.0, t_next - time.monotonic()))
    """
)
MAX_LOSS_S = 0.020  # the target: a killed companion loses <= 20 ms of its logs
# The kill is sent only when the writer's last record is at most this old, so that a writer the
# loaded machine had not scheduled for a while is not counted as a log that lost data.
WRITER_CURRENT_S = 0.003


def _start_writer(tmp_path: Path, mode: str, tag: str) -> tuple[subprocess.Popen, Path, Path]:
    run_dir, progress = tmp_path / f"run_{tag}", tmp_path / f"progress_{tag}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(run_dir), str(progress), mode], env=env)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and (not progress.exists() or progress.stat().st_size < 16):
        assert proc.poll() is None, "writer died on its own"
        time.sleep(0.01)
    return proc, run_dir, progress


def _progress(progress: Path) -> tuple[int, float]:
    fd = os.open(progress, os.O_RDONLY)
    try:
        return struct.unpack("<qd", os.pread(fd, 16, 0))
    finally:
        os.close(fd)


def _read_back(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Both logs' wall-clock stamps (s), after checking each is an intact prefix of what was
    produced."""
    tl = list(iter_tlog(run_dir / "flight.tlog"))
    ekf = read_structured_log(run_dir)["ekf"]
    assert np.array_equal(ekf["k"], np.arange(len(ekf)))
    codec = MavlinkCodec(2, 2)
    for k, (_, frame) in enumerate(tl):
        (m,) = codec.feed(frame)
        assert m.sample_time_us == k
    return ekf["t_unix_s"], np.array([t for t, _ in tl]) / 1e6


def test_sigkill_loses_at_most_20_ms_of_a_500_hz_channel(tmp_path: Path) -> None:
    """From outside: a process writing a channel and the tlog at 500 Hz with wall-clock stamps is
    SIGKILLed at random moments; what survives is an intact prefix whose last record is at most
    20 ms older than the kill."""
    rng = np.random.default_rng(14)
    losses = []
    for rep in range(4):
        proc, run_dir, progress = _start_writer(tmp_path, "busy", f"busy{rep}")
        try:
            time.sleep(0.3 + 0.3 * rng.random())
            deadline = time.monotonic() + 10.0
            t_kill = None
            while time.monotonic() < deadline:
                _, t_last = _progress(progress)
                if time.time() - t_last <= WRITER_CURRENT_S:
                    t_kill = time.time()
                    os.kill(proc.pid, signal.SIGKILL)
                    break
                time.sleep(0.0002)
            assert t_kill is not None, "the writer was never current for 10 s"
            assert proc.wait(timeout=10) == -signal.SIGKILL
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        n_produced, _ = _progress(progress)
        assert n_produced >= 100
        for times_s in _read_back(run_dir):
            assert len(times_s) > 0
            losses.append(t_kill - times_s[-1])
    assert max(losses) <= MAX_LOSS_S, [round(x * 1e3, 1) for x in losses]


def test_sigkill_after_the_writes_stopped_loses_nothing(tmp_path: Path) -> None:
    """A writer that went quiet is flushed by time alone: killed 0.5 s later, nothing is lost."""
    proc, run_dir, progress = _start_writer(tmp_path, "idle", "idle")
    try:
        deadline = time.monotonic() + 30.0
        while _progress(progress)[0] < 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)
        assert proc.poll() is None, "writer died on its own"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    ekf_t, tlog_t = _read_back(run_dir)
    assert len(ekf_t) == len(tlog_t) == _progress(progress)[0] == 200


def test_the_writer_never_waits_for_a_slow_fsync(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A control loop writing its log must not block while the flusher thread fsyncs a slow disk:
    a stale buffer is left for the flusher when the file is busy, and nothing is lost."""
    import dsam_companion.io.log.writer as log_mod

    real_fsync = log_mod.os.fsync
    fsync_s = 1.0

    def slow_fsync(fd: int) -> None:
        time.sleep(fsync_s)
        real_fsync(fd)

    monkeypatch.setattr(log_mod.os, "fsync", slow_fsync)
    log = FlightLog(tmp_path / "run", flush_interval_s=0.02, fsync_interval_s=0.05)
    ch = log.channel("tick", [Field("k", "", (), "u4")])
    longest, k = 0.0, 0
    t_end = time.monotonic() + 2.5 * fsync_s  # spans at least one slow fsync
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        ch.write(k=k)
        longest = max(longest, time.monotonic() - t0)
        k += 1
        time.sleep(0.002)
    log.close()
    assert longest < 0.25 * fsync_s, longest  # a blocked writer would wait ~fsync_s
    assert read_structured_log(tmp_path / "run")["tick"]["k"].tolist() == list(range(k))


# --------------------------------------------------------------------------------------------
# Size limit and disk errors
# --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _tmpfs(path: Path, size: str, options: str = "") -> Iterator[bool]:
    """A real small file system at ``path`` (we run as root); yields False where mounting is not
    allowed, and the caller then fakes the disk error."""
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (f",{options}" if options else "")
    ok = (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True
        ).returncode
        == 0
    )
    try:
        yield ok
    finally:
        if ok:
            subprocess.run(["umount", "-l", str(path)], check=True)


class _Errors:
    """``on_error`` recorder: each reason with the name of the thread that reported it."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def __call__(self, reason: str) -> None:
        self.calls.append((reason, threading.current_thread().name))


def _check_whole_records(run_dir: Path, n_ticks: int) -> tuple[int, int]:
    """Every file holds its header and whole records only, a prefix of what was written."""
    raw = (run_dir / "flight.tlog").read_bytes()
    tl = list(iter_tlog(run_dir / "flight.tlog"))
    assert sum(8 + len(f) for _, f in tl) == len(raw)  # no torn tail
    codec = MavlinkCodec(2, 2)
    assert [codec.feed(f)[0].sample_time_us for _, f in tl] == list(range(len(tl)))
    path = run_dir / "structured" / "tick.dslog"
    hdr = read_channel_header(path)
    assert (path.stat().st_size - hdr["data_offset"]) % hdr["itemsize"] == 0
    tick = read_structured_log(run_dir)["tick"]
    assert np.array_equal(tick["k"], np.arange(len(tick)))
    assert len(tl) <= n_ticks and len(tick) <= n_ticks
    return len(tl), len(tick)


def _fly(log: FlightLog, n: int, k0: int = 0) -> list[BaseException]:
    """Control ticks ``k0 .. k0 + n - 1``: one tlog frame and one record each; what they raised."""
    codec = MavlinkCodec(1, 191)
    ch = log.structured.channels.get("tick") or log.channel(
        "tick", [("t_s", "s"), ("k", "", (), "i8"), ("pad", "", (16,))]
    )
    raised = []
    for k in range(k0, k0 + n):
        try:
            log.tlog.write_frame(codec.encode(rotor_speed_cmd(1, 1, k, [1, 2, 3, 4])))
            ch.write_values(0.002 * k, k, np.zeros(16))
        except Exception as exc:  # noqa: BLE001 - the test counts them: there must be none
            raised.append(exc)
        if k % 50 == 0:
            time.sleep(0.005)  # let the flusher run
    return raised


def test_a_full_disk_stops_the_log_once_and_never_the_writer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    disk = tmp_path / "disk"
    with _tmpfs(disk, "256k") as mounted:
        if not mounted:  # no mount here: the same failure, raised by os.write past 256 KiB
            import dsam_companion.io.log.writer as log_mod

            real_write, written = os.write, [0]

            def write(fd: int, data: bytes) -> int:
                if written[0] + len(data) > 256 * 1024:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                written[0] += len(data)
                return real_write(fd, data)

            monkeypatch.setattr(log_mod.os, "write", write)
        errors = _Errors()
        log = FlightLog(disk / "run", flush_interval_s=0.02, fsync_interval_s=0.1, on_error=errors)
        n = 10_000  # ~2.2 MB of records for a 256 KiB disk
        raised = _fly(log, n)
        deadline = time.monotonic() + 5.0
        while log._flusher.alive and time.monotonic() < deadline:
            time.sleep(0.01)
        assert raised == []
        assert log.stopped_reason is not None and "No space left on device (ENOSPC)" in log.stopped_reason
        assert errors.calls == [(log.stopped_reason, errors.calls[0][1])]  # once
        # the flusher closed the files and ended by itself (it did not die: no exception)
        assert not log._flusher.alive
        assert log.tlog._file.closed and all(c._file.closed for c in log.structured.channels.values())
        frames, records = log.tlog.frames, log.structured.channels["tick"].records
        log.tlog.write_frame(b"\xfd" + bytes(20))  # later writes: no-ops
        log.structured.channels["tick"].write_values(0.0, -1, np.zeros(16))
        assert (log.tlog.frames, log.structured.channels["tick"].records) == (frames, records)
        log.close()
        log.close()
        n_tl, n_rec = _check_whole_records(disk / "run", n)
        assert 0 < n_tl < n and 0 < n_rec < n
        assert errors.calls == [(log.stopped_reason, errors.calls[0][1])]
        assert f"writing {disk / 'run'}" in log.stopped_reason


def test_the_size_limit_stops_the_log_at_a_record_boundary(tmp_path: Path) -> None:
    errors = _Errors()
    limit = 50_000
    log = FlightLog(tmp_path / "run", max_bytes=limit, on_error=errors)
    raised = _fly(log, 2000)
    log.close()
    assert raised == []
    assert log.stopped_reason == f"log stopped: size limit of {limit} bytes reached in {tmp_path / 'run'}"
    ((reason, thread),) = errors.calls
    assert reason == log.stopped_reason and thread == threading.current_thread().name  # the writer noticed
    on_disk = sum(p.stat().st_size for p in (tmp_path / "run").rglob("*") if p.is_file())
    assert on_disk == log.bytes_written and limit - 200 < on_disk <= limit
    n_tl, n_rec = _check_whole_records(tmp_path / "run", 2000)
    assert n_tl == log.tlog.frames and n_rec == log.structured.channels["tick"].records
    with pytest.raises(ValueError, match="max_bytes"):
        FlightLog(tmp_path / "bad", max_bytes=-1)


def test_on_error_may_log_and_may_raise(tmp_path: Path) -> None:
    """The caller's handler sends a STATUSTEXT (which goes into the tlog) and raises: neither
    reaches the writer, and the handler is still called once."""
    calls = []
    codec = MavlinkCodec(1, 191)

    def on_error(reason: str) -> None:
        calls.append(reason)
        log.tlog.write_frame(codec.encode(rotor_speed_cmd(1, 1, 0, [0, 0, 0, 0])))
        raise RuntimeError("handler bug")

    log = FlightLog(tmp_path / "run", max_bytes=10_000, on_error=on_error)
    assert _fly(log, 500) == []
    log.close()
    assert len(calls) == 1 and "size limit" in calls[0]
    _check_whole_records(tmp_path / "run", 500)


def test_failing_writes_and_fsyncs_stop_the_log_the_flusher_survives(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """EIO from the flusher's write and from its fsync: the log stops with the cause, the
    flusher closes every file and ends without an exception, the writer never sees it."""
    import dsam_companion.io.log.writer as log_mod

    hook_calls = []
    monkeypatch.setattr(threading, "excepthook", lambda args: hook_calls.append(args))
    for call in ("write", "fsync"):
        real = getattr(os, call)
        fail = {"on": False}

        def failing(fd: int, *a: Any, _real: Any = real, _fail: dict = fail) -> Any:
            if _fail["on"] and threading.current_thread().name == "dsam-log-flusher":
                raise OSError(errno.EIO, os.strerror(errno.EIO))
            return _real(fd, *a)

        monkeypatch.setattr(log_mod.os, call, failing)
        errors = _Errors()
        log = FlightLog(tmp_path / call, flush_interval_s=0.02, fsync_interval_s=0.02, on_error=errors)
        assert _fly(log, 200) == []
        log.flush()  # these 200 are on disk before the disk fails
        fail["on"] = True
        assert _fly(log, 2000, k0=200) == []
        deadline = time.monotonic() + 5.0
        while log._flusher.alive and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not log._flusher.alive and log.tlog._file.closed
        ((reason, thread),) = errors.calls
        verb = {"write": "writing", "fsync": "syncing"}[call]
        assert reason == log.stopped_reason and reason.startswith(
            f"log stopped: Input/output error (EIO) {verb}"
        )
        assert thread == "dsam-log-flusher"
        log.close()
        fail["on"] = False
        monkeypatch.setattr(log_mod.os, call, real)
        n_tl, n_rec = _check_whole_records(tmp_path / call, 2200)
        assert n_tl >= 200 and n_rec >= 200
    assert hook_calls == []


def test_a_read_only_log_directory_stops_the_log_at_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    disk = tmp_path / "ro"
    with _tmpfs(disk, "64k", "ro") as mounted:
        if not mounted:  # no mount here: the same failure, raised by os.open
            import dsam_companion.io.log.writer as log_mod

            def ro_open(*a: Any, **k: Any) -> int:
                raise OSError(errno.EROFS, os.strerror(errno.EROFS))

            monkeypatch.setattr(log_mod.os, "open", ro_open)
            disk.mkdir(exist_ok=True)
        errors = _Errors()
        log = FlightLog(disk, on_error=errors)  # the directory exists: only its files fail
        assert _fly(log, 100) == []
        log.close()
        assert log.stopped_reason is not None and "Read-only file system (EROFS)" in log.stopped_reason
        assert [r for r, _ in errors.calls] == [log.stopped_reason]
        assert log.tlog.frames == 0 and log.bytes_written == 0


# --------------------------------------------------------------------------------------------
# Run directories and retention
# --------------------------------------------------------------------------------------------
def test_new_run_dir_names_runs_by_utc_time(tmp_path: Path) -> None:
    root = tmp_path / "logs"
    t0 = time.time()
    a, b, c = new_run_dir(root), new_run_dir(root), new_run_dir(root)
    t1 = time.time()
    assert all(p.is_dir() and p.parent == root for p in (a, b, c))
    assert len({a, b, c}) == 3
    for p in (a, b, c):
        stamp = p.name.split("-")[0]
        t = calendar.timegm(time.strptime(stamp, "%Y%m%dT%H%M%SZ"))
        assert int(t0) - 1 <= t <= t1
        assert p.name == stamp or p.name.split("-")[1].isdigit()
    stamp = a.name.split("-")[0]
    (root / f"{stamp}-1").mkdir(exist_ok=True)
    (root / f"{stamp}-2").mkdir(exist_ok=True)
    assert new_run_dir(root).name != a.name  # never an existing directory


def _make_run(root: Path, name: str, n_bytes: int, mtime: float) -> Path:
    run = root / name
    (run / "structured").mkdir(parents=True)
    (run / "flight.tlog").write_bytes(b"x" * (n_bytes // 2))
    (run / "structured" / "tick.dslog").write_bytes(b"y" * (n_bytes - n_bytes // 2))
    for p in [run / "structured" / "tick.dslog", run / "flight.tlog", run / "structured", run]:
        os.utime(p, (mtime, mtime))
    return run


def test_prune_log_root_deletes_the_oldest_runs_but_never_the_current_one(tmp_path: Path) -> None:
    root = tmp_path / "logs"
    root.mkdir()
    now = time.time()
    runs = [_make_run(root, f"run{k}", 10_000, now - 1000 + 100 * k) for k in range(6)]
    # run1 was written most recently of the old ones: newest mtime inside it, not of its directory
    os.utime(runs[1] / "flight.tlog", (now - 1, now - 1))
    (root / "notes.txt").write_bytes(b"z" * 500)  # counted, never deleted
    os.symlink(runs[5], root / "latest")  # not followed, not deleted
    assert prune_log_root(root, 100_000) == []
    deleted = prune_log_root(root, 35_000, keep=runs[0])
    assert deleted == [runs[2], runs[3], runs[4]]  # run0 kept (the one being written), run1 is newer
    assert all(not p.exists() for p in deleted) and runs[0].exists() and runs[1].exists() and runs[5].exists()
    assert (root / "notes.txt").exists() and (root / "latest").is_symlink()
    total = sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and not p.is_symlink())
    assert total <= 35_000
    # nothing deletable is left but the kept run (given as a path inside it): over the limit
    assert prune_log_root(root, 0, keep=runs[0] / "structured") == [runs[5], runs[1]]
    assert runs[0].exists() and sorted(p.name for p in root.iterdir()) == ["latest", "notes.txt", "run0"]
    with pytest.raises(ValueError, match="max_total_bytes"):
        prune_log_root(root, -1)


def test_a_flight_log_in_a_new_run_dir_with_retention(tmp_path: Path) -> None:
    """How a service uses them: a run directory per flight, the root pruned before logging."""
    root = tmp_path / "logs"
    for k in range(5):
        run = new_run_dir(root)
        with FlightLog(run, max_bytes=40_000) as log:
            _fly(log, 1000)
        assert log.stopped_reason is not None and log.bytes_written <= 40_000
        os.utime(run, (time.time() - 100 + k, time.time() - 100 + k))
        prune_log_root(root, 100_000, keep=run)
        size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
        assert size <= 100_000
        assert run.exists()
    assert len(list(root.iterdir())) == 2
