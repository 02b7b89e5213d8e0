"""The dsam-sitl process on loopback: lockstep flight with a small companion (MAVLink + Zenoh),
determinism, the command-timeout failsafe in lockstep, real-time pacing, clean shutdown on
SIGINT/SIGTERM with a complete truth log, timeouts, and a pymavlink ground station."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.link import load_link
from dsam_companion.config.mocap import load_mocap
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.io.log import iter_tlog, read_structured_log
from dsam_companion.io.mavlink import MavlinkCodec, dialect
from sitl.autopilot import FLAG_ARMED, FLAG_CMD_TIMEOUT
from sitl.fake_companion import FakeCompanion
from sitl.plant import Plant

REPO = Path(__file__).resolve().parents[2]
PROC_TIMEOUT_S = 60


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Loopback:
    """Parameter files for one SITL <-> companion pair on private loopback ports."""

    def __init__(self, tmp: Path, gcs_port: int | None = None, allowed_system_ids: tuple[int, ...] = ()):
        self.tmp = tmp
        p_fc, p_comp, p_zenoh = _free_port(), _free_port(), _free_port(socket.SOCK_STREAM)
        self.fc_port, self.comp_port = p_fc, p_comp
        remote = gcs_port if gcs_port is not None else p_comp
        pd = params_dir()
        allowed = f"[peer]\nallowed_system_ids = {list(allowed_system_ids)}\n" if allowed_system_ids else ""
        self.sitl_link = self._write(
            "link_sitl.toml",
            f'extends = "{pd / "link" / "sitl_udp.toml"}"\nname = "t_sitl"\ndescription = "test"\n'
            f'[transport]\nudp_local = "127.0.0.1:{p_fc}"\nudp_remote = "127.0.0.1:{remote}"\n{allowed}',
        )
        self.comp_link = self._write(
            "link_comp.toml",
            f'extends = "{pd / "link" / "companion_udp.toml"}"\nname = "t_comp"\ndescription = "test"\n'
            f'[transport]\nudp_local = "127.0.0.1:{p_comp}"\nudp_remote = "127.0.0.1:{p_fc}"\n',
        )
        ep = f"tcp/127.0.0.1:{p_zenoh}"
        self.mocap = self._write(
            "mocap.toml",
            f'extends = "{pd / "mocap" / "default.toml"}"\nname = "t_mocap"\ndescription = "test"\n'
            f'[publisher]\nlisten_endpoints = ["{ep}"]\n[subscriber]\nconnect_endpoints = ["{ep}"]\n',
        )

    def _write(self, name: str, text: str) -> Path:
        p = self.tmp / name
        p.write_text(text)
        return p

    def start(self, run: str, *args: str) -> tuple[subprocess.Popen, Path]:
        run_dir = self.tmp / run
        cmd = [sys.executable, "-m", "sitl.cli", "--link", str(self.sitl_link), "--mocap", str(self.mocap)]
        cmd += ["--log-dir", str(run_dir), "--quiet", *args]
        err = open(self.tmp / f"{run}.stderr", "w")
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        err.close()
        return proc, run_dir

    def stderr(self, run: str) -> str:
        return (self.tmp / f"{run}.stderr").read_text()

    def companion(self, policy, **kw) -> FakeCompanion:
        return FakeCompanion(load_link(self.comp_link), load_mocap(self.mocap), policy, **kw)


def _wait(proc: subprocess.Popen, timeout_s: float = PROC_TIMEOUT_S) -> int:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def _summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


@pytest.fixture(scope="module")
def hover():
    """The plant's own hover speeds on the floor (the fake companion's feed-forward)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        veh = load_vehicle("sim_nominal")
    p = Plant(veh, load_sitl("ground"))
    q = p.ground_rest_pose()
    return p.hover_rotor_speeds(q), q


def altitude_hold(w_hover, z_ref=0.4, t_go=0.2):
    """A deterministic vertical loop on the mocap height (attitude open loop: fine for ~1 s)."""
    state = {"z": None, "t": None, "vz": 0.0}

    def policy(t, s, m):
        if t < t_go:
            return np.zeros(4), None
        z = m.p_world_m[2] if m is not None else None
        if z is not None and state["t"] is not None and m.t_capture_s > state["t"]:
            state["vz"] = (z - state["z"]) / (m.t_capture_s - state["t"])
        if m is not None:
            state["z"], state["t"] = z, m.t_capture_s
        e = z_ref - (state["z"] if state["z"] is not None else 0.0)
        k = 1.0 + 0.3 * e - 0.25 * state["vz"]
        return w_hover * np.sqrt(np.clip(k, 0.5, 1.5)), [0.0, 0.0]

    return policy


def _lockstep_run(lb: Loopback, run: str, w_hover, seed: int, duration: float):
    proc, run_dir = lb.start(run, "--clock", "lockstep", "--duration", str(duration), "--seed", str(seed))
    comp = lb.companion(altitude_hold(w_hover))
    try:
        log = comp.run(duration, idle_timeout_s=20.0)
        mocap = comp.sub.latest()
        counters = comp.sub.counters
    finally:
        comp.close()
    assert _wait(proc) == 0, lb.stderr(run)
    return run_dir, log, mocap, counters


def test_lockstep_flight_with_a_companion_over_mavlink_and_zenoh(tmp_path, hover):
    w_hover, q_rest = hover
    lb = Loopback(tmp_path)
    run_dir, log, mocap, counters = _lockstep_run(lb, "ls", w_hover, seed=3, duration=1.2)
    s = _summary(run_dir)
    assert s["exit_reason"] == "duration" and s["sim_time_s"] == pytest.approx(1.2)
    # every frame arrived and was answered, 2 ms apart on the FC clock
    st = np.array(log.sample_time_us)
    assert len(st) == 600 and np.all(np.diff(st) == 2000)
    assert s["frames"] == 600 and s["ack_wait_ms"]["n"] == 600
    # armed on command (ACK), then the frames say so
    assert {
        "command": dialect.MAV_CMD_COMPONENT_ARM_DISARM,
        "result": dialect.MAV_RESULT_ACCEPTED,
    } in log.acks
    flags = np.array(log.flags)
    assert not np.any(flags[:50] & FLAG_ARMED) and np.all(flags[50:] & FLAG_ARMED)  # armed at t = 0.1 s
    assert "Armed" in log.statustext
    # mocap over Zenoh, and the lockstep promise: every announced pose was there before its frame
    assert log.mocap_waits_timed_out == 0
    assert np.all(np.array(log.mocap_frame_at_tick) >= np.array(log.mocap_announced_at_tick))
    assert counters.accepted >= 130 and counters.accepted == s["mocap_published"]  # 120 Hz, 0.5 % lost
    # the truth log: it took off under the companion's commands and hovers near 0.4 m
    tr = read_structured_log(run_dir)["truth"]
    assert tr["t_s"][0] == pytest.approx(0.0) and np.all(np.diff(tr["t_s"]) == pytest.approx(0.001))
    assert tr["q"][0, 2] == pytest.approx(q_rest[2], abs=1e-6)
    assert tr["q"][-1, 2] > q_rest[2] + 0.15 and np.all(tr["ground_force_world_n"][-100:] == 0.0)
    # the pose the companion got over Zenoh is the truth at its capture time (0.5 mm noise)
    i = int(np.argmin(np.abs(tr["t_s"] - mocap.t_capture_s)))
    assert abs(tr["t_s"][i] - mocap.t_capture_s) < 1e-9
    assert np.linalg.norm(mocap.p_world_m - tr["q"][i, 0:3]) < 3e-3
    # the FC applied exactly what the companion sent (fc log) and the tlog has every frame
    fc = read_structured_log(run_dir)["fc"]
    assert len(fc) == 600 and np.all(fc["armed"][60:] == 1)
    n_sensor = sum(
        1
        for _, f in iter_tlog(run_dir / "flight.tlog")
        if f[0] == 0xFD and f[7] | f[8] << 8 | f[9] << 16 == 28402
    )
    assert n_sensor == 600


def test_lockstep_is_deterministic(tmp_path, hover):
    w_hover, _ = hover
    runs = []
    for k, seed in enumerate((5, 5, 6)):
        (tmp_path / f"r{k}").mkdir()
        lb = Loopback(tmp_path / f"r{k}")
        run_dir, log, _, _ = _lockstep_run(lb, "run", w_hover, seed=seed, duration=0.6)
        runs.append((read_structured_log(run_dir)["truth"], log))
    (a, la), (b, lb_), (c, _) = runs
    assert len(a) == len(b) == 600
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name]), name  # bit-identical ground truth
    assert la.mocap_waits_timed_out == lb_.mocap_waits_timed_out == 0
    assert la.sample_time_us == lb_.sample_time_us
    assert la.mocap_announced_at_tick == lb_.mocap_announced_at_tick
    assert la.mocap_frame_at_tick == lb_.mocap_frame_at_tick
    # ... and it is the seed that fixes it: another seed, other sensor noise, other commands
    assert not np.array_equal(a["q"], c["q"])


def test_command_timeout_failsafe_in_lockstep(tmp_path, hover):
    """The companion goes silent (still acknowledging frames): the FC's own 50 ms timeout takes
    over in simulated time, flags it, says so, and lands the vehicle."""
    w_hover, _ = hover
    lb = Loopback(tmp_path)
    duration = 4.5
    proc, run_dir = lb.start("fs", "--clock", "lockstep", "--duration", str(duration), "--start", "0,0,0.6,0")
    sent = []

    def policy(t, s, m):
        if t < 0.3:
            sent.append(t)
            return w_hover, None
        return None, None

    comp = lb.companion(policy, arm_at_s=None)  # starts in the air, armed
    try:
        log = comp.run(duration, idle_timeout_s=20.0)
    finally:
        comp.close()
    assert _wait(proc) == 0, lb.stderr("fs")
    t = np.array(log.sample_time_us) * 1e-6
    flags = np.array(log.flags)
    assert np.all(flags[t < 0.3] & FLAG_ARMED) and not np.any(flags[t < 0.3] & FLAG_CMD_TIMEOUT)
    t_flag = t[np.argmax(flags & FLAG_CMD_TIMEOUT > 0)]
    t_last = max(sent)  # the command for this frame acts from its sample time on
    assert t_last + 0.05 <= t_flag <= t_last + 0.05 + 0.002 + 1e-9
    assert any("FC failsafe" in x and "landing" in x for x in log.statustext)
    assert any("landed, disarmed" in x for x in log.statustext)
    assert not flags[-1] & (FLAG_ARMED | FLAG_CMD_TIMEOUT)
    tr = read_structured_log(run_dir)["truth"]
    assert np.all(tr["ground_force_world_n"][-100:, 2] > 0.9 * 9.81 * 0.975)  # on its feet
    assert np.abs(tr["v"][-1, 0:3]).max() < 0.01
    assert _summary(run_dir)["fc"]["failsafe_landings"] == 1


@pytest.mark.xdist_group("realtime")
def test_realtime_keeps_pace_with_the_wall_clock(tmp_path):
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("rt", "--duration", "1.5")
    assert _wait(proc) == 0, lb.stderr("rt")
    s = _summary(run_dir)
    assert s["frames"] == 750 and s["sim_time_s"] == pytest.approx(1.5)
    # paced by the wall clock: neither free-running nor falling far behind (loose: shared machine)
    assert 0.5 < s["speed"] < 1.5


def test_sigint_leaves_a_complete_truth_log(tmp_path):
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("int")
    truth = run_dir / "structured" / "truth.dslog"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not truth.exists() or truth.stat().st_size < 100_000):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert _wait(proc) == 0, lb.stderr("int")
    s = _summary(run_dir)
    assert s["exit_reason"] == "stopped" and s["sim_time_s"] > 0.1
    tr = read_structured_log(run_dir)["truth"]
    # every physics step from t = 0 to the last one simulated, nothing torn or missing
    n = round(s["sim_time_s"] / 0.001)
    assert len(tr) == n
    np.testing.assert_allclose(tr["t_s"], 0.001 * np.arange(n), atol=1e-9)
    frames = sum(1 for _, f in iter_tlog(run_dir / "flight.tlog") if f[7] | f[8] << 8 | f[9] << 16 == 28402)
    assert frames == s["frames"] == n // 2


def test_sigterm_while_waiting_for_the_companion(tmp_path):
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("term", "--clock", "lockstep")
    # SIGTERM once the SITL is up (it writes meta.json just before installing its handlers and
    # waiting): a fixed sleep raced its start-up on a loaded machine
    deadline = time.monotonic() + 60.0
    while not (run_dir / "meta.json").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert _wait(proc, 20) == 0, lb.stderr("term")
    s = _summary(run_dir)
    assert s["exit_reason"] == "stopped" and s["sim_time_s"] == 0.0 and s["frames"] == 0


def test_a_silent_companion_ends_lockstep_with_a_clear_message(tmp_path, hover):
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("to", "--clock", "lockstep", "--lockstep-timeout", "1")
    comp = lb.companion(lambda t, s, m: (None, None), arm_at_s=None)
    try:
        comp.run(0.02)  # answers 10 frames, then is gone
    finally:
        comp.close()
    assert _wait(proc) == 3
    msg = lb.stderr("to")
    assert "no LS_ACK" in msg and "sample_time_us=22000" in msg
    s = _summary(run_dir)
    assert s["exit_reason"] == "lockstep_timeout" and s["frames"] == 11


def test_connect_timeout(tmp_path):
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("ct", "--clock", "lockstep", "--connect-timeout", "0.5")
    assert _wait(proc) == 3
    assert "no HEARTBEAT from the companion within 0.5 s" in lb.stderr("ct")
    assert _summary(run_dir)["exit_reason"] == "connect_timeout"


def test_bad_arguments_give_one_clear_error(tmp_path):
    lb = Loopback(tmp_path)
    for args, text in (
        (["--sitl", "no_such_world"], "no sitl parameter set named 'no_such_world'"),
        (["--start", "0,0,1"], "--start must be 4"),
        (["--start-joints", "9,0"], "outside the joint limits"),
    ):
        proc, _ = lb.start("bad", *args)
        assert _wait(proc) == 2
        assert text in lb.stderr("bad")


GCS_CLIENT = textwrap.dedent(
    """
    import os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    port, fc_port = int(sys.argv[1]), int(sys.argv[2])
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
    print("HB", hb.type, hb.autopilot, hb.base_mode, hb.system_status, hb.get_srcSystem(), hb.get_srcComponent())
    m.mav.srcSystem = 255
    m.target_system, m.target_component = 1, 1
    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    deadline = time.time() + 10
    got = set()
    while time.time() < deadline and len(got) < 3:
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=1)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "COMMAND_ACK":
            print("ACK", msg.command, msg.result); got.add(t)
        elif t == "STATUSTEXT":
            print("TEXT", msg.severity, msg.text); got.add(t)
        elif t == "HEARTBEAT" and msg.base_mode & 128:
            print("ARMED_HB", msg.system_status); got.add("ARMED")
    """
)


def test_a_pymavlink_ground_station_sees_heartbeat_and_statustext(tmp_path):
    """pymavlink's own mavutil (the library MAVProxy is built on), knowing only the standard
    dialect, connects, sees the SITL's heartbeat, arms it and reads the ACK and STATUSTEXT."""
    gcs = _free_port()
    lb = Loopback(tmp_path, gcs_port=gcs, allowed_system_ids=(1, 255))  # the SITL's link lets it in
    proc, _ = lb.start("gcs", "--duration", "4")
    try:
        out = subprocess.run(
            [sys.executable, "-c", GCS_CLIENT, str(gcs), "0"],
            capture_output=True,
            text=True,
            timeout=40,
            env={**os.environ, "MAVLINK20": "1"},
        )
    finally:
        _wait(proc)
    lines = out.stdout.splitlines()
    hb = next(x for x in lines if x.startswith("HB")).split()
    assert int(hb[1]) == dialect.MAV_TYPE_QUADROTOR and int(hb[2]) == dialect.MAV_AUTOPILOT_GENERIC
    assert int(hb[4]) == dialect.MAV_STATE_STANDBY and (hb[5], hb[6]) == ("1", "1")
    assert f"ACK 400 {dialect.MAV_RESULT_ACCEPTED}" in lines
    assert f"TEXT {dialect.MAV_SEVERITY_INFO} Armed" in lines
    assert any(x.startswith("ARMED_HB") for x in lines), out.stdout + out.stderr


def test_codec_reads_what_the_sitl_writes(tmp_path):
    """The SITL's tlog holds only frames our own codec accepts (it is our dialect, signed off)."""
    lb = Loopback(tmp_path)
    proc, run_dir = lb.start("tl", "--duration", "0.2")
    assert _wait(proc) == 0
    codec = MavlinkCodec(1, 191)
    frames = [f for _, f in iter_tlog(run_dir / "flight.tlog")]
    msgs = codec.feed(b"".join(frames))
    assert len(msgs) == len(frames) and codec.stats.frames_dropped == 0
    assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "DSAM_SENSOR", "TIMESYNC"}


@pytest.mark.xdist_group("realtime")
def test_realtime_sends_each_frame_at_its_due_time_never_before_and_ahead_of_the_mocap(tmp_path):
    """In real time a physics step is computed when it begins and its outputs held until it
    ends: no sensor frame leaves before its due wall time (causal), and in a step that also
    delivers a mocap pose the frame goes out first (a Zenoh put takes up to a millisecond)."""
    from dsam_companion.io.mavlink import MavlinkLink
    from sitl.autopilot import FlightController
    from sitl.server import ServerOptions, SitlServer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        veh = load_vehicle("sim_nominal")
    plant = Plant(veh, load_sitl("ground"))
    plant.reset(plant.ground_rest_pose())
    fc = FlightController(plant)
    lb = Loopback(tmp_path)
    link = MavlinkLink(load_link(str(lb.sitl_link)))
    events: list[tuple[str, float, float]] = []  # (what, wall time, simulated time)
    send = link.send

    def recording_send(msg):
        if msg.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
            events.append(("frame", time.monotonic(), plant.t_s))
        return send(msg)

    link.send = recording_send

    class Publisher:
        def publish_sample(self, s):
            events.append(("mocap", time.monotonic(), plant.t_s))

    server = SitlServer(plant, fc, link, Publisher(), None, ServerOptions(clock="realtime", duration_s=0.6))
    try:
        summary = server.run()
    finally:
        link.close()
    frames = [(w, t) for what, w, t in events if what == "frame"]
    assert summary.frames == len(frames) == 300
    t0 = server._t_wall0
    assert all(w >= t0 + t - 1e-6 for w, t in frames)  # never before the step's end
    steps_with_both = {t for what, _, t in events if what == "mocap"} & {t for _, t in frames}
    assert steps_with_both  # the mocap model delivers poses on frame steps too
    for t in steps_with_both:
        kinds = [what for what, _, tt in events if tt == t]
        assert kinds.index("frame") < kinds.index("mocap")


def test_the_servers_timing_statistics_keep_a_fixed_size():
    """A SITL left running for hours keeps the same memory: the newest 65536 samples."""
    from sitl.server import _percentiles, _Recent

    r = _Recent(1 << 16)
    for k in range(200_000):
        r.append(float(k))
    assert len(r) == 1 << 16 and r.values().nbytes == 8 << 16
    assert r.values().min() == 200_000 - (1 << 16) and _percentiles(r)["max"] == 199_999.0
