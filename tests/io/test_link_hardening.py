"""The link under hostile traffic, tried from outside over real UDP sockets on 127.0.0.1: source
allowlist, own-id spoofs, a junk sender against the reply path, a fixed remote, the per-poll
budget, the sequence restart policy, signing timestamps across a restart, the datagram
pre-filter, and random datagrams."""

from __future__ import annotations

import json
import select
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, vary
from dsam_companion.config.link import LinkParams, load_link, write_signing_key
from dsam_companion.io.mavlink import (
    MavlinkCodec,
    MavlinkLink,
    UdpTransport,
    dialect,
    rotor_speed_cmd,
    sensor_msg,
)

from .test_link import FakeClock  # the link's clock, stepped by the test

KEY = bytes(range(7, 39))
LOCAL = {"transport.udp_local": "127.0.0.1:0"}


class Tlog:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write_frame(self, frame: bytes, t_unix_us: int | None = None) -> None:
        self.frames.append(bytes(frame))


def _params(name: str, **over: object) -> LinkParams:
    return vary(load_link(name), **{**LOCAL, **over})


def _gcs_endpoint(clock=None, **over: object) -> MavlinkLink:
    """The companion's ground-station endpoint: learns its reply peer (udp_remote = '')."""
    p = _params("companion_gcs", **{"timing.timesync_rate_hz": 0.0, **over})
    return MavlinkLink(p, UdpTransport(("127.0.0.1", 0), None), clock_ns=clock or time.monotonic_ns)


def _gcs_client(endpoint: MavlinkLink, **over: object) -> MavlinkLink:
    p = _params("gcs_client", **{"timing.timesync_rate_hz": 0.0, **over})
    return MavlinkLink(p, UdpTransport(("127.0.0.1", 0), endpoint.transport.local_address))


def _raw() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


def _wait_readable(link: MavlinkLink, timeout_s: float = 1.0) -> None:
    select.select([link.transport.fileno()], [], [], timeout_s)


def _poll_until(link: MavlinkLink, cond, timeout_s: float = 2.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond(got):
        _wait_readable(link, 0.005)
        got += link.poll()
    return got


def _ids(msgs) -> list[int]:
    return [m.get_msgId() for m in msgs]


def _hb() -> dialect.MAVLink_message:
    return dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


def _cmd(command: int = dialect.MAV_CMD_DO_FLIGHTTERMINATION) -> dialect.MAVLink_message:
    return dialect.MAVLink_command_long_message(1, 191, command, 0, 1, 0, 0, 0, 0, 0, 0)


def _accounted(codec: MavlinkCodec) -> bool:
    s = codec.stats
    return s.bytes_in == s.bytes_accepted + s.bytes_dropped + codec.pending_bytes


# ---------------------------------------------------------------------------------------------
# Sources
# ---------------------------------------------------------------------------------------------
def test_foreign_system_and_own_id_frames_are_dropped_counted_and_never_logged() -> None:
    link = _gcs_endpoint()
    link.tlog = tlog = Tlog()
    stranger = _raw()
    dest = link.transport.local_address
    try:
        foreign = MavlinkCodec(42, 190).encode(_cmd())
        own = MavlinkCodec(1, 191).encode(_cmd())  # claims to be the companion itself
        genuine = MavlinkCodec(255, 190).encode(_hb())
        for frame in (foreign, own, genuine):
            stranger.sendto(frame, dest)
        got = _poll_until(link, lambda g: len(g) >= 1)
        time.sleep(0.01)
        got += link.poll()
        assert [bytes(m.get_msgbuf()) for m in got] == [genuine]
        st = link.stats
        assert (st.foreign_source, st.own_id_spoof) == (1, 1)
        assert foreign not in tlog.frames and own not in tlog.frames and genuine in tlog.frames
        assert st.parser["frames_accepted"] == 3  # the codec took them; the link's policy dropped two
        # What we send is in the tlog as before (our heartbeat, to the learnt reply peer).
        assert any(MavlinkCodec(9, 9).feed(f)[0].get_srcSystem() == 1 for f in tlog.frames if f != genuine)
    finally:
        stranger.close()
        link.close()


def test_allowed_system_ids_admit_a_second_ground_station() -> None:
    link = _gcs_endpoint(**{"peer.allowed_system_ids": [255, 42]})
    stranger = _raw()
    try:
        stranger.sendto(MavlinkCodec(42, 190).encode(_cmd()), link.transport.local_address)
        stranger.sendto(MavlinkCodec(43, 190).encode(_cmd()), link.transport.local_address)
        got = _poll_until(link, lambda g: link.foreign_source >= 1)
        assert [m.get_srcSystem() for m in got] == [42] and link.foreign_source == 1
    finally:
        stranger.close()
        link.close()


@pytest.mark.parametrize(
    ("ids", "rule"),
    [([0], ">= 1"), ([256], "<= 255"), ([255, 255], "unique"), ([1.5], "integer"), ([[1, 2]], "flat")],
)
def test_allowed_system_ids_are_validated(ids: list, rule: str) -> None:
    with pytest.raises(ParameterError) as ei:
        vary(load_link("companion_gcs"), **{"peer.allowed_system_ids": ids})
    assert ei.value.key == "peer.allowed_system_ids" and rule in ei.value.rule


@pytest.mark.parametrize(
    ("key", "value", "rule"),
    [
        ("parser.max_datagrams_per_poll", 0, ">= 1"),
        ("parser.max_bytes_per_poll", 1000, ">= 1024"),
        ("signing.persist_period_s", 0.0, "> 0"),
    ],
)
def test_budget_and_persist_keys_are_validated(key: str, value: object, rule: str) -> None:
    with pytest.raises(ParameterError) as ei:
        vary(load_link("companion_gcs"), **{key: value})
    assert ei.value.key == key and rule in ei.value.rule


# ---------------------------------------------------------------------------------------------
# The reply path
# ---------------------------------------------------------------------------------------------
def _heartbeats_from(frames: list[bytes], system: int) -> int:
    rx = MavlinkCodec(77, 77)
    return sum(
        1
        for d in frames
        for m in rx.feed_datagram(d)
        if m.get_msgId() == dialect.MAVLINK_MSG_ID_HEARTBEAT and m.get_srcSystem() == system
    )


def test_a_junk_sender_cannot_take_the_reply_path() -> None:
    """20 junk datagrams per heartbeat period, foreign ids and frames claiming the ground
    station's own ids, from another socket: the real ground station keeps every heartbeat."""
    link = _gcs_endpoint(**{"timing.heartbeat_rate_hz": 50.0})
    gcs = _gcs_client(link)
    junk = _raw()
    rng = np.random.default_rng(3)
    dest = link.transport.local_address
    spoof_gcs = MavlinkCodec(255, 190)  # an allowed id, from the wrong address
    foreign = MavlinkCodec(42, 190)
    try:
        gcs.send_heartbeat()
        _poll_until(link, lambda g: link.reply_peer is not None)
        assert link.reply_peer == gcs.transport.local_address
        got = []
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            for _ in range(20):
                junk.sendto(rng.integers(0, 256, int(rng.integers(64, 1400)), dtype=np.uint8).tobytes(), dest)
            junk.sendto(spoof_gcs.encode(_hb()), dest)
            junk.sendto(foreign.encode(_cmd()), dest)
            link.poll()
            got += gcs.poll()  # the real ground station answers (its heartbeat when due)
            time.sleep(0.02)
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            select.select([gcs.transport.fileno()], [], [], 0.01)
            got += gcs.poll()
        assert _drain(junk) == []  # the junk sender got nothing back
        hbs = [m for m in got if m.get_msgId() == dialect.MAVLINK_MSG_ID_HEARTBEAT]
        assert len(hbs) >= 20  # 50 Hz for 0.6 s, allowing a loaded machine
        assert link.reply_peer == gcs.transport.local_address and link.reply_peer_changes == 1
        assert link.foreign_source >= 1 and link.shed_datagrams >= 1  # the budget held the flood
    finally:
        junk.close()
        gcs.close()
        link.close()


def test_reply_peer_moves_only_after_the_current_one_fell_silent() -> None:
    clock = FakeClock()
    link = _gcs_endpoint(clock)
    gcs = _gcs_client(link)
    other = _raw()
    dest = link.transport.local_address
    second = MavlinkCodec(255, 190)
    try:
        gcs.send_heartbeat()
        _poll_until(link, lambda g: link.reply_peer is not None)
        first_addr = link.reply_peer
        clock.advance(2.9)  # within timing.heartbeat_timeout_s (3 s)
        other.sendto(second.encode(_hb()), dest)
        _poll_until(link, lambda g: len(g) >= 1)
        assert link.reply_peer == first_addr and link.reply_peer_changes == 1
        clock.advance(3.1)  # the first has been silent > 3 s: a live allowed peer may take over
        other.sendto(second.encode(_hb()), dest)
        _poll_until(link, lambda g: len(g) >= 1)
        assert link.reply_peer == other.getsockname() and link.reply_peer_changes == 2
        link.send_heartbeat()
        time.sleep(0.01)
        assert _drain(other) != []
    finally:
        other.close()
        gcs.close()
        link.close()


def test_with_signing_unsigned_frames_never_teach_the_reply_peer(tmp_path: Path) -> None:
    key = tmp_path / "k"
    write_signing_key(key, KEY)
    signed = {"signing.key_file": str(key)}
    clock = FakeClock()
    link = _gcs_endpoint(clock, **signed, **{"signing.timestamp_file": str(tmp_path / "ep.ts")})
    gcs = _gcs_client(link, **signed, **{"signing.timestamp_file": str(tmp_path / "gcs.ts")})
    spoofer = _raw()
    try:
        spoofer.sendto(MavlinkCodec(255, 190).encode(_hb()), link.transport.local_address)
        got = _poll_until(link, lambda g: len(g) >= 1)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_HEARTBEAT] and not got[0].get_signed()
        assert link.reply_peer is None  # an unsigned HEARTBEAT is delivered but proves nothing
        gcs.send_heartbeat()
        _poll_until(link, lambda g: len(g) >= 1)
        assert link.reply_peer == gcs.transport.local_address
        clock.advance(10.0)  # the ground station falls silent; the unsigned spoofer keeps talking
        spoofer.sendto(MavlinkCodec(255, 190).encode(_hb()), link.transport.local_address)
        _poll_until(link, lambda g: len(g) >= 1)
        assert link.reply_peer == gcs.transport.local_address and link.reply_peer_changes == 1
    finally:
        spoofer.close()
        gcs.close()
        link.close()


def test_a_fixed_remote_drops_datagrams_from_other_addresses_unparsed() -> None:
    peer = _raw()
    p = _params("companion_udp", **{"transport.udp_remote": f"127.0.0.1:{peer.getsockname()[1]}"})
    link = MavlinkLink(p)
    stranger = _raw()
    try:
        frame = MavlinkCodec(1, 1).encode(_hb())  # the flight controller's ids
        stranger.sendto(frame, link.transport.local_address)
        stranger.sendto(b"\xfd" * 500, link.transport.local_address)
        _wait_readable(link)
        time.sleep(0.01)
        assert link.poll() == [] and link.stats.foreign_address == 2
        assert link.codec.stats.bytes_in == 0  # never parsed
        peer.sendto(frame, link.transport.local_address)
        assert _ids(_poll_until(link, lambda g: len(g) >= 1)) == [dialect.MAVLINK_MSG_ID_HEARTBEAT]
    finally:
        stranger.close()
        peer.close()
        link.close()


# ---------------------------------------------------------------------------------------------
# Budget
# ---------------------------------------------------------------------------------------------
def test_budget_sheds_the_excess_and_serves_the_reply_peer_first() -> None:
    link = _gcs_endpoint(**{"parser.max_datagrams_per_poll": 4, "parser.max_bytes_per_poll": 4096})
    gcs = _gcs_client(link)
    junk = _raw()
    try:
        gcs.send_heartbeat()
        _poll_until(link, lambda g: link.reply_peer is not None)
        sizes = [200 + 10 * k for k in range(30)]
        for n in sizes:
            junk.sendto(bytes([0x55]) * n, link.transport.local_address)
        gcs.send_command_long(dialect.MAV_CMD_NAV_LAND)  # queued behind the junk
        time.sleep(0.02)
        got = link.poll()
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG]  # the peer's, first
        st = link.stats
        # the peer's datagram and 3 junk ones parsed (4 per poll); the 27 others read and dropped
        assert st.shed_datagrams == 27 and st.shed_bytes == sum(sizes[3:])
        assert link.poll() == [] and link.stats.shed_datagrams == 27  # nothing was left queued
        # The byte budget: of 4 datagrams of 1400 bytes, 2 fit in 4096.
        for _ in range(4):
            junk.sendto(bytes(1400), link.transport.local_address)
        time.sleep(0.02)
        link.poll()
        assert link.stats.shed_datagrams == 29 and link.stats.shed_bytes == sum(sizes[3:]) + 2800
    finally:
        junk.close()
        gcs.close()
        link.close()


def test_a_burst_of_sensor_frames_after_a_stall_is_not_shed() -> None:
    """The FC link with the shipped budget: 60 sensor datagrams (a 120 ms stall at 500 Hz) plus
    heartbeats and TIMESYNC queued while the companion was busy all come out of one poll."""
    fc_t = UdpTransport(("127.0.0.1", 0), None)
    co_t = UdpTransport(("127.0.0.1", 0), fc_t.local_address)
    fc_t.remote = co_t.local_address
    fc = MavlinkLink(_params("sitl_udp"), fc_t)
    co = MavlinkLink(_params("companion_udp"), co_t)
    try:
        fc.poll()  # heartbeat and a TIMESYNC request
        for k in range(60):
            fc.send_sensor(2000 * k, [0, 0, 0], [0, 0, 9.81], [900.0] * 4, [0.0, 0.0])
        time.sleep(0.05)
        got = co.poll()
        sensors = [m for m in got if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR]
        assert [m.sample_time_us for m in sensors] == [2000 * k for k in range(60)]
        assert co.stats.shed_datagrams == 0 and co.stats.parser["frames_dropped"] == 0
    finally:
        fc.close()
        co.close()


# ---------------------------------------------------------------------------------------------
# Sequence restart policy
# ---------------------------------------------------------------------------------------------
def test_a_peer_that_restarts_its_sequence_loses_at_most_one_frame() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191, reorder_window=16)
    for _ in range(6):  # sequence 0..5
        assert len(rx.feed_datagram(tx.encode(_hb()))) == 1
    restarted = MavlinkCodec(1, 1)  # starts again at 0: 5 behind, inside the reorder window
    out = [len(rx.feed_datagram(restarted.encode(_hb()))) for _ in range(5)]
    assert out == [0, 1, 1, 1, 1]
    assert rx.stats.sequence_restarts == 1 and rx.stats.late == 1


def test_one_spoofed_sequence_jump_costs_the_genuine_stream_one_frame() -> None:
    """Issue 14 item 8: a frame claiming the peer's ids with a sequence jump made the genuine
    frames count as late until the genuine sequence caught up."""
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191, reorder_window=16)
    frames = [tx.encode(_hb()) for _ in range(40)]
    for f in frames[:10]:
        assert len(rx.feed_datagram(f)) == 1
    spoof = MavlinkCodec(1, 1)
    spoof.mav.seq = 20  # 10 ahead of the genuine stream
    assert len(rx.feed_datagram(spoof.encode(rotor_speed_cmd(1, 191, 0, [0, 0, 0, 0])))) == 1
    got = [len(rx.feed_datagram(f)) for f in frames[10:40]]
    assert got == [0] + [1] * 29 and rx.stats.sequence_restarts == 1


def test_a_late_frame_followed_by_in_order_traffic_is_still_just_late() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191, reorder_window=16)
    f = [tx.encode(_hb()) for _ in range(6)]
    got = [len(rx.feed_datagram(x)) for x in (f[0], f[1], f[3], f[2], f[4], f[5])]
    assert got == [1, 1, 1, 0, 1, 1] and rx.stats.late == 1 and rx.stats.sequence_restarts == 0


def test_signed_frames_of_a_restarted_peer_are_accepted_at_once() -> None:
    rx = MavlinkCodec(1, 191, signing_key=KEY)
    tx = MavlinkCodec(1, 1, signing_key=KEY, signing_link_id=2)
    for _ in range(6):
        assert len(rx.feed_datagram(tx.encode(_hb()))) == 1
    restarted = MavlinkCodec(1, 1, signing_key=KEY, signing_link_id=2)  # sequence 0, clock later
    restarted.mav.signing.timestamp = tx.mav.signing.timestamp + 10 * 100_000  # its clock is later
    assert len(rx.feed_datagram(restarted.encode(_cmd()))) == 1
    assert rx.stats.sequence_restarts == 1
    replay = tx.encode(_cmd())  # (a HEARTBEAT would pass as unsigned: accept_unsigned)
    assert rx.feed_datagram(replay) == [] and rx.stats.replayed == 1  # an older timestamp


# ---------------------------------------------------------------------------------------------
# Signing timestamps across a restart
# ---------------------------------------------------------------------------------------------
def _signed_pair(tmp_path: Path, capture: socket.socket):
    key = tmp_path / "k"
    if not key.exists():
        write_signing_key(key, KEY)
    rx_p = _params(
        "companion_gcs",
        **{"signing.key_file": str(key), "signing.timestamp_file": "rx.ts", "timing.timesync_rate_hz": 0.0},
    )
    object.__setattr__(rx_p, "_timestamp_source", str(tmp_path / "companion_gcs.toml"))
    tx_p = _params(
        "gcs_client",
        **{
            "signing.key_file": str(key),
            "signing.timestamp_file": str(tmp_path / "tx.ts"),
            "transport.udp_remote": f"127.0.0.1:{capture.getsockname()[1]}",
            "timing.timesync_rate_hz": 0.0,
        },
    )
    return rx_p, tx_p


def _capture_one(capture: socket.socket, kind: int) -> bytes:
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        select.select([capture], [], [], 0.01)
        for d in _drain(capture):
            if any(m.get_msgId() == kind for m in MavlinkCodec(9, 9).feed_datagram(d)):
                return d
    raise AssertionError("nothing captured")


def test_a_signed_command_captured_before_a_restart_is_refused_after_it(tmp_path: Path) -> None:
    capture = _raw()  # the attacker's socket: the sender talks to it, it relays and records
    rx_p, tx_p = _signed_pair(tmp_path, capture)
    assert rx_p.timestamp_path() == tmp_path / "rx.ts"  # relative to the file that set it
    rx, tx = MavlinkLink(rx_p), MavlinkLink(tx_p)
    try:
        tx.send_arm(True)
        arm = _capture_one(capture, dialect.MAVLINK_MSG_ID_COMMAND_LONG)
        capture.sendto(arm, rx.transport.local_address)
        got = _poll_until(rx, lambda g: len(g) >= 1)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG] and got[0].get_signed()
        # written before poll returned the command
        doc = json.loads((tmp_path / "rx.ts").read_text())
        assert any(s[1:3] == [255, 190] for s in doc["streams"])
        assert ((tmp_path / "rx.ts").stat().st_mode & 0o777) == 0o600
        rx.close()

        rx = MavlinkLink(rx_p)  # the restarted companion
        capture.sendto(arm, rx.transport.local_address)
        _wait_readable(rx)
        assert rx.poll() == [] and rx.codec.stats.replayed == 1
        # Without the file the same datagram would have armed it (the control case).
        forgetful = MavlinkLink(vary(rx_p, **{"signing.timestamp_file": str(tmp_path / "none.ts")}))
        capture.sendto(arm, forgetful.transport.local_address)
        assert _ids(_poll_until(forgetful, lambda g: len(g) >= 1)) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG]
        forgetful.close()

        tx.close()
        tx = MavlinkLink(tx_p)  # the restarted ground station: sequence 0 again
        tx.send_arm(True)
        fresh = _capture_one(capture, dialect.MAVLINK_MSG_ID_COMMAND_LONG)
        capture.sendto(fresh, rx.transport.local_address)
        got = _poll_until(rx, lambda g: len(g) >= 1)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG] and got[0].get_signed()
    finally:
        capture.close()
        tx.close()
        rx.close()


def test_a_new_stream_older_than_the_stored_floor_is_refused(tmp_path: Path) -> None:
    """A stream the file does not know (another link id) must be newer than every stored one."""
    capture = _raw()
    rx_p, _ = _signed_pair(tmp_path, capture)
    capture.close()
    rx = MavlinkLink(rx_p)
    try:
        first = MavlinkCodec(255, 190, signing_key=KEY, signing_link_id=4)
        rx.codec.feed_datagram(first.encode(_hb()))
        stamp = first.mav.signing.timestamp
        rx.close()
        rx = MavlinkLink(rx_p)
        other = MavlinkCodec(255, 190, signing_key=KEY, signing_link_id=5)
        other.mav.signing.timestamp = stamp - 100  # older than what the file holds
        buf = _cmd().pack(other.mav)  # (encode would move the timestamp up to now)
        assert rx.codec.feed_datagram(buf) == [] and rx.codec.stats.replayed == 1
    finally:
        rx.close()


def test_timestamps_are_written_periodically_and_write_errors_never_raise(tmp_path: Path) -> None:
    key = tmp_path / "k"
    write_signing_key(key, KEY)
    clock = FakeClock()
    p = _params("companion_gcs", **{"signing.key_file": str(key), "signing.persist_period_s": 1.0})
    assert p.timestamp_path() == tmp_path / "k.timestamps"
    link = MavlinkLink(p, UdpTransport(("127.0.0.1", 0), None), clock_ns=clock)
    try:
        link.poll()
        assert not (tmp_path / "k.timestamps").exists()
        clock.advance(1.01)
        link.send_heartbeat()
        link.poll()
        assert link.signing_persists == 1 and (tmp_path / "k.timestamps").exists()
    finally:
        link.close()
    bad = _params(
        "companion_gcs",
        **{"signing.key_file": str(key), "signing.timestamp_file": str(tmp_path / "no/dir/ts")},
    )
    link = MavlinkLink(bad, UdpTransport(("127.0.0.1", 0), None), clock_ns=clock)
    sender = MavlinkCodec(255, 190, signing_key=KEY)
    raw = _raw()
    try:
        raw.sendto(sender.encode(_cmd()), link.transport.local_address)
        got = _poll_until(link, lambda g: len(g) >= 1)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG]  # delivered all the same
        assert link.stats.signing_persist_errors == 1
    finally:
        raw.close()
        link.close()  # the write at close fails too: counted, not raised
    assert link.signing_persist_errors == 2
    (tmp_path / "k.timestamps").write_text("not json")
    with pytest.raises(ParameterError) as ei:
        MavlinkLink(p, UdpTransport(("127.0.0.1", 0), None))
    assert ei.value.file == str(tmp_path / "k.timestamps") and ei.value.key == "signing.timestamp_file"


# ---------------------------------------------------------------------------------------------
# Pre-filter and random datagrams
# ---------------------------------------------------------------------------------------------
def _fake_header(msg_id: int, plen: int) -> bytes:
    return bytes([0xFD, plen, 0, 0, 7, 255, 190, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])


def test_pre_filter_keeps_every_valid_frame_of_a_datagram_that_holds_junk() -> None:
    rng = np.random.default_rng(5)
    junk = lambda n: rng.integers(0, 256, n, dtype=np.uint8).tobytes()  # noqa: E731

    def frames_and_datagram(key: bytes | None) -> tuple[list[bytes], bytes]:
        tx = MavlinkCodec(255, 190, signing_key=key)
        a = tx.encode(_cmd())
        b = tx.encode(sensor_msg(1, [0, 0, 0], [0, 0, 9.8], [1.0] * 4, [0.0, 0.0]))
        c = MavlinkCodec(255, 191, signing_key=key).encode(_hb())
        d = tx.encode(dialect.MAVLink_statustext_message(6, b"ok", 0, 0))
        datagram = (
            junk(40)
            + _fake_header(dialect.MAVLINK_MSG_ID_STATUSTEXT, 54)  # claims the bytes of a and b
            + b"\xfd\xfd\x01"
            + a
            + junk(13)
            + b
            + c
            + bytes(5)
            + d
            + junk(7)
            + a[:-5]  # a frame cut by the end of the datagram
        )
        return [a, b, c, d], datagram

    for key in (None, KEY):
        frames, datagram = frames_and_datagram(key)
        rx = MavlinkCodec(1, 191, signing_key=key)
        out = rx.feed_datagram(datagram)
        assert [bytes(m.get_msgbuf()) for m in out] == frames
        assert _accounted(rx) and rx.pending_bytes == 0 and rx.stats.datagram_truncated >= 1
        assert rx.stats.internal_errors == 0
    # The same datagram from a real socket through the link: the same frames come out.
    link = _gcs_endpoint()
    raw = _raw()
    try:
        frames, datagram = frames_and_datagram(None)
        raw.sendto(datagram, link.transport.local_address)
        got = _poll_until(link, lambda g: len(g) >= 4)
        assert [bytes(m.get_msgbuf()) for m in got] == frames
    finally:
        raw.close()
        link.close()


def test_junk_cannot_join_another_senders_frame() -> None:
    """A frame split across two datagrams (the first from a junk sender) is never assembled."""
    frame = MavlinkCodec(255, 190).encode(_cmd())
    rx = MavlinkCodec(1, 191)
    assert rx.feed_datagram(frame[:15]) == [] and rx.feed_datagram(frame[15:]) == []
    assert rx.stats.frames_accepted == 0 and _accounted(rx) and rx.pending_bytes == 0


@pytest.mark.parametrize("signing", [False, True])
def test_twenty_thousand_random_datagrams(signing: bool) -> None:
    rng = np.random.default_rng(11 + signing)
    rx = MavlinkCodec(1, 191, signing_key=KEY if signing else None)
    valid = MavlinkCodec(255, 190, signing_key=KEY if signing else None)
    n_valid = 0
    for k in range(20_000):
        d = bytearray(rng.integers(0, 256, int(rng.integers(1, 1500)), dtype=np.uint8).tobytes())
        if k % 10 == 0:  # headers of known ids with random bodies, and a valid frame now and then
            pos = int(rng.integers(0, len(d)))
            d[pos:pos] = _fake_header(int(rng.choice([0, 76, 253, 50001])), int(rng.integers(1, 60)))
        if k % 100 == 0:
            d[0:0] = valid.encode(_hb())
            n_valid += 1
        rx.feed_datagram(bytes(d))
    s = rx.stats
    assert s.internal_errors == 0 and _accounted(rx) and rx.pending_bytes == 0
    assert s.frames_accepted == n_valid and s.datagrams_in == 20_000


def test_random_datagrams_over_udp_leave_the_link_working() -> None:
    link = _gcs_endpoint()
    gcs = _gcs_client(link)
    junk = _raw()
    rng = np.random.default_rng(2)
    try:
        for k in range(2000):
            junk.sendto(
                rng.integers(0, 256, int(rng.integers(64, 1400)), dtype=np.uint8).tobytes(),
                link.transport.local_address,
            )
            if k % 50 == 0:
                link.poll()
        time.sleep(0.01)
        link.poll()
        assert _accounted(link.codec) and link.codec.stats.frames_accepted == 0
        gcs.send_command_long(dialect.MAV_CMD_NAV_LAND)
        got = _poll_until(link, lambda g: len(g) >= 1)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_COMMAND_LONG]
        assert link.reply_peer == gcs.transport.local_address
    finally:
        junk.close()
        gcs.close()
        link.close()


def _mavlink1_heartbeat(system: int, component: int) -> bytes:
    """A MAVLink 1 HEARTBEAT as pymavlink's mavutil sends it before it hears MAVLink 2."""
    from pymavlink.dialects.v10 import common as v10

    mav = v10.MAVLink(None, srcSystem=system, srcComponent=component)
    return v10.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)


def test_a_mavlink1_heartbeat_of_an_allowed_ground_station_teaches_the_reply_peer() -> None:
    """MAVProxy and mavutil start in MAVLink 1 and switch once they hear MAVLink 2: their
    heartbeat is enough to be answered (and is still dropped); a foreign one is not."""
    link = _gcs_endpoint(**{"timing.heartbeat_rate_hz": 50.0})
    dest = link.transport.local_address
    foreign, gcs = _raw(), _raw()
    try:
        foreign.sendto(_mavlink1_heartbeat(42, 190), dest)
        _wait_readable(link)
        assert link.poll() == [] and link.reply_peer is None
        gcs.sendto(_mavlink1_heartbeat(255, 190), dest)
        _poll_until(link, lambda g: link.reply_peer is not None)
        assert link.reply_peer == gcs.getsockname()
        time.sleep(0.05)
        link.poll()
        frames = _drain(gcs)
        assert _heartbeats_from(frames, 1) >= 1  # the companion's MAVLink 2 heartbeat comes back
        assert _drain(foreign) == []
    finally:
        foreign.close()
        gcs.close()
        link.close()
