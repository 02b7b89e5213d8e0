"""The fuzzer's generators and attackers (sitl/adversary.py) do what they claim: valid-CRC frames
decode with a plain pymavlink parser, damaged ones do not, every generator is deterministic by
seed, and the attackers send exactly their bounded count to a real socket or Zenoh key."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest

from dsam_companion.io.dialect.generated import dsam
from dsam_companion.io.mocap import MalformedPayload, decode_pose
from sitl import adversary as adv


def _plain_parser():
    mav = dsam.MAVLink(None, 0, 0)
    mav.robust_parsing = True
    return mav


def _decode_all(frames: list[bytes]) -> list:
    """Each frame through a fresh plain pymavlink parser; a message of the dialect (CRC checked)
    or None per frame (pymavlink returns frames of unknown ids unchecked: not decoded here)."""
    out = []
    for f in frames:
        mav = _plain_parser()
        msgs = [
            m
            for m in (mav.parse_buffer(f) or [])
            if not isinstance(m, (dsam.MAVLink_bad_data, dsam.MAVLink_unknown))
        ]
        out.append(msgs[0] if len(msgs) == 1 else None)
    return out


def test_valid_crc_frames_decode_with_a_plain_pymavlink_parser():
    gen = adv.ValidFrames()
    frames = adv.preview(gen, seed=3, n=2000)
    msgs = _decode_all(frames)
    assert all(m is not None for m in msgs)
    ids = {m.get_msgId() for m in msgs}
    assert len(ids) > 150  # random ids across the dialect's ~214
    assert ids <= set(dsam.mavlink_map)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} <= set(adv.FOREIGN_IDS)
    for f, m in zip(frames, msgs, strict=True):
        assert m.get_seq() == f[4]


def test_valid_frames_several_per_datagram_and_any_sender():
    gen = adv.ValidFrames(senders=None, per_datagram=5)
    data = adv.preview(gen, seed=1, n=50)
    mav = _plain_parser()
    msgs = [m for d in data for m in (mav.parse_buffer(d) or [])]
    assert len([m for m in msgs if not isinstance(m, dsam.MAVLink_bad_data)]) == 250
    assert len({m.get_srcSystem() for m in msgs}) > 50


def test_random_datagrams_lengths_and_determinism():
    gen = adv.RandomDatagrams()
    a = adv.preview(gen, seed=7, n=3000)
    assert a == adv.preview(gen, seed=7, n=3000)
    assert a != adv.preview(gen, seed=8, n=3000)
    lengths = [len(d) for d in a]
    assert min(lengths) >= 1 and max(lengths) <= 1400
    assert min(lengths) < 30 and max(lengths) > 1370  # the whole range is drawn


def _genuine_sensor_frames(n: int) -> list[bytes]:
    from dsam_companion.io.mavlink import MavlinkCodec, sensor_msg

    fc = MavlinkCodec(*adv.FC_ID)
    return [
        fc.encode(sensor_msg(1000 * k + 2000, [0.1, 0, 0], [0, 0, 9.8], [100, 100, 100, 100], [0, 0]))
        for k in range(n)
    ]


def test_mutations_of_genuine_frames():
    captured = _genuine_sensor_frames(20)
    gen = adv.Mutations(captured)
    rng = np.random.default_rng(0)
    by_kind: dict[str, list[bytes]] = {}
    for _ in range(700):
        before = dict(gen.counts)
        d = gen(rng)
        kind = next(k for k in gen.counts if gen.counts[k] != before.get(k, 0))
        by_kind.setdefault(kind, []).append(d)
    assert set(by_kind) == set(adv.MUTATIONS)
    decoded = {k: _decode_all(v) for k, v in by_kind.items()}
    # damaged frames never decode; the valid-CRC ones do, with their genuine content
    for kind in ("truncate", "bitflip", "length_lie"):
        assert all(m is None for m in decoded[kind]), kind
    assert all(d in captured for d in by_kind["replay"])
    assert all(d[: len(d) // 2] in captured and d[: len(d) // 2] * 2 == d for d in by_kind["duplicate"])
    for d, m in zip(by_kind["seq_jump"], decoded["seq_jump"], strict=True):
        assert m is not None and m.get_msgId() == dsam.MAVLINK_MSG_ID_DSAM_SENSOR
        original = next(c for c in captured if c[10:-2] == d[10:-2])
        assert m.get_seq() != original[4] and (m.get_srcSystem(), m.get_srcComponent()) == adv.FC_ID
    lied = [d for d in by_kind["length_lie_crc"]]
    assert all(d[1] != c[1] for d in lied for c in captured[:1])


def test_mutations_refuse_nothing_to_mutate():
    with pytest.raises(ValueError, match="captured"):
        adv.Mutations([])


def test_frames_from_tlog_filters_by_source_and_message(tmp_path):
    from dsam_companion.io.mavlink import MavlinkCodec

    sensors = _genuine_sensor_frames(5)
    other = MavlinkCodec(1, 191).encode(dsam.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
    path = tmp_path / "x.tlog"
    with path.open("wb") as f:
        for fr in [sensors[0], other, *sensors[1:]]:
            f.write(struct.pack(">Q", 1_700_000_000_000_000) + fr)
        f.write(struct.pack(">Q", 1) + sensors[0][:9])  # torn last record
    assert adv.frames_from_tlog(path) == [sensors[0], other, *sensors[1:]]
    assert adv.frames_from_tlog(path, source=adv.FC_ID) == sensors
    assert adv.frames_from_tlog(path, msg_id=dsam.MAVLINK_MSG_ID_HEARTBEAT) == [other]


def test_command_flood_from_a_foreign_id_cycles_through_the_commands():
    gen = adv.CommandFlood()
    msgs = _decode_all(adv.preview(gen, seed=0, n=60))
    assert all(m is not None and m.get_type() == "COMMAND_LONG" for m in msgs)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(42, 190)}
    assert {(m.target_system, m.target_component) for m in msgs} == {adv.COMPANION_ID}
    got = {(m.command, m.param1, m.param2) for m in msgs}
    assert (dsam.MAV_CMD_DO_FLIGHTTERMINATION, 1.0, 0.0) in got
    assert (dsam.MAV_CMD_NAV_LAND, 0.0, 0.0) in got
    assert (dsam.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0) in got
    assert (dsam.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0) in got
    assert (dsam.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) in got
    assert [m.get_seq() for m in msgs] == list(range(60))


def test_sensor_times_zero_past_future_from_the_peer():
    gen = adv.SensorTimes()
    msgs = _decode_all(adv.preview(gen, seed=5, n=300))
    assert all(m is not None and m.get_type() == "DSAM_SENSOR" for m in msgs)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {adv.FC_ID}
    t = np.array([m.sample_time_us for m in msgs])
    assert np.any(t == 0)
    assert np.any((t > 0) & (t <= 500_000))
    assert np.any(t >= 1_000_000_000)
    assert set(gen.counts) == set(adv.SENSOR_TIMES)


def test_spoofed_ids():
    hb = dsam.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    gen = adv.Spoofed(lambda rng: hb, [adv.FC_ID, adv.COMPANION_ID, (42, 1)])
    msgs = _decode_all(adv.preview(gen, seed=2, n=100))
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {adv.FC_ID, adv.COMPANION_ID, (42, 1)}


def test_mocap_garbage_kinds():
    observed = decode_pose(adv.pose_payload(12_345_678, 1234, (0.1, 0.2, 0.5), (1, 0, 0, 0)))
    gen = adv.MocapGarbage()
    rng = np.random.default_rng(4)
    seen: dict[str, list[bytes]] = {}
    for _ in range(900):
        before = dict(gen.counts)
        d = gen(rng, observed)
        kind = next(k for k in gen.counts if gen.counts[k] != before.get(k, 0))
        seen.setdefault(kind, []).append(d)
    assert set(seen) == set(adv.MOCAP_KINDS)
    for d in seen["nan"]:
        with pytest.raises(MalformedPayload, match="non_finite"):
            decode_pose(d)
    # schema-valid but hostile: they decode, so only the companion's sanity checks stand between
    huge = [decode_pose(d) for d in seen["huge"]]
    assert min(np.linalg.norm(p.p_world_m) for p in huge) >= 999.0
    assert all(decode_pose(d).t_capture_s == pytest.approx(1012.345678) for d in seen["future"])
    assert all(decode_pose(d).t_capture_s == 0.0 for d in seen["past"])
    ahead = [decode_pose(d).frame_number - 1234 for d in seen["frame_ahead"]]
    assert min(ahead) >= 1 and max(ahead) <= 500
    assert {decode_pose(d).frame_number for d in seen["frame_max"]} == {2**64 - 1}
    assert {decode_pose(d).frame_number for d in seen["frame_zero"]} == {0}
    assert not math.isnan(decode_pose(seen["future"][0]).p_world_m[0])


def test_udp_attacker_sends_exactly_its_bounded_count_and_reads_answers():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    gen = adv.RandomDatagrams(max_len=200)
    att = adv.UdpAttacker(rx.getsockname(), 2000.0, gen, seed=11, max_count=500, max_s=10.0)
    try:
        att.start()
        got = [rx.recv(2048) for _ in range(500)]
        rx.sendto(adv.encode_as(dsam.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3), 1, 191), att.address)
        att.join(10.0)
        assert not att.is_alive()
        assert got == adv.preview(gen, seed=11, n=500)
        assert att.sent == 500
        rx.settimeout(0.2)
        with pytest.raises(TimeoutError):
            rx.recv(2048)  # not one more
    finally:
        att.close()
        rx.close()


def test_udp_attacker_stops_at_its_duration_and_refuses_other_hosts():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    att = adv.UdpAttacker(rx.getsockname(), 100.0, adv.RandomDatagrams(), seed=0, max_count=10**6, max_s=0.5)
    try:
        t0 = time.monotonic()
        att.start()
        att.join(5.0)
        assert not att.is_alive() and time.monotonic() - t0 < 5.0
        assert 10 <= att.sent <= 60  # ~0.5 s at 100/s
    finally:
        att.close()
        rx.close()
    with pytest.raises(ValueError, match="127.0.0.1"):
        adv.UdpAttacker(("10.0.0.1", 14570), 1.0, adv.RandomDatagrams())


def test_udp_attacker_counts_frames_sent_back_to_it():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    att = adv.UdpAttacker(
        rx.getsockname(), 20.0, adv.RandomDatagrams(max_len=10), seed=0, max_count=20, max_s=5.0
    )
    try:
        att.start()
        rx.recv(64)
        hb = adv.encode_as(dsam.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3), 1, 191)
        rx.sendto(hb + hb[:5], att.address)
        att.join(5.0)
        assert att.received == 1 and att.received_frames == 1
        assert att.received_by_name == {"HEARTBEAT": 1}
    finally:
        att.close()
        rx.close()


def test_zenoh_attacker_reaches_the_subscriber_and_observes_the_genuine_stream(tmp_path):
    from dsam_companion.config.mocap import load_mocap
    from dsam_companion.io.mocap import MocapPublisher, MocapSubscriber
    from experiments.loopback import _free_port

    port = _free_port(socket.SOCK_STREAM)
    f = tmp_path / "mocap.toml"
    from dsam_companion.config.search import params_dir

    f.write_text(
        f'extends = "{params_dir().resolve() / "mocap" / "default.toml"}"\n'
        f'[publisher]\nlisten_endpoints = ["tcp/127.0.0.1:{port}"]\n'
        f'[subscriber]\nconnect_endpoints = ["tcp/127.0.0.1:{port}"]\n'
    )
    params = load_mocap(str(f))
    with MocapPublisher(params) as pub, MocapSubscriber(params) as sub:
        assert pub.wait_for_subscriber(5.0)
        att = adv.ZenohAttacker(
            [f"tcp/127.0.0.1:{port}"], params.key_expr, 200.0, adv.MocapGarbage(kinds=("nan",)),
            seed=1, max_count=40, max_s=5.0,
        )  # fmt: skip
        try:
            assert att.connected(5.0)
            deadline = time.monotonic() + 5.0
            while att.observe() is None and time.monotonic() < deadline:
                pub.publish(1.0, 7, np.array([0.0, 0.0, 0.5]), np.array([1.0, 0, 0, 0]))
                time.sleep(0.02)
            assert att.observed is not None and att.observed.frame_number == 7
            att.start()
            att.join(10.0)
            assert att.sent == 40 and att.errors == 0
            deadline = time.monotonic() + 3.0
            while sub.counters.malformed.get("non_finite", 0) < 40 and time.monotonic() < deadline:
                sub.poll()
                time.sleep(0.02)
            assert sub.counters.malformed.get("non_finite", 0) == 40
        finally:
            att.close()
    with pytest.raises(ValueError, match="127.0.0.1"):
        adv.ZenohAttacker(["tcp/192.168.1.2:7450"], "vicon/dsam/pose", 1.0, adv.MocapGarbage())
