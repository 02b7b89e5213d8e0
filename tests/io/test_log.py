"""Flight log: tlog readable by pymavlink's mavlogdump.py with our dialect, structured log
round trip, crash safety (a SIGKILLed writer loses at most the last 20 ms), the size limit and
disk errors (a full tmpfs, a read-only one, failing writes), and run-directory retention."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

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
    import dsam_companion.io.log as log_mod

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
