"""The mocap bridge: motioncapture's conventions, the frame conversion, bad bridge files, and end
to end source -> bridge -> Zenoh -> the companion's MocapSubscriber (pose, frame, occlusion, no
pose lost at the mock's rate and at 300 Hz)."""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from pathlib import Path

import motioncapture
import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, ParameterWarning, vary
from dsam_companion.config.mocap import MocapBridgeSetup, load_mocap_bridge
from dsam_companion.config.search import params_dir
from dsam_companion.io import mocap_bridge
from dsam_companion.io.mocap import MocapSubscriber
from dsam_companion.io.mocap_bridge import FrameTransform, MocapBridge, quat_mul_wxyz, quat_to_rot
from dsam_companion.io.mocap_sources import (
    BodyPose,
    MotionCaptureSource,
    SyntheticSource,
    synthetic_body_pose,
)

DEFAULT_LINK = params_dir().resolve() / "mocap" / "default.toml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _write_bridge(tmp_path: Path, body: str, name: str = "b.toml") -> Path:
    p = tmp_path / name
    p.write_text(body)
    return p


def _bridge_toml(
    capture: str = 'backend = "synthetic"\nrate_hz = 300.0\ncapture_latency_s = 0.0\noptions = {}',
    subjects: str = 'dsam = "dsam"',
    frame: str = 'arena_axes = "z_up"\nbody_axes = "z_up"\nyaw_world_arena_deg = 0.0\np_world_arena_m = [0.0, 0.0, 0.0]',
    link: str = str(DEFAULT_LINK),
) -> str:
    return (
        f'name = "t"\ndescription = "test"\nlink = "{link}"\nstats_period_s = 1.0\n'
        f"[subjects]\n{subjects}\n[capture]\n{capture}\n[frame]\n{frame}\n"
    )


def _on_free_port(setup: MocapBridgeSetup) -> MocapBridgeSetup:
    """The same setup, its link on a free loopback port (tests run beside others)."""
    ep = [f"tcp/127.0.0.1:{_free_port()}"]
    link = vary(setup.link, **{"publisher.listen_endpoints": ep, "subscriber.connect_endpoints": ep})
    return MocapBridgeSetup(setup.bridge, link)


def _sub_params(setup: MocapBridgeSetup, subject: str):
    return vary(setup.link, **{"stream.subject": subject})


# ------------------------------------------------------------------------------------------
# motioncapture's conventions
# ------------------------------------------------------------------------------------------
def test_mock_string_is_w_first_so_cf1_0001_is_a_half_turn_not_the_identity():
    """cf1(0,0,0.5,0,0,0,1): the mock reports w = 0, z = 1 because its string is
    name(x,y,z,qw,qx,qy,qz) (w first); the rotation's named fields are the real w, x, y, z."""
    mc = motioncapture.connect("mock", {"rigid_bodies": "cf1(0,0,0.5,0,0,0,1);cf2(1,2,3,0.8,0,0.6,0)"})
    mc.waitForNextFrame()
    rb = mc.rigidBodies
    r1, r2 = rb["cf1"].rotation, rb["cf2"].rotation
    assert (r1.w, r1.x, r1.y, r1.z) == (0.0, 0.0, 0.0, 1.0)
    np.testing.assert_allclose((r2.w, r2.x, r2.y, r2.z), (0.8, 0.0, 0.6, 0.0), atol=1e-7)  # float32
    np.testing.assert_array_equal(rb["cf2"].position, [1.0, 2.0, 3.0])


def test_motioncapture_source_reads_the_mock_into_wxyz():
    src = MotionCaptureSource(
        "mock",
        {"rigid_bodies": "cf1(0,0,0.5,0,0,0,1);cf2(1,2,3,0.8,0,0.6,0)"},
        100.0,
        0.004,
        bodies=["cf2", "x"],
    )
    f = src.next_frame()
    assert set(f.bodies) == {"cf2"}  # filtered to the mapped bodies; an unknown one is absent
    np.testing.assert_allclose(f.bodies["cf2"].q_arena_wxyz, [0.8, 0.0, 0.6, 0.0], atol=1e-7)
    assert f.t_capture_s == pytest.approx(f.t_delivered_s - 0.004)
    assert f.frame_number is None and f.skipped == 0
    src.close()


def test_synthetic_source_keeps_its_grid_and_never_skips():
    t = [0.0]
    src = SyntheticSource(
        100.0,
        ["a", "b"],
        lost=lambda n, k: n == "b" and k == 2,
        clock=lambda: t[0],
        sleep=lambda d: t.__setitem__(0, t[0] + d),
    )
    frames = [src.next_frame() for _ in range(4)]
    assert [f.frame_number for f in frames] == [0, 1, 2, 3]
    assert [f.t_capture_s for f in frames] == pytest.approx([0.0, 0.01, 0.02, 0.03])
    assert set(frames[2].bodies) == {"a"} and set(frames[3].bodies) == {"a", "b"}
    np.testing.assert_array_equal(frames[1].bodies["b"].p_arena_m, synthetic_body_pose(1, 1, 100.0).p_arena_m)


# ------------------------------------------------------------------------------------------
# Frames
# ------------------------------------------------------------------------------------------
def _transform(**frame) -> FrameTransform:
    base = load_mocap_bridge("bridge_synthetic").bridge.frame
    return FrameTransform(vary(base, **frame))


def _yaw(deg: float) -> np.ndarray:
    h = math.radians(deg) / 2
    return np.array((math.cos(h), 0.0, 0.0, math.sin(h)))


def test_z_up_arena_is_the_identity():
    p, q = _transform().apply(BodyPose(np.array([1.0, 2.0, 3.0]), _yaw(30.0)))
    np.testing.assert_allclose(p, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(q, _yaw(30.0), atol=1e-15)


def test_y_up_arena_turns_y_into_z_with_a_proper_rotation():
    t = _transform(arena_axes="y_up", body_axes="y_up")
    assert np.linalg.det(t.R_world_arena) == pytest.approx(1.0)
    # (x, y, z)_W = (x, -z, y)_A: arena y (up) is world z, arena z is world -y
    p, q = t.apply(BodyPose(np.array([1.0, 2.0, 3.0]), np.array([1.0, 0.0, 0.0, 0.0])))
    np.testing.assert_allclose(p, [1.0, -3.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-15)  # level body, axes as created
    # a 90 deg turn about the arena's vertical (y) is a 90 deg yaw about world z
    h = math.sqrt(0.5)
    p, q = t.apply(BodyPose(np.zeros(3), np.array([h, 0.0, h, 0.0])))
    np.testing.assert_allclose(q, _yaw(90.0), atol=1e-15)
    # and the body's own forward axis then points along world +y (yaw 90 deg), its up along +z
    R = quat_to_rot(q)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-15)


def test_y_up_arena_with_z_up_body_axes():
    """Body axes defined z-up (FLU) inside a y-up arena: the arena rotation applies to the
    attitude once, on the left only."""
    t = _transform(arena_axes="y_up", body_axes="z_up")
    h = math.sqrt(0.5)
    _, q = t.apply(BodyPose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])))
    np.testing.assert_allclose(q, [h, h, 0.0, 0.0], atol=1e-15)


def test_arena_yaw_and_origin():
    t = _transform(yaw_world_arena_deg=90.0, p_world_arena_m=[10.0, 0.0, 0.5])
    p, q = t.apply(BodyPose(np.array([1.0, 0.0, 1.0]), _yaw(10.0)))
    np.testing.assert_allclose(p, [10.0, 1.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(q, _yaw(100.0), atol=1e-15)
    np.testing.assert_allclose(quat_mul_wxyz(_yaw(90.0), _yaw(10.0)), _yaw(100.0), atol=1e-15)


# ------------------------------------------------------------------------------------------
# Bridge files
# ------------------------------------------------------------------------------------------
def test_shipped_bridge_files_load_without_warnings():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("bridge_mock", "bridge_synthetic", "bridge_vicon", "bridge_optitrack"):
            s = load_mocap_bridge(name)
            assert s.link.name == "default" and s.bridge.subjects == {"dsam": "dsam"}
    assert load_mocap_bridge("bridge_optitrack").bridge.frame.arena_axes == "y_up"


@pytest.mark.parametrize(
    "kw, key, rule",
    [
        (
            {"capture": 'backend = "kinect"\nrate_hz = 1.0\ncapture_latency_s = 0.0\noptions = {}'},
            "capture.backend",
            "must be one of",
        ),
        (
            {"capture": 'backend = "synthetic"\nrate_hz = 1.0\ncapture_latency_s = 0.0\noptions = { a = 1 }'},
            "capture.options",
            "no options",
        ),
        (
            {
                "capture": 'backend = "mock"\nrate_hz = 300.0\ncapture_latency_s = 0.0\noptions = { frequency = 100 }'
            },
            "capture.rate_hz",
            "frequency",
        ),
        (
            {"capture": 'backend = "synthetic"\nrate_hz = 0.0\ncapture_latency_s = 0.0\noptions = {}'},
            "capture.rate_hz",
            "> 0",
        ),
        ({"subjects": 'dsam = "a/b"'}, "subjects.dsam", "key-expression chunk"),
        ({"subjects": 'a = "dsam"\nb = "dsam"'}, "subjects", "interleave"),
        ({"subjects": ""}, "subjects", "at least one"),
        (
            {
                "frame": 'arena_axes = "x_up"\nbody_axes = "z_up"\nyaw_world_arena_deg = 0.0\np_world_arena_m = [0.0, 0.0, 0.0]'
            },
            "frame.arena_axes",
            "must be one of",
        ),
        (
            {
                "frame": 'arena_axes = "z_up"\nbody_axes = "z_up"\nyaw_world_arena_deg = 0.0\np_world_arena_m = [0.0, 0.0]'
            },
            "frame.p_world_arena_m",
            "shape",
        ),
        ({"link": "no_such_link"}, "link", "no mocap link file named"),
        ({"link": "missing.toml"}, "link", "file not found"),
    ],
)
def test_bad_bridge_file_gives_one_error_naming_file_key_and_rule(tmp_path, kw, key, rule):
    path = _write_bridge(tmp_path, _bridge_toml(**kw))
    with pytest.raises(ParameterError) as exc:
        load_mocap_bridge(path)
    assert exc.value.file == str(path) and exc.value.key == key and rule in exc.value.rule


def test_bad_link_file_is_named_itself(tmp_path):
    (tmp_path / "link.toml").write_text(f'extends = "{DEFAULT_LINK}"\n[stream]\nsubject = "a b"\n')
    path = _write_bridge(tmp_path, _bridge_toml(link="link.toml"))  # relative to the bridge file
    with pytest.raises(ParameterError) as exc:
        load_mocap_bridge(path)
    assert exc.value.file == str(tmp_path / "link.toml") and exc.value.key == "stream.subject"


def test_unmapped_link_subject_and_undeclared_mock_body_warn(tmp_path):
    capture = 'backend = "mock"\nrate_hz = 100.0\ncapture_latency_s = 0.0\noptions = { rigid_bodies = "cf1(0,0,0,1,0,0,0)" }'
    path = _write_bridge(tmp_path, _bridge_toml(capture=capture, subjects='cf2 = "other"'))
    with pytest.warns(ParameterWarning) as rec:
        load_mocap_bridge(path)
    msgs = [str(w.message) for w in rec]
    assert any("'subjects'" in m and "cf2" in m for m in msgs)
    assert any("'dsam'" in m and "companion" in m for m in msgs)


def test_cli_bad_config_exits_2_with_the_message(tmp_path, capsys):
    path = _write_bridge(tmp_path, _bridge_toml(subjects='dsam = "a/b"'))
    assert mocap_bridge.main(["--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "'subjects.dsam'" in err


# ------------------------------------------------------------------------------------------
# End to end: source -> bridge -> Zenoh -> MocapSubscriber
# ------------------------------------------------------------------------------------------
class _Running:
    """A bridge publishing on a thread until :meth:`stop`."""

    def __init__(self, bridge: MocapBridge, max_frames: int | None = None):
        self.bridge = bridge
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(max_frames,), daemon=True)
        self.thread.start()

    def _run(self, max_frames):
        try:
            self.bridge.run(self.stop_event, max_frames=max_frames)
        except BaseException as exc:  # surfaced by stop()
            self.error = exc

    def stop(self):
        self.stop_event.set()
        self.thread.join(10.0)
        assert not self.thread.is_alive()
        if self.error is not None:
            raise self.error


def _collect(subs: list[MocapSubscriber], until, timeout_s: float = 30.0):
    """Poll like the control loop (every ~1 ms) until ``until()`` or the timeout; the visible
    poses each subscriber took, in order."""
    got = [[] for _ in subs]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not until(got):
        for g, s in zip(got, subs, strict=True):
            g.extend(s.take_new())
        time.sleep(0.001)
    return got


def test_mock_through_bridge_to_the_companions_subscriber(tmp_path):
    """The mock's w-first string, a y-up arena, a body the mock lacks: the subscriber decodes
    the converted pose and frame numbers, and sees the missing body as occluded."""
    capture = (
        'backend = "mock"\nrate_hz = 100.0\ncapture_latency_s = 0.002\n'
        'options = { rigid_bodies = "cf1(1,2,3,0.8,0,0.6,0)", frequency = 100 }'
    )
    frame = 'arena_axes = "y_up"\nbody_axes = "y_up"\nyaw_world_arena_deg = 0.0\np_world_arena_m = [0.0, 0.0, 0.0]'
    path = _write_bridge(
        tmp_path, _bridge_toml(capture=capture, subjects='cf1 = "dsam"\nghost = "ghost"', frame=frame)
    )
    with pytest.warns(ParameterWarning, match="ghost"):
        setup = _on_free_port(load_mocap_bridge(path))
    with (
        MocapSubscriber(_sub_params(setup, "dsam")) as sub,
        MocapSubscriber(_sub_params(setup, "ghost")) as ghost,
        MocapBridge(setup, mocap_bridge.open_source(setup)) as bridge,
    ):
        run = _Running(bridge)
        try:
            got = _collect([sub, ghost], lambda g: len(g[0]) >= 20 and ghost.counters.occluded >= 20)
        finally:
            run.stop()
    poses = got[0]
    assert len(poses) >= 20 and got[1] == []
    # (x, y, z)_W = (x, -z, y)_A; a 73.7 deg turn about the arena's vertical y is a yaw about world z
    expected_q = np.array([0.8, 0.0, 0.0, 0.6])
    for r in poses:
        assert not r.occluded
        np.testing.assert_allclose(r.p_world_m, [1.0, -3.0, 2.0], atol=1e-6)
        np.testing.assert_allclose(r.q_wxyz, expected_q, atol=1e-6)
    frames = [r.frame_number for r in poses]
    assert frames == sorted(set(frames))
    assert ghost.latest() is None and ghost.newest_frame_number >= 19
    assert ghost.counters.occluded >= 20 and ghost.counters.malformed_total == 0
    st = bridge.stats
    assert st.occluded["ghost"] == st.frames and st.published["dsam"] == st.frames
    assert st.put_errors == 0 and "dsam" not in st.invalid


def _no_pose_lost(setup: MocapBridgeSetup, source, seconds: float, lost=None):
    """Run ``source`` through the bridge for ``seconds`` after the first pose arrives; every
    frame from the first one received to the last one published must arrive exactly once, the
    visible ones as visible with their pose."""
    with MocapSubscriber(_sub_params(setup, "dsam")) as sub, MocapBridge(setup, source) as bridge:
        run = _Running(bridge)
        try:
            first = _collect([sub], lambda g: len(g[0]) > 0)[0]
            assert first, "no pose arrived"
            t_end = time.monotonic() + seconds
            rest = _collect([sub], lambda g: time.monotonic() > t_end, timeout_s=seconds + 5.0)[0]
        finally:
            run.stop()
        last_published = bridge.stats.frames - 1
        time.sleep(0.2)  # the last puts arrive
        rest += sub.take_new()
        counters = sub.counters
    poses = first + rest
    f0 = poses[0].frame_number
    expect = [n for n in range(f0, last_published + 1) if lost is None or not lost("dsam", n)]
    got = [r.frame_number for r in poses]
    assert got == expect, f"lost {sorted(set(expect) - set(got))[:20]}"
    assert counters.out_of_order == counters.inconsistent == counters.malformed_total == 0
    return poses, bridge.stats


def test_no_pose_lost_at_300_hz_from_the_synthetic_source():
    setup = _on_free_port(load_mocap_bridge("bridge_synthetic"))
    lost = lambda name, n: n % 97 == 50  # noqa: E731
    poses, st = _no_pose_lost(setup, SyntheticSource(300.0, ["dsam"], lost=lost), 3.0, lost)
    assert len(poses) >= 800  # ~3 s at 300 Hz
    for r in poses[::37]:
        ref = synthetic_body_pose(0, r.frame_number, 300.0)
        np.testing.assert_allclose(r.p_world_m, ref.p_arena_m, atol=1e-12)
        np.testing.assert_allclose(r.q_wxyz, ref.q_arena_wxyz * np.sign(ref.q_arena_wxyz[0]), atol=1e-12)
    assert st.occluded["dsam"] == sum(lost("dsam", n) for n in range(st.frames))
    assert st.skipped == 0 and st.put_errors == 0


def test_no_pose_lost_at_the_mocks_rate():
    setup = _on_free_port(load_mocap_bridge("bridge_mock"))
    poses, st = _no_pose_lost(setup, mocap_bridge.open_source(setup), 3.0)
    assert len(poses) >= 250  # ~3 s at the mock's ~99 Hz
    for r in poses:
        np.testing.assert_array_equal(r.p_world_m, [0.0, 0.0, 1.0])
        np.testing.assert_array_equal(r.q_wxyz, [1.0, 0.0, 0.0, 0.0])
    assert st.published["dsam"] == st.frames and st.put_errors == 0


def test_invalid_source_pose_is_published_as_occluded():
    class Bad(SyntheticSource):
        def next_frame(self):
            f = super().next_frame()
            b = {
                "dsam": BodyPose(np.zeros(3), np.array([2.0, 0.0, 0.0, 0.0])),
                "nan": BodyPose(np.full(3, np.nan), np.array([1.0, 0, 0, 0])),
            }
            return type(f)(f.t_delivered_s, f.t_capture_s, f.frame_number, f.skipped, b)

    base = load_mocap_bridge("bridge_synthetic")
    setup = _on_free_port(
        MocapBridgeSetup(vary(base.bridge, subjects={"dsam": "dsam", "nan": "nan"}), base.link)
    )
    with MocapBridge(setup, Bad(1000.0, [])) as bridge:
        bridge.run(max_frames=5)
    assert bridge.stats.invalid == {"dsam": 5, "nan": 5} and bridge.stats.occluded == {"dsam": 5, "nan": 5}


def test_stats_are_logged_with_rate_and_latency(caplog):
    setup = _on_free_port(load_mocap_bridge("bridge_synthetic"))
    setup = MocapBridgeSetup(vary(setup.bridge, stats_period_s=0.05), setup.link)
    with caplog.at_level(logging.INFO, logger="dsam_companion.mocap_bridge"):
        with MocapBridge(setup, SyntheticSource(300.0, ["dsam"])) as bridge:
            bridge.run(max_frames=60)
    lines = [r.getMessage() for r in caplog.records if "bridge latency" in r.getMessage()]
    assert lines and "Hz" in lines[0] and "published {'dsam':" in lines[0]
    assert bridge.stats.frames == 60 and bridge.stats.published == {"dsam": 60}


def test_cli_runs_and_tells_systemd_it_is_ready(tmp_path, monkeypatch):
    addr = str(tmp_path / "notify")
    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(addr)
    monkeypatch.setenv("NOTIFY_SOCKET", addr)
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # fed every 0.2 s: fits the queue
    port = _free_port()
    link = tmp_path / "link.toml"
    link.write_text(
        f'extends = "{DEFAULT_LINK}"\nname = "t_link"\n[publisher]\nlisten_endpoints = ["tcp/127.0.0.1:{port}"]\n'
        f'[subscriber]\nconnect_endpoints = ["tcp/127.0.0.1:{port}"]\n'
    )
    path = _write_bridge(tmp_path, _bridge_toml(link="link.toml"))
    assert mocap_bridge.main(["--config", str(path), "--duration-s", "0.5", "--log-level", "WARNING"]) == 0
    rx.settimeout(1.0)
    msgs = []
    try:
        while True:
            msgs.append(rx.recv(4096).decode())
    except TimeoutError:
        pass
    rx.close()
    assert msgs[0].startswith("READY=1") and "WATCHDOG=1" in msgs and msgs[-1] == "STOPPING=1"
