"""The MCAP export of a run directory (``dsam-companion export LOGDIR --mcap``), read back with
the ``mcap`` package: every tlog frame once (by count and byte for byte), each channel in time
order, structured records on Unix time through the DSAM_SENSOR frames, NaN as null; bad input
is one line. The run directory is written here with the project's own log writer and codec
(a whole flight's export is tested in tests/experiments/test_review.py)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from dsam_companion.io.dialect.generated import dsam as dialect
from dsam_companion.io.log import Field, FlightLog, iter_tlog
from dsam_companion.io.log.mcap_export import ExportError, export_mcap
from dsam_companion.io.mavlink.codec import MavlinkCodec
from dsam_companion.io.mavlink.messages import controller_status_msg, sensor_msg

T0_US = 1_797_000_000_000_000  # a Unix time, us
N_SENSOR = 50


def _write_run(d: Path) -> dict:
    """A run directory: sensor frames every 2 ms of FC time but 5 ms apart on the wall clock
    (faster than real time, as lockstep), two frames logged out of time order (two threads),
    a signed frame, a NaN field, a frame with a broken CRC, and a structured tick channel."""
    fc = MavlinkCodec(1, 1)
    comp = MavlinkCodec(1, 191)
    signer = MavlinkCodec(1, 191, signing_key=bytes(range(32)))
    frames = []
    for k in range(N_SENSOR):
        f = fc.encode(sensor_msg(2000 * (k + 1), [0.1, 0.2, k], [0, 0, 9.81], [100.0] * 4, [0.0, 0.5]))
        frames.append((T0_US + 5000 * k, f))
    frames[10], frames[11] = (frames[11][0], frames[10][1]), (frames[10][0], frames[11][1])
    status = controller_status_msg(10, 3, 0, math.nan, 0.5, 1.0, 0)
    frames.append((T0_US + 3000, comp.encode(status)))
    text = dialect.MAVLink_statustext_message(6, b"armed by operator", 0, 0)
    frames.append((T0_US + 4000, signer.encode(text)))
    broken = bytearray(comp.encode(text))
    broken[-1] ^= 0xFF
    frames.append((T0_US + 6000, bytes(broken)))
    with FlightLog(d) as log:
        for t, f in frames:
            log.tlog.write_frame(f, t_unix_us=t)
        tick = log.channel("tick", [Field("t_fc_s", "s"), Field("p_m", "m", (3,)), Field("ok", "", (), "b1")])
        for k in range(20):
            tick.write(t_fc_s=0.002 * (k + 1), p_m=[k, math.nan if k == 3 else 0.0, 1.0], ok=True)
    return {"frames": frames}


def _read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            json.loads(schema.data)
            out.setdefault(channel.topic, []).append((msg.log_time, json.loads(msg.data)))
    return out


def test_every_tlog_frame_once_in_time_order(tmp_path):
    run = tmp_path / "companion"
    _write_run(run)
    path, counts = export_mcap(run)
    assert path == run / "flight.mcap"
    got = _read(path)
    assert {k: len(v) for k, v in got.items()} == counts
    mav = {t: v for t, v in got.items() if "/mavlink/" in t}
    assert sorted(mav) == [
        "/companion/mavlink/DSAM_CONTROLLER_STATUS",
        "/companion/mavlink/DSAM_SENSOR",
        "/companion/mavlink/STATUSTEXT",
        "/companion/mavlink/UNDECODED",
    ]
    want = Counter((t * 1000, f.hex()) for t, f in iter_tlog(run / "flight.tlog"))
    assert sum(want.values()) == N_SENSOR + 3
    assert Counter((t, b["_frame_hex"]) for msgs in mav.values() for t, b in msgs) == want
    for topic, msgs in got.items():
        times = [t for t, _ in msgs]
        assert times == sorted(times), topic
    sensors = [b for _, b in got["/companion/mavlink/DSAM_SENSOR"]]
    assert [b["sample_time_us"] for b in sensors][:3] == [2000, 4000, 6000]
    assert sensors[0]["_sysid"] == 1 and sensors[0]["_compid"] == 1
    assert got["/companion/mavlink/DSAM_CONTROLLER_STATUS"][0][1]["ee_pos_err_m"] is None  # NaN
    assert got["/companion/mavlink/STATUSTEXT"][0][1]["text"] == "armed by operator"  # signed
    assert got["/companion/mavlink/UNDECODED"][0][1].keys() == {"_frame_hex"}


def test_structured_records_on_unix_time_through_the_sensor_frames(tmp_path):
    run = tmp_path / "companion"
    _write_run(run)
    got = _read(export_mcap(run, tmp_path / "x.mcap")[0])
    ticks = got["/companion/tick"]
    assert len(ticks) == 20
    sensor_time = {b["sample_time_us"]: t for t, b in got["/companion/mavlink/DSAM_SENSOR"]}
    for t_ns, body in ticks:
        # the record at FC time t was stamped with the tlog time of the frame sampled at t
        # (frames 11 and 12 were logged in swapped order: their times are made monotonic)
        us = int(round(body["t_fc_s"] * 1e6))
        if us not in (22000, 24000):
            assert t_ns == sensor_time[us]
    assert ticks[3][1]["p_m"] == [3.0, None, 1.0]
    assert ticks[0][1]["ok"] is True


def test_a_loopback_layout_exports_both_sides(tmp_path):
    _write_run(tmp_path / "companion")
    _write_run(tmp_path / "sitl")
    (tmp_path / "record.npz").write_bytes(b"")  # the loopback's other files are not logs
    _, counts = export_mcap(tmp_path)
    assert counts["/companion/mavlink/DSAM_SENSOR"] == counts["/sitl/mavlink/DSAM_SENSOR"] == N_SENSOR
    assert counts["/sitl/tick"] == 20


def test_a_directory_without_logs_is_refused(tmp_path):
    with pytest.raises(ExportError, match="no flight log here"):
        export_mcap(tmp_path)
    assert list(tmp_path.iterdir()) == []


def _cli(*args, env=None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "dsam-companion"
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("case", ["missing", "empty", "no_format"])
def test_cli_bad_input_is_one_line(tmp_path, case):
    run = tmp_path / "run"
    run.mkdir()
    if case == "no_format":
        _write_run(run)
    target = tmp_path / "nowhere" if case == "missing" else run
    args = ["export", str(target)] + ([] if case == "no_format" else ["--mcap"])
    before = sorted(tmp_path.rglob("*"))
    res = _cli(*args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dsam-companion export: "), res.stderr
    assert sorted(tmp_path.rglob("*")) == before


def test_cli_without_the_mcap_package_is_one_line(tmp_path):
    run = tmp_path / "run"
    _write_run(run)
    fake = tmp_path / "site" / "mcap"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'mcap'\")\n")
    res = _cli("export", str(run), "--mcap", env={**os.environ, "PYTHONPATH": str(tmp_path / "site")})
    assert res.returncode == 2
    assert res.stderr.strip() == (
        "dsam-companion export: the MCAP export needs the 'mcap' package: pip install 'dsam_companion[log]'"
    )
    assert not (run / "flight.mcap").exists()


def test_cli_writes_and_counts(tmp_path):
    run = tmp_path / "run"
    _write_run(run)
    res = _cli("export", str(run), "--mcap", "--out", str(tmp_path / "f.mcap"))
    assert res.returncode == 0, res.stderr
    total = sum(len(v) for v in _read(tmp_path / "f.mcap").values())
    assert res.stdout.strip() == f"{tmp_path / 'f.mcap'}: {total} messages on 5 channels"
    assert total == N_SENSOR + 3 + 20
