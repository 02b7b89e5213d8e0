"""The live view (``--live``), from outside: a flight started as a process of its own serves the
Foxglove WebSocket protocol; a client of ours (``websockets``, the protocol's JSON control
messages and binary message-data frames; protobuf payloads decoded with ``protobuf`` from the
advertised descriptors) subscribes to every advertised channel and measures each one's rate
against the ``rate_hz`` it advertises, and decodes every payload. ``--live`` without
``foxglove-sdk``, or on a port already taken, is one line and nothing is created.
"""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from dsam_companion.runtime.statemachine import State

# the protocol's subprotocol: foxglove-sdk >= 0.2x speaks it as foxglove.sdk.v1 (older servers
# and the original spec: foxglove.websocket.v1); the client offers both
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
RATE_TOLERANCE = 0.25  # measured rate within 25 % of the advertised one
EXPECTED_TOPICS = {
    "/tf",
    "/dsam/scene",
    "/dsam/scene_static",
    "/dsam/ee_error",
    "/dsam/force",
    "/dsam/rotors",
    "/dsam/joints",
    "/dsam/state",
    "/dsam/latency",
}
STATE_NAMES = {s.value for s in State} | {"SIM"}
ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _decoder(channel: dict):
    """payload bytes -> a decoded message (dict for JSON, a protobuf message otherwise)."""
    if channel["encoding"] == "json":
        return lambda b: json.loads(b.decode())
    assert channel["encoding"] == "protobuf", channel["encoding"]
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString


async def _session(port: int, listen_s: float, connect_timeout_s: float, warmup_s: float, until_state, max_s):
    """Connect (retrying until the server is up), subscribe to every advertised channel, and
    collect (receive time, decoded payload) per topic from ``warmup_s`` after the subscription
    for ``listen_s`` (the rate window), and on (at most ``max_s`` in all, or until the server
    closes) until a ``/dsam/state`` message shows ``until_state`` (None: no more)."""
    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=2
            )
            break
        except (TimeoutError, OSError, websockets.exceptions.WebSocketException):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)
    async with ws:
        assert ws.subprotocol in SUBPROTOCOLS
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channels: dict[int, dict] = {}
        while set(c["topic"] for c in channels.values()) < EXPECTED_TOPICS:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        by_sub = {s["id"]: channels[s["channelId"]] for s in subs}
        decoders = {sid: _decoder(c) for sid, c in by_sub.items()}
        got: dict[str, list] = {c["topic"]: [] for c in channels.values()}
        t_start = time.monotonic() + warmup_s
        t_end, t_max = t_start + listen_s, t_start + max(listen_s, max_s)
        seen = until_state is None
        while (now := time.monotonic()) < t_end or (not seen and now < t_max):
            try:
                frame = await asyncio.wait_for(ws.recv(), 5)
            except websockets.exceptions.ConnectionClosed:
                assert now > t_end, "the server closed within the rate window"
                break
            if isinstance(frame, str):
                continue
            assert frame[0] == 0x01, frame[:1]  # message data
            sid, _t_ns = struct.unpack_from("<IQ", frame, 1)
            now = time.monotonic()
            if now >= t_start:
                topic = by_sub[sid]["topic"]
                got[topic].append((now, msg := decoders[sid](frame[13:])))
                seen = seen or (topic == "/dsam/state" and msg["state"] == until_state)
        return info, list(channels.values()), got


def _listen(
    port: int, listen_s: float, connect_timeout_s: float, warmup_s: float = 2.0, until_state=None, max_s=0.0
):
    return asyncio.run(_session(port, listen_s, connect_timeout_s, warmup_s, until_state, max_s))


def _check_rates(channels: list[dict], got: dict, listen_s: float) -> dict[str, float]:
    """Every advertised channel came at its advertised rate (within RATE_TOLERANCE) in the
    rate window (the first ``listen_s`` collected)."""
    rates = {}
    t0 = min(t for msgs in got.values() for t, _ in msgs[:1])
    for c in channels:
        stated = float(c["metadata"]["rate_hz"])
        times = [t for t, _ in got[c["topic"]] if t < t0 + listen_s]
        assert len(times) >= 2, (c["topic"], len(times))
        measured = len(times) / listen_s if stated >= 5 else (len(times) - 1) / (times[-1] - times[0])
        rates[c["topic"]] = measured
        assert abs(measured - stated) <= RATE_TOLERANCE * stated, (c["topic"], stated, measured)
    return rates


def _check_content(got: dict, speed_bounds: tuple[float, float]) -> None:
    lo, hi = speed_bounds
    for _, m in got["/dsam/rotors"]:
        assert (m["speed_min_rad_s"], m["speed_max_rad_s"]) == (lo, hi)
        for w in m["cmd_rad_s"] or []:  # null: no command (on the ground, not armed)
            assert w is not None and lo - 1.0 <= w <= hi + 1.0, m
        for w in m["measured_rad_s"] or []:  # stopped on the ground
            assert w is not None and 0.0 <= w <= hi + 1.0, m
    for _, m in got["/dsam/state"]:
        assert m["state"] in STATE_NAMES and isinstance(m["failsafe_causes"], list)
    for _, m in got["/dsam/joints"]:
        assert len(m["eta_rad"]) == 2 and all(abs(e) < math.pi for e in m["eta_rad"])
    for _, m in got["/dsam/force"]:
        assert math.isfinite(m["f_norm_n"])
    for _, tf in got["/tf"]:
        names = [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms]
        assert names == [("world", "base"), ("base", "arm"), ("arm", "ee")]
        for t in tf.transforms:
            r = t.rotation
            assert abs(r.x**2 + r.y**2 + r.z**2 + r.w**2 - 1.0) < 1e-6
    for _, scene in got["/dsam/scene"]:
        ids = {e.id for e in scene.entities}
        assert {"vehicle", "arm", "ee", "contact_force"} <= ids
        vehicle = next(e for e in scene.entities if e.id == "vehicle")
        assert len(vehicle.cylinders) == 4 and vehicle.frame_id == "base"
    for _, scene in got["/dsam/scene_static"]:
        path = next(e for e in scene.entities if e.id == "ee_reference_path")
        assert len(path.lines[0].points) > 10


def _ee_errors(got: dict) -> np.ndarray:
    return np.array([m["ee_pos_error_m"] for _, m in got["/dsam/ee_error"]], dtype=float)


def _wait_line(proc: subprocess.Popen, pattern: str, timeout_s: float) -> re.Match:
    """Read the process's stderr until a line matches (the rest is drained by a thread)."""
    found: list = []
    done = threading.Event()

    def reader():
        for line in proc.stderr:
            if not found and (m := re.search(pattern, line)):
                found.append(m)
                done.set()
        done.set()

    threading.Thread(target=reader, daemon=True).start()
    done.wait(timeout_s)
    assert found, f"no line matching {pattern!r} within {timeout_s} s (exit {proc.poll()})"
    return found[0]


def _stop(proc: subprocess.Popen) -> None:
    """End the process and what it started (its own session: the SITL, the companion)."""
    for sig, wait_s in ((signal.SIGINT, 20), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait_s)
            os.killpg(proc.pid, signal.SIGKILL)  # anything of its session still there
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            pass
        return


@pytest.mark.xdist_group("realtime")
def test_dsam_sim_run_live_serves_every_channel_at_its_rate(tmp_path):
    """``dsam-sim run hover_disturbed --live``: the in-process flight (paced to the wall clock)
    seen by a Foxglove WebSocket client: every channel at its rate, every payload decodes, the
    rotor speeds within their bounds, the EE error small (the truth of a good flight)."""
    from experiments.runner import quiet_load_vehicle

    proc = subprocess.Popen(
        [sys.executable, "-m", "experiments.cli", "run", "hover_disturbed", "--out", str(tmp_path / "run"),
         "--quiet", "--live", "--live-port", "0"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        port = int(_wait_line(proc, r"live view on ws://127\.0\.0\.1:(\d+)", 120).group(1))
        listen_s = 6.0
        info, channels, got = _listen(port, listen_s, connect_timeout_s=20)
    finally:
        _stop(proc)
    assert info["name"] == "dsam-sim"
    assert {c["topic"] for c in channels} == EXPECTED_TOPICS
    _check_rates(channels, got, listen_s)
    r = quiet_load_vehicle("sim_nominal").rotors
    _check_content(got, (r.speed_min_rad_s, r.speed_max_rad_s))
    err = _ee_errors(got)
    assert np.all(np.isfinite(err)) and err.max() < 0.1, err.max()
    assert {m["state"] for _, m in got["/dsam/state"]} == {"SIM"}
    assert all(math.isnan(m["tick_latency_ms"] or math.nan) for _, m in got["/dsam/latency"])


@pytest.mark.xdist_group("realtime")
def test_companion_live_against_the_sitl_serves_every_channel_at_its_rate(tmp_path):
    """``dsam-sim loopback --live``: the companion process (``fly --live``) against the SITL
    (lockstep: the flight itself does not depend on this machine's load; the view's rates are
    wall-clock rates either way), seen by a Foxglove WebSocket client during the flight: every
    channel at its rate, payloads that decode, the companion's states, rotor commands within
    bounds, a finite EE error (small in flight), measured tick latencies; and the flight still
    completes. (Its latency with and without the view: ``tools/bench_runtime.py --compare-no-live``.)"""
    from dsam_companion.config.campaign import load_campaign
    from experiments.runner import quiet_load_vehicle

    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "experiments.cli", "loopback", "--out", str(tmp_path / "lb"),
         "--campaign", "sitl_eight_short", "--free-ports", "--live", "--live-port", str(port)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        _wait_line(proc, rf"live view on ws://127\.0\.0\.1:{port}", 180)
        listen_s = 8.0
        info, channels, got = _listen(
            port, listen_s, connect_timeout_s=20, warmup_s=3.0, until_state=State.TRAJECTORY.value, max_s=240
        )
        code = proc.wait(300)
    finally:
        _stop(proc)
    assert code == 0  # the flight was flown to the disarm with the view on
    assert info["name"] == "dsam-companion"
    assert {c["topic"] for c in channels} == EXPECTED_TOPICS
    _check_rates(channels, got, listen_s)
    r = quiet_load_vehicle(load_campaign("sitl_eight_short").vehicle).rotors
    _check_content(got, (r.speed_min_rad_s, r.speed_max_rad_s))
    states = [m["state"] for _, m in got["/dsam/state"]]
    assert set(states) <= {s.value for s in State}
    err = _ee_errors(got)
    state_at = {m["t_s"]: m["state"] for _, m in got["/dsam/state"]}  # the same snapshots
    in_air = [
        state_at.get(m["t_s"]) in (State.HOVER.value, State.TRAJECTORY.value)
        for _, m in got["/dsam/ee_error"]
    ]
    flying = np.array(in_air)
    assert np.all(np.isfinite(err)) and flying.any(), set(states)
    assert err[flying].max() < 0.1, err[flying].max()
    lat = [m["tick_latency_ms"] for _, m in got["/dsam/latency"]]
    assert all(v is not None and 0.0 < v < 1000.0 for v in lat)
    assert {m["deadline_ms"] for _, m in got["/dsam/latency"]} == {2.0}


def _fly_without_foxglove(args: list[str], module: str) -> subprocess.CompletedProcess:
    """Run a CLI's main with foxglove made unimportable (as on a Pi without the live extra)."""
    code = (
        "import sys; sys.modules['foxglove'] = None\n"
        f"from {module} import main\n"
        f"raise SystemExit(main({args!r}))\n"
    )
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_live_without_foxglove_sdk_is_one_line_and_nothing_starts(tmp_path):
    cases = [
        ("dsam_companion.runtime.cli", ["fly", "--campaign", "sitl_eight_short", "--log-dir"], "dsam-companion"),
        ("experiments.cli", ["run", "hover_disturbed", "--out"], "dsam-sim"),
        ("experiments.cli", ["loopback", "--free-ports", "--out"], "dsam-sim"),
    ]  # fmt: skip
    for i, (module, args, prog) in enumerate(cases):
        out = tmp_path / f"out{i}"
        r = _fly_without_foxglove([*args, str(out), "--live"], module)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, r.stderr
        assert len(lines) == 1 and lines[0].startswith(f"{prog}: --live needs the foxglove-sdk package"), (
            lines
        )
        assert "dsam_companion[live]" in lines[0] and "Traceback" not in r.stderr
        assert not out.exists()  # nothing created by the refused start


def test_live_on_a_taken_port_is_one_line_and_nothing_starts(tmp_path):
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", "sitl_eight_short",
             "--log-dir", str(tmp_path / "logs"), "--live", "--live-port", str(port)],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"dsam-companion: --live-host/--live-port: cannot listen on 127.0.0.1:{port}")
    assert not (tmp_path / "logs").exists()


def test_live_port_argument_is_checked():
    r = subprocess.run(
        [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", "x", "--log-dir", "/tmp/x",
         "--live", "--live-port", "70000"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2 and "a TCP port 0..65535 is needed, got '70000'" in r.stderr


def test_ee_position_and_quaternions_match_the_model():
    """The view's numpy EE position equals the model's (CasADi) kinematics; its arm rotation is
    R_BA = R_y(eta1) R_x(eta2); Foxglove's quaternion order is (x, y, z, w)."""
    from foxglove import messages

    from dsam_companion.model import DSAMModel
    from dsam_companion.model.so3 import quat_to_rot_np
    from dsam_companion.runtime.live import arm_quat, ee_position, fox_quat
    from experiments.runner import quiet_load_vehicle

    vehicle = quiet_load_vehicle("sim_nominal")
    model = DSAMModel(vehicle)
    rng = np.random.default_rng(1)
    for _ in range(5):
        qb = rng.normal(size=4)
        q = np.r_[rng.normal(size=3), qb / np.linalg.norm(qb), rng.uniform(-1, 1, size=2)]
        np.testing.assert_allclose(ee_position(q, vehicle), model.ee_pose(q)[0], atol=1e-12)
        a, b = q[7], q[8]
        Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
        np.testing.assert_allclose(quat_to_rot_np(arm_quat(q[7:9])), Ry @ Rx, atol=1e-12)
    wire = fox_quat([0.1, 0.2, 0.3, 0.4], messages).encode()  # protobuf: x=1, y=2, z=3, w=4 (doubles)
    fields = {wire[i] >> 3: struct.unpack_from("<d", wire, i + 1)[0] for i in range(0, len(wire), 9)}
    assert fields == {1: 0.2, 2: 0.3, 3: 0.4, 4: 0.1}


def _layout_leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _layout_leaves(node["first"]) + _layout_leaves(node["second"])


def test_the_layout_file_shows_only_what_the_view_advertises():
    """docs/foxglove/dsam_layout.json (the Foxglove app's Import layout): every panel of its
    mosaic is configured, every plotted message path names a channel of the view and a field
    of that channel's schema, the 3-D panel shows the scene channels and follows a frame the
    view sends."""
    from dsam_companion.runtime.live import PLOT_SCHEMAS

    layout = json.loads((ROOT / "docs" / "foxglove" / "dsam_layout.json").read_text())
    cfg = layout["configById"]
    assert sorted(_layout_leaves(layout["layout"])) == sorted(cfg)
    three_d = cfg["3D!dsam"]
    assert set(three_d["topics"]) == {"/dsam/scene", "/dsam/scene_static"} <= EXPECTED_TOPICS
    assert three_d["followTf"] in {"world", "base", "arm", "ee"}
    plotted = [p["value"] for c in cfg.values() for p in c.get("paths", [])]
    raw = [c["topicPath"] for c in cfg.values() if "topicPath" in c]
    assert len(plotted) >= 20 and raw
    for path in plotted + raw:
        topic, _, field = path.partition(".")
        assert topic in PLOT_SCHEMAS, path
        node = PLOT_SCHEMAS[topic]
        for part in re.sub(r"\[\d+\]", "", field).split("."):
            assert part in node["properties"], path
            node = node["properties"][part]
        if path in plotted:  # a plot shows numbers: an array's element, never the array
            assert ("[" in field) == ("array" in node["type"]), path


def _pids_of_publishers(shm_name: str) -> list[int]:
    """The publisher processes serving ``shm_name`` (from ``ps``, as an operator would look)."""
    ps = subprocess.run(
        ["ps", "-ww", "-eo", "pid=,stat=,args="], capture_output=True, text=True, check=True
    ).stdout
    out = []
    for line in ps.splitlines():
        pid, stat, args = line.split(None, 2)
        if "live_publisher" in args and not stat.startswith("Z"):
            env = Path(f"/proc/{pid}/fd")
            try:  # the one holding this segment mapped or open
                maps = Path(f"/proc/{pid}/maps").read_text()
            except OSError:
                continue
            if shm_name in maps or any(shm_name in os.readlink(env / f) for f in os.listdir(env)):
                out.append(int(pid))
    return out


def _segments(pid: int) -> list[str]:
    return sorted(p.name for p in Path("/dev/shm").glob(f"dsam_live_{pid}_*"))


def test_sigkilled_companion_leaves_no_shared_memory_and_no_publisher(tmp_path):
    """``fly --live`` (waiting for its FC) SIGKILLed: seen from outside (``ps``, ``/dev/shm``),
    its publisher process ends and its shared-memory segment is gone within seconds."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", "sitl_eight_short",
         "--log-dir", str(tmp_path / "logs"), "--live", "--live-port", "0", "--max-duration", "120"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        port = int(_wait_line(proc, r"live view on ws://127\.0\.0\.1:(\d+)", 120).group(1))
        segs = _segments(proc.pid)
        assert len(segs) == 1, segs
        deadline = time.monotonic() + 15  # the publisher maps the segment once told its name
        while not (pubs := _pids_of_publishers(segs[0])) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(pubs) == 1, pubs
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # the publisher serves the port the companion printed
        os.kill(proc.pid, signal.SIGKILL)  # the companion alone: no chance to clean up
        proc.wait(10)
        deadline = time.monotonic() + 15
        while (_segments(proc.pid) or _pids_of_publishers(segs[0])) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _segments(proc.pid) == [] and _pids_of_publishers(segs[0]) == []
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=2).close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


_HAMMER = """
import sys, numpy as np
from multiprocessing import shared_memory
from dsam_companion.runtime.live import Seqlock, _untrack
shm = shared_memory.SharedMemory(name=sys.argv[1]); _untrack(shm)
lock, n, k = Seqlock(shm.buf, int(sys.argv[2])), int(sys.argv[2]), 0
rec = np.empty(n)
while True:  # until killed
    k += 1
    lock.begin(); rec.fill(k); lock.data[:] = rec; lock.end()
"""


def test_seqlock_reader_never_sees_a_mixed_record():
    """A writer process hammering records (every float of record k equals k) while this process
    reads: an unguarded copy does tear (the test can fail), the seqlock's read never does, and
    its records only ever get newer."""
    from multiprocessing import shared_memory

    from dsam_companion.runtime.live import Seqlock, _unlink, _untrack

    n = 4000  # big enough that a copy spans many of the writer's stores
    shm = shared_memory.SharedMemory(create=True, size=Seqlock.nbytes(n))
    _untrack(shm)
    writer = subprocess.Popen([sys.executable, "-c", _HAMMER, shm.name, str(n)], cwd=ROOT)
    try:
        lock, out = Seqlock(shm.buf, n), np.empty(n)
        torn_raw, good, last_k, last_seq = 0, 0, 0.0, 0
        deadline = time.monotonic() + 20
        while (torn_raw == 0 or good < 50) and time.monotonic() < deadline:
            raw = lock.data.copy()
            torn_raw += int(raw.min() != raw.max())
            seq = lock.read(out, after=last_seq)
            if seq is None:
                continue
            assert seq % 2 == 0 and seq > last_seq
            assert out.min() == out.max(), (out.min(), out.max())  # never a mix
            assert out[0] >= last_k
            good, last_k, last_seq = good + 1, out[0], seq
        assert torn_raw > 0 and good >= 50, (torn_raw, good)
    finally:
        writer.kill()
        writer.wait(10)
        del lock
        shm.close()
        _unlink(shm)


def test_tick_record_carries_every_field_of_a_tick():
    """What the companion writes is what the publisher reads: numbers, the state, the causes,
    absent optional fields as None."""
    from dsam_companion.runtime.live import TickRecord

    rec = TickRecord.create(4)
    reader = TickRecord.attach(rec.shm.name, 4, rec.states, rec.causes)
    try:
        assert reader.read_snapshot() is None  # nothing written yet
        q = np.arange(9.0)
        rec.write(1.5, State.TRAJECTORY.value, q, [1, 2, 3], [0, 0, -4.0], 5.0, 1.0, [400.0] * 4, None,
                  [0.1, -0.2], 0.0012, ("mocap_lost", "fc_link"))  # fmt: skip
        seq, s = reader.read_snapshot()
        assert seq == 2 and reader.read_snapshot(after=seq) is None
        assert (s.t_s, s.state, s.f_n_ref_n, s.contact_indicator_ref, s.latency_s) == (
            1.5, State.TRAJECTORY.value, 5.0, 1.0, 0.0012,
        )  # fmt: skip
        np.testing.assert_array_equal(s.q, q)
        np.testing.assert_array_equal(s.p_e_ref_world_m, [1, 2, 3])
        np.testing.assert_array_equal(s.f_world_n, [0, 0, -4.0])
        np.testing.assert_array_equal(s.rotor_cmd_rad_s, [400.0] * 4)
        np.testing.assert_array_equal(s.joint_cmd_rad, [0.1, -0.2])
        assert s.rotor_speed_rad_s is None and s.p_e_world_m is None
        assert sorted(s.causes) == ["fc_link", "mocap_lost"]
        rec.write(
            2.0, "SIM", q, [0, 0, 0], [0, 0, 0], 0.0, 0.0, None, [1.0] * 4, None, math.nan, (), [7, 8, 9]
        )
        seq2, s2 = reader.read_snapshot(after=seq)
        assert seq2 == 4 and s2.state == "SIM" and s2.causes == () and s2.rotor_cmd_rad_s is None
        np.testing.assert_array_equal(s2.p_e_world_m, [7, 8, 9])
        assert math.isnan(s2.latency_s)
    finally:
        reader.close(unlink=False)
        rec.close(unlink=True)
    assert not Path(f"/dev/shm/{rec.shm.name}").exists()
