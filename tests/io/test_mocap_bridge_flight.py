"""A loopback flight whose mocap comes through the bridge.

The SITL sends its mocap as a motion-capture system would (``dsam-sitl --mocap-arena``,
``sitl/arena_stream.py``: Y-up arena and body axes, the arena yawed 30 deg and shifted,
``params/mocap/bridge_sitl.toml``), ``dsam-mocap-bridge`` turns the stream back into the
companion's Zenoh poses (arena -> world axes, subject -> key, capture time estimated from the
delivery, the stream's frame numbers kept), and the companion flies ``sitl_eight_short_bridge``
on them (capture times from the arrival, as on the vehicle behind a bridge). Lockstep: the SITL
announces each pose by its frame number and the companion waits for it, so the flight does not
depend on the machine's load (``_fly_through_bridge(out, "realtime")`` flies it in real time).
The same campaign on the direct path (the SITL's own Zenoh poses on the FC clock) is flown back
to back as the reference.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.mocap import load_mocap_bridge
from dsam_companion.config.search import resolve_param_file
from dsam_companion.io.log import read_structured_log
from dsam_companion.io.mocap_bridge import FrameTransform
from dsam_companion.io.mocap_sources import ArenaStreamSource, encode_arena_frame
from experiments.loopback import (
    Operator,
    _parse_timing,
    _start_pose,
    fly_mission,
    isolated_params,
    run_loopback,
    write_results,
)
from sitl.arena_stream import ArenaStreamPublisher
from sitl.sensors import MocapSample

ROOT = Path(__file__).resolve().parents[2]
RT_PRIORITY = 10  # SCHED_FIFO where the user may (as tools/failsafe_times.py)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rt_prefix() -> list[str]:
    """``chrt -f RT_PRIORITY`` where the user may: the bridge stands in for the mocap service
    beside a SCHED_FIFO companion and SITL; time-shared, a loaded machine's real-time processes
    can starve it for hundreds of milliseconds (a mocap loss the test did not cause)."""
    try:
        ok = subprocess.run(["chrt", "-f", str(RT_PRIORITY), "true"], capture_output=True).returncode == 0
    except OSError:
        ok = False
    return ["chrt", "-f", str(RT_PRIORITY)] if ok else []


def _bridge_file(d: Path, mocap_link: str, port: int) -> str:
    shipped = resolve_param_file("mocap", "bridge_sitl").resolve()
    f = d / "bridge.toml"
    f.write_text(f'extends = "{shipped}"\nlink = "{mocap_link}"\n[capture]\noptions = {{ port = {port} }}\n')
    return str(f)


def test_the_arena_stream_round_trips_through_the_bridge_transform(tmp_path):
    """What the SITL sends (world -> Y-up, yawed, shifted arena) the bridge's transform turns
    back into the world pose; a lost body is absent, a dropped frame a gap, junk is counted."""
    port = _free_udp_port()
    setup = load_mocap_bridge(_bridge_file(tmp_path, "default", port))
    pub = ArenaStreamPublisher(setup)
    src = ArenaStreamSource(port, 120.0, 0.010, ["dsam"], poll_s=1.0)
    tf = FrameTransform(setup.bridge.frame)
    rng = np.random.default_rng(3)
    try:
        for n in range(20):
            p = rng.uniform(-2.0, 2.0, 3)
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            q = q if q[0] >= 0 else -q
            frame = n if n < 10 else n + 3  # three lost frames
            pub.publish_sample(MocapSample(0.01 * n, 0.01 * n + 0.01, frame, n == 15, p, q))
            got = src.next_frame()
            assert got.frame_number == frame and got.skipped == (3 if n == 10 else 0)
            if n == 15:
                assert got.bodies == {}
                continue
            arena = got.bodies["dsam"]
            assert np.linalg.norm(arena.p_arena_m - p) > 0.01  # a different frame indeed
            p_w, q_w = tf.apply(arena)
            np.testing.assert_allclose(p_w, p, atol=1e-5)
            np.testing.assert_allclose(q_w, q, atol=1e-5)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
            junk.sendto(b"DAR1" + bytes(10), ("127.0.0.1", port))
            junk.sendto(encode_arena_frame(99, 0, {})[:-1] + b"\x01", ("127.0.0.1", port))
        assert src.next_frame() is None and src.malformed == 2
    finally:
        pub.close()
        src.close()


_STATS = re.compile(
    r"frames (\d+) .*skipped (\d+), put errors (\d+), published (\{.*?\}), occluded (\{.*?\}), invalid (\{.*?\})"
)


def _fly_through_bridge(out: Path, clock: str = "realtime") -> tuple[int, dict, dict, str]:
    """The bridge flight: (mission code, metrics, SITL summary, the bridge's stderr). In
    lockstep the SITL announces each pose by its frame number, which the bridge keeps."""
    camp_file, sitl_link, mocap_file, client = isolated_params(out, "sitl_eight_short_bridge")
    bridge_file = _bridge_file(out / "params", mocap_file, _free_udp_port())
    camp = load_campaign(camp_file)
    x, y, z, yaw = _start_pose(camp)
    py, env = sys.executable, dict(os.environ)
    bridge = subprocess.Popen(
        [*_rt_prefix(), py, "-m", "dsam_companion.io.mocap_bridge", "--config", bridge_file],
        env=env, cwd=ROOT, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    sitl = subprocess.Popen(
        [py, "-m", "sitl.cli", "--clock", clock, "--vehicle", camp.vehicle, "--link", sitl_link,
         "--mocap", mocap_file, "--mocap-arena", bridge_file, f"--start={x},{y},{z},{yaw}",
         "--log-dir", str(out / "sitl"), "--quiet", "--duration", "150", "--rt-priority", str(RT_PRIORITY)]
        + (["--no-mocap-wait"] if clock == "lockstep" else []),
        env=env, cwd=ROOT,
    )  # fmt: skip
    comp = subprocess.Popen(
        [py, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", camp_file, "--log-dir",
         str(out / "companion"), "--idle-exit", "20", "--rt-priority", str(RT_PRIORITY)]
        + (["--lockstep"] if clock == "lockstep" else []),
        env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    op = Operator(client)
    t0 = time.monotonic()
    procs = (comp, sitl, bridge)
    try:
        code = fly_mission(
            op, camp, lambda: all(p.poll() is None for p in procs), lambda: comp.poll() is not None
        )
    finally:
        op.close()
        try:
            comp_out, _ = comp.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            comp.send_signal(signal.SIGINT)
            comp_out, _ = comp.communicate(timeout=10)
        for p in (sitl, bridge):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        sitl.wait(timeout=30)
        _, bridge_err = bridge.communicate(timeout=30)
    metrics = (
        write_results(out, camp, _parse_timing(comp_out or ""), time.monotonic() - t0) if code == 0 else {}
    )
    summary = json.loads((out / "sitl" / "summary.json").read_text())
    return code, metrics, summary, bridge_err


# the bridge paces the poses by the wall clock, the SITL does not wait for them: load-sensitive
@pytest.mark.xdist_group("realtime")
def test_a_loopback_flight_whose_mocap_comes_through_the_bridge(tmp_path):
    code, m_bridge, sitl, bridge_err = _fly_through_bridge(tmp_path / "bridge", "lockstep")
    assert code == 0, bridge_err[-2000:]
    assert run_loopback(
        out_dir=str(tmp_path / "direct"), campaign="sitl_eight_short", clock="lockstep", isolated=True
    ) == 0  # fmt: skip
    m_direct = json.loads((tmp_path / "direct" / "metrics.json").read_text())
    assert not m_bridge["diverged"] and not m_direct["diverged"]
    # the bridge's path stamps the poses from their arrival: within 1 cm of the direct path
    assert m_bridge["ee_pos_rmse_m"] < m_direct["ee_pos_rmse_m"] + 0.01, (m_bridge, m_direct)
    # the bridge's counters: every frame the SITL sent was published, none lost or invalid
    stats = _STATS.findall(bridge_err)
    assert stats, bridge_err[-2000:]
    frames, skipped, put_errors, published, occluded, invalid = stats[-1]
    mocap = read_structured_log(tmp_path / "bridge" / "sitl")["mocap"]
    numbers = mocap["frame_number"].astype(np.int64)
    assert int(frames) == sitl["mocap_published"] == len(numbers) > 1000
    assert int(skipped) == int(np.sum(np.diff(numbers) - 1))  # the SITL's own dropouts only
    assert int(put_errors) == 0 and invalid == "{}"
    n_occ = int(mocap["occluded"].sum())
    assert published == f"{{'dsam': {len(numbers) - n_occ}}}"
    assert occluded == ("{}" if n_occ == 0 else f"{{'dsam': {n_occ}}}")
