"""Mocap over Zenoh: schema, validation, latest-wins ordering, staleness, two-process pub/sub."""

from __future__ import annotations

import copy
import math
import select
import socket
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsam_companion.config.core import ParameterError, vary
from dsam_companion.config.mocap import load_mocap
from dsam_companion.io.mocap import (
    PAYLOAD_SIZE,
    RESTART_CONFIRM_POSES,
    SCHEMA_VERSION,
    MalformedPayload,
    MocapReceiver,
    MocapSubscriber,
    decode_pose,
    encode_pose,
    key_expr_for,
)

PARAMS = load_mocap("default")


def _unit_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


# ------------------------------------------------------------------------------------------
# Schema
# ------------------------------------------------------------------------------------------
def test_layout_matches_the_documented_table():
    q = np.array([0.5, -0.5, 0.5, -0.5])
    b = encode_pose(12.345678, 0x0102030405060708, [1.25, -2.5, 3.0], q, occluded=False)
    assert len(b) == PAYLOAD_SIZE == 80
    assert b[0:2] == b"MP"
    assert b[2] == SCHEMA_VERSION == 1
    assert b[3] == 0
    assert b[4:8] == bytes(4)
    assert b[8:16] == (0x0102030405060708).to_bytes(8, "little")
    assert int.from_bytes(b[16:24], "little") == 12345678
    assert struct.unpack("<3d", b[24:48]) == (1.25, -2.5, 3.0)
    assert struct.unpack("<4d", b[48:80]) == (0.5, -0.5, 0.5, -0.5)  # w, x, y, z
    occ = encode_pose(1.0, 2, None, None, occluded=True)
    assert occ[3] == 1 and occ[24:80] == bytes(56)


@settings(max_examples=200, deadline=None)
@given(
    t=st.floats(0.0, 1e7, allow_nan=False),
    frame=st.integers(0, 2**64 - 1),
    p=st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3),
    seed=st.integers(0, 2**32 - 1),
)
def test_round_trip(t, frame, p, seed):
    q = _unit_quat(np.random.default_rng(seed))
    pose = decode_pose(encode_pose(t, frame, np.array(p), q))
    assert abs(pose.t_capture_s - t) <= 0.5e-6 + 1e-9 * t
    assert pose.frame_number == frame and not pose.occluded
    np.testing.assert_array_equal(pose.p_world_m, p)
    np.testing.assert_allclose(pose.q_wxyz, q, rtol=0, atol=1e-15)


def test_occluded_round_trip_carries_no_pose():
    pose = decode_pose(encode_pose(3.0, 9, None, None, occluded=True))
    assert pose.occluded and pose.frame_number == 9 and pose.t_capture_s == 3.0
    assert np.all(np.isnan(pose.p_world_m)) and np.all(np.isnan(pose.q_wxyz))


@pytest.mark.parametrize(
    "args, match",
    [
        ((-1.0, 0, [0, 0, 0], [1, 0, 0, 0]), "t_capture_s"),
        ((math.nan, 0, [0, 0, 0], [1, 0, 0, 0]), "t_capture_s"),
        ((0.0, -1, [0, 0, 0], [1, 0, 0, 0]), "frame_number"),
        ((0.0, 2**64, [0, 0, 0], [1, 0, 0, 0]), "frame_number"),
        ((0.0, 0, [0, 0, math.inf], [1, 0, 0, 0]), "finite"),
        ((0.0, 0, [0, 0, 0], [1, 0, 0, 0.1]), "unit quaternion"),
        ((0.0, 0, [0, 0], [1, 0, 0, 0]), "3 and q_wxyz 4"),
        ((0.0, 0, None, [1, 0, 0, 0]), "needs p_world_m"),
    ],
)
def test_encode_refuses_what_the_schema_cannot_carry(args, match):
    with pytest.raises(ValueError, match=match):
        encode_pose(*args)


def _patched(payload: bytes, offset: int, fmt: str, *values) -> bytes:
    b = bytearray(payload)
    struct.pack_into(fmt, b, offset, *values)
    return bytes(b)


GOOD = encode_pose(1.0, 10, [0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0])
MALFORMED = {
    "size": [GOOD[:-1], GOOD + b"\x00", b""],
    "magic": [_patched(GOOD, 0, "<2s", b"XX")],
    "version": [_patched(GOOD, 2, "<B", 2), _patched(GOOD, 2, "<B", 0)],
    "non_finite": [_patched(GOOD, 24, "<d", math.nan), _patched(GOOD, 48 + 16, "<d", math.inf)],
    "quaternion": [_patched(GOOD, 48, "<4d", 1.01, 0.0, 0.0, 0.0), _patched(GOOD, 48, "<4d", 0, 0, 0, 0)],
}


@pytest.mark.parametrize("reason", sorted(MALFORMED))
def test_malformed_payloads_are_counted_and_dropped(reason):
    rx = MocapReceiver(PARAMS)
    for bad in MALFORMED[reason]:
        with pytest.raises(MalformedPayload) as exc:
            decode_pose(bad)
        assert exc.value.reason == reason
        assert rx.handle_payload(bad, t_arrival_s=0.0) is False
    assert rx.counters.malformed == {reason: len(MALFORMED[reason])}
    assert rx.latest() is None and rx.counters.accepted == 0
    # The stream keeps working after garbage.
    assert rx.handle_payload(GOOD, t_arrival_s=0.0) is True
    assert rx.latest().frame_number == 10


def test_quaternion_within_tolerance_is_renormalised():
    slightly_off = _patched(GOOD, 48, "<4d", 0.0, 0.6 * 1.0005, 0.8 * 1.0005, 0.0)
    pose = decode_pose(slightly_off, quat_norm_tolerance=1e-3)
    np.testing.assert_allclose(pose.q_wxyz, [0.0, 0.6, 0.8, 0.0], atol=1e-15)
    with pytest.raises(MalformedPayload):
        decode_pose(slightly_off, quat_norm_tolerance=1e-4)


@settings(max_examples=300, deadline=None)
@given(
    payloads=st.lists(st.one_of(st.binary(max_size=120), st.binary(min_size=80, max_size=80)), max_size=20)
)
def test_random_bytes_never_raise_and_every_payload_is_accounted_for(payloads):
    rx = MocapReceiver(PARAMS)
    for i, b in enumerate(payloads):
        rx.handle_payload(b, t_arrival_s=0.001 * i)
    c = rx.counters
    assert c.received == len(payloads)
    assert c.received == c.accepted + c.malformed_total + c.occluded + c.out_of_order + c.inconsistent


def test_unreadable_payload_object_is_counted():
    rx = MocapReceiver(PARAMS)
    assert rx.handle_payload(object(), t_arrival_s=0.0) is False  # type: ignore[arg-type]
    assert rx.counters.malformed == {"unreadable": 1}


# ------------------------------------------------------------------------------------------
# Latest-wins, ordering, staleness (transport-free, deterministic clock)
# ------------------------------------------------------------------------------------------
def _payload(frame: int, x: float = 0.0, occluded: bool = False) -> bytes:
    return encode_pose(0.01 * frame, frame, [x, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], occluded=occluded)


def test_latest_wins_and_older_frames_are_dropped():
    rx = MocapReceiver(PARAMS)
    for frame, t in [(1, 0.010), (3, 0.012), (2, 0.013), (3, 0.014), (4, 0.015), (0, 0.016)]:
        rx.handle_payload(_payload(frame, x=frame), t_arrival_s=t)
    r = rx.latest()
    assert r.frame_number == 4 and r.p_world_m[0] == 4.0 and r.t_arrival_s == 0.015
    assert r.t_capture_s == pytest.approx(0.04)
    assert rx.counters.accepted == 3 and rx.counters.out_of_order == 3


def test_publisher_restart_is_accepted_not_dropped_forever():
    rx = MocapReceiver(PARAMS)
    gap = PARAMS.stream.restart_gap_frames
    rx.handle_payload(_payload(gap + 500), t_arrival_s=1.0)
    # Far behind: a restarted publisher even while the stream is fresh, once RESTART_CONFIRM_POSES
    # of its poses in a row form a stream
    got = [rx.handle_payload(_payload(k), t_arrival_s=1.001 + 0.01 * (k - 3)) for k in range(3, 6)]
    assert got == [False] * (RESTART_CONFIRM_POSES - 1) + [True]
    assert rx.latest().frame_number == 5 and rx.counters.restarts == 1
    assert rx.counters.restart_candidates == RESTART_CONFIRM_POSES
    # Slightly behind but after the stream went stale: also a restart.
    late = 1.021 + 2 * PARAMS.stream.stale_timeout_s
    got = [rx.handle_payload(_payload(k), t_arrival_s=late + 0.01 * k) for k in range(0, 3)]
    assert got == [False, False, True]
    assert rx.latest().frame_number == 2 and rx.counters.restarts == 2
    # Slightly behind while fresh: out of order.
    assert not rx.handle_payload(_payload(0), t_arrival_s=late + 0.021)
    assert rx.counters.out_of_order == 1


def test_stale_detection_with_an_injected_clock():
    now = [100.0]
    rx = MocapReceiver(PARAMS, clock=lambda: now[0])
    timeout = PARAMS.stream.stale_timeout_s
    assert rx.is_stale()  # nothing received yet
    rx.handle_payload(_payload(1))
    assert rx.latest().t_arrival_s == 100.0
    now[0] = 100.0 + 0.9 * timeout
    assert not rx.is_stale()
    now[0] = 100.0 + 1.1 * timeout
    assert rx.is_stale()
    assert rx.is_stale(100.0 + 1.1 * timeout) and not rx.is_stale(100.0 + 0.5 * timeout)
    # An occluded frame proves the link is alive but gives no pose: still stale, latest unchanged.
    rx.handle_payload(_payload(2, occluded=True))
    assert rx.is_stale() and rx.latest().frame_number == 1 and rx.counters.occluded == 1
    rx.handle_payload(_payload(3, x=3.0))
    assert not rx.is_stale() and rx.latest().frame_number == 3


def test_timeout_is_a_parameter():
    rx = MocapReceiver(vary(PARAMS, **{"stream.stale_timeout_s": 0.5}))
    rx.handle_payload(_payload(1), t_arrival_s=0.0)
    assert not rx.is_stale(0.4) and rx.is_stale(0.6)


# ------------------------------------------------------------------------------------------
# Parameters
# ------------------------------------------------------------------------------------------
def test_default_file_is_explicit_peer_without_multicast():
    for side in (PARAMS.publisher, PARAMS.subscriber):
        assert side.mode == "peer" and side.multicast_scouting is False
    assert PARAMS.subscriber.connect_endpoints == PARAMS.publisher.listen_endpoints
    assert PARAMS.key_expr == key_expr_for(PARAMS.stream.subject) == "vicon/dsam/pose"


@pytest.mark.parametrize(
    "change, key",
    [
        ({"subscriber.connect_endpoints": ["127.0.0.1:7450"]}, "subscriber.connect_endpoints"),
        ({"subscriber.mode": "router"}, "subscriber.mode"),
        ({"subscriber.mode": "client", "subscriber.listen_endpoints": ["tcp/127.0.0.1:1"]}, "listen"),
        ({"subscriber.connect_endpoints": []}, "subscriber.connect_endpoints"),
        ({"stream.subject": "a/b"}, "stream.subject"),
        ({"stream.subject": "*"}, "stream.subject"),
        ({"stream.stale_timeout_s": 0.0}, "stream.stale_timeout_s"),
    ],
)
def test_bad_parameters_give_one_clear_error(change, key):
    with pytest.raises(ParameterError) as exc:
        vary(PARAMS, **change)
    assert key in exc.value.key


# ------------------------------------------------------------------------------------------
# Two processes on loopback
# ------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The publisher process. Zenoh may lose the first samples after the two sessions meet (seen:
# up to ~15 frames, even with matching_status already true), so there is a handshake: the
# publisher sends warm-up frames until the subscriber has one ("go"), reports the last warm-up
# frame N, and on "start" sends the test sequence: frames N+1 .. N+50 (frame N+1+i at x = i),
# two garbage payloads, a late frame N+6, frames N+51 .. N+60; then waits for "close".
PUBLISHER_CODE = textwrap.dedent(
    """
    import select, sys, time
    import numpy as np
    from dsam_companion.config.core import vary
    from dsam_companion.config.mocap import load_mocap
    from dsam_companion.io.mocap import MocapPublisher
    changes = dict(a.split("=", 1) for a in sys.argv[1:])
    p = load_mocap("default")
    p = vary(p, **{k: (v.split(",") if k.endswith("endpoints") and v else [] if k.endswith("endpoints") else v)
                   for k, v in changes.items()})
    q = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
    with MocapPublisher(p) as pub:
        if not pub.wait_for_subscriber(15.0):
            print("no subscriber", flush=True)
            sys.exit(3)
        i = 0
        while not select.select([sys.stdin], [], [], 0.005)[0]:
            pub.publish(1e-6 * i, i, [0.0, 0.0, 0.0], q)  # capture 1 us a frame: behind arrival
            i += 1
            if i > 4000:
                sys.exit(4)
        sys.stdin.readline()
        base = i
        print("warm", base - 1, flush=True)
        sys.stdin.readline()
        def send(k):  # 100 Hz, capture times after the warm-up's and in step with arrival
            pub.publish(0.005 + 0.01 * k, base + k, [float(k), -1.0, 2.0], q)
            time.sleep(0.01)
        for k in range(50):
            send(k)
        pub.put_raw(b"short")
        pub.put_raw(b"\\x00" * 80)
        send(5)
        for k in range(50, 60):
            send(k)
        print("sent", pub.published - base, flush=True)
        sys.stdin.readline()
    """
)


def _wait(cond, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def _readline(proc: subprocess.Popen, timeout_s: float = 20.0) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


def _run_pair(pub_changes: dict[str, str], sub_params) -> None:
    args = [f"{k}={v}" for k, v in pub_changes.items()]
    with MocapSubscriber(sub_params) as sub:
        proc = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER_CODE, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        try:
            assert _wait(lambda: sub.latest() is not None), "no warm-up frame arrived"
            proc.stdin.write("go\n")
            proc.stdin.flush()
            line = _readline(proc)
            assert line.startswith("warm"), line
            last_warm = int(line.split()[1])
            assert _wait(lambda: sub.latest().frame_number == last_warm)
            before = copy.deepcopy(sub.counters)
            proc.stdin.write("start\n")
            proc.stdin.flush()
            base = last_warm + 1
            _wait(lambda: sub.latest().frame_number == base + 59)
            r = sub.latest()
            t_check = time.monotonic()
        finally:
            out, err = proc.communicate("close\n", timeout=20)
        assert proc.returncode == 0, (out, err[-2000:])
        assert "sent 61" in out
        assert r.frame_number == base + 59, (sub.counters, out, err[-2000:])
        np.testing.assert_array_equal(r.p_world_m, [59.0, -1.0, 2.0])
        np.testing.assert_allclose(r.q_wxyz, [np.cos(0.3), 0.0, 0.0, np.sin(0.3)], atol=1e-15)
        assert r.t_capture_s == pytest.approx(0.595)
        c = sub.counters
        assert {k: v - before.malformed.get(k, 0) for k, v in c.malformed.items()} == {"size": 1, "magic": 1}
        assert c.out_of_order - before.out_of_order == 1  # the late frame
        assert c.received - before.received == 63 and c.accepted - before.accepted == 60
        # Stale detection on the subscriber's clock once the publisher is silent.
        assert not sub.is_stale(r.t_arrival_s + 0.5 * sub_params.stream.stale_timeout_s)
        assert sub.is_stale(max(t_check, r.t_arrival_s) + 2.0 * sub_params.stream.stale_timeout_s)


def test_two_processes_peer_publisher_listens_subscriber_connects():
    ep = f"tcp/127.0.0.1:{_free_port()}"
    sub_params = vary(PARAMS, **{"publisher.listen_endpoints": [ep], "subscriber.connect_endpoints": [ep]})
    # The subscriber is up first and connects while nobody listens yet: it must retry.
    _run_pair({"publisher.listen_endpoints": ep, "subscriber.connect_endpoints": ep}, sub_params)


def test_two_processes_client_publisher_connects_to_listening_subscriber():
    ep = f"tcp/127.0.0.1:{_free_port()}"
    changes = {
        "publisher.mode": "client",
        "publisher.listen_endpoints": "",
        "publisher.connect_endpoints": ep,
        "subscriber.listen_endpoints": ep,
        "subscriber.connect_endpoints": "",
    }
    sub_params = vary(
        PARAMS,
        **{
            "publisher.mode": "client",
            "publisher.listen_endpoints": [],
            "publisher.connect_endpoints": [ep],
            "subscriber.listen_endpoints": [ep],
            "subscriber.connect_endpoints": [],
        },
    )
    _run_pair(changes, sub_params)


def test_subscriber_close_is_idempotent():
    ep = f"tcp/127.0.0.1:{_free_port()}"
    sub = MocapSubscriber(vary(PARAMS, **{"subscriber.connect_endpoints": [ep]}))
    sub.close()
    sub.close()


def test_has_subscribers_is_false_until_a_subscriber_connects():
    """Zenoh 1.10's MatchingStatus object is always truthy; the flag is ``.matching``."""
    from dsam_companion.io.mocap import MocapPublisher, MocapSubscriber

    port = _free_port()
    ep = [f"tcp/127.0.0.1:{port}"]
    p = vary(PARAMS, **{"publisher.listen_endpoints": ep, "subscriber.connect_endpoints": ep})
    with MocapPublisher(p) as pub:
        assert not pub.has_subscribers()
        with MocapSubscriber(p):
            assert pub.wait_for_subscriber(10.0)


def test_poses_wait_in_zenoh_until_read_and_are_handled_on_the_readers_thread(monkeypatch):
    """No Python runs on Zenoh's threads: the poses queue until the reader takes them, all at
    once, on the reader's own thread (and beyond the queue's depth only the newest are kept)."""
    import threading

    from dsam_companion.io.mocap import SUBSCRIBER_QUEUE, MocapPublisher, MocapSubscriber

    port = _free_port()
    ep = [f"tcp/127.0.0.1:{port}"]
    p = vary(PARAMS, **{"publisher.listen_endpoints": ep, "subscriber.connect_endpoints": ep})
    threads = set()
    original = MocapSubscriber.handle_payload

    def recording(self, payload, t_arrival_s=None):
        threads.add(threading.get_ident())
        return original(self, payload, t_arrival_s)

    monkeypatch.setattr(MocapSubscriber, "handle_payload", recording)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    with MocapPublisher(p) as pub, MocapSubscriber(p) as sub:
        assert pub.wait_for_subscriber(10.0)
        assert _wait(lambda: (pub.publish(0.0, 0, np.zeros(3), q), sub.latest() is not None)[1])
        time.sleep(0.3)  # the warm-up's last copies arrive
        base = sub.latest().frame_number
        received = sub.counters.received
        for k in range(1, 11):  # paced: the publisher drops poses that find its queue busy
            pub.publish(0.01 * k, base + k, np.full(3, float(k)), q)
            time.sleep(0.003)
        time.sleep(0.5)  # delivered to the subscriber's queue meanwhile; nothing handled yet
        assert sub.counters.received == received
        r = sub.latest()
        assert r.frame_number == base + 10 and sub.counters.received == received + 10
        np.testing.assert_array_equal(r.p_world_m, [10.0, 10.0, 10.0])
        received = sub.counters.received
        for k in range(11, 11 + 2 * SUBSCRIBER_QUEUE):
            pub.publish(0.01 * k, base + k, np.zeros(3), q)
            time.sleep(0.003)
        time.sleep(0.5)
        assert sub.latest().frame_number == base + 10 + 2 * SUBSCRIBER_QUEUE
        assert sub.counters.received - received <= SUBSCRIBER_QUEUE  # the oldest were dropped
    assert threads == {threading.get_ident()}


def _genuine(frame: int) -> bytes:
    return encode_pose(0.01 * frame, frame, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "fake",
    [
        encode_pose(0.01 * 5, 6, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),  # next frame number, old time
        encode_pose(0.01 * 5, 400, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),  # frames ahead, same time
        encode_pose(0.01 * 5 + 1000.0, 6, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),  # 1000 s in the future
        encode_pose(0.01 * 5, (1 << 64) - 1, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),  # the last frame number
    ],
)
def test_no_single_hostile_pose_makes_the_genuine_stream_look_old(fake):
    """A spoofed or corrupted pose, however numbered or stamped, is dropped (or, for a frame
    number beyond the restart gap, re-anchors once) and the genuine 100 Hz stream goes on."""
    rx = MocapReceiver(PARAMS)
    for k in range(6):
        rx.handle_payload(_genuine(k), t_arrival_s=0.01 * k)
    rx.take_new()
    rx.handle_payload(fake, t_arrival_s=0.055)
    for k in range(6, 20):
        rx.handle_payload(_genuine(k), t_arrival_s=0.01 * k)
    frames = [r.frame_number for r in rx.take_new()]
    assert frames[-14:] == list(range(6, 20)), (frames, rx.counters)
    assert rx.latest().frame_number == 19


def test_take_new_hands_each_accepted_pose_over_once():
    rx = MocapReceiver(PARAMS)
    for k in range(3):
        rx.handle_payload(_genuine(k), t_arrival_s=0.01 * k)
    assert [r.frame_number for r in rx.take_new()] == [0, 1, 2]
    assert rx.take_new() == []
    rx.handle_payload(_genuine(3), t_arrival_s=0.03)
    assert [r.frame_number for r in rx.take_new()] == [3]
