"""The MAVLink link: parameters and key files, signing, sequence checks, resynchronisation,
heartbeats and link loss, TIMESYNC, UDP and serial (pty) transports."""

from __future__ import annotations

import os
import select
import time
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, vary
from dsam_companion.config.link import LinkParams, load_link, load_signing_key, write_signing_key
from dsam_companion.io.mavlink import (
    LinkState,
    MavlinkCodec,
    MavlinkLink,
    NonFiniteCommandError,
    SampleTimeUnwrapper,
    SerialTransport,
    TimesyncEstimator,
    UdpTransport,
    decode_joint_cmd,
    decode_rotor_cmd,
    decode_sensor,
    dialect,
    open_transport,
    rotor_speed_cmd,
)

KEY = bytes(range(100, 132))


class FakeClock:
    def __init__(self, t_ns: int = 1_000_000_000) -> None:
        self.t_ns = t_ns

    def __call__(self) -> int:
        return self.t_ns

    def advance(self, dt_s: float) -> None:
        self.t_ns += int(dt_s * 1e9)


def _params(name: str, **over: object) -> LinkParams:
    p = load_link(name)
    return vary(p, **over) if over else p


def _pair(fc_over: dict | None = None, co_over: dict | None = None, fc_clock=None, co_clock=None):
    """SITL flight controller and companion links on 127.0.0.1 with ephemeral ports."""
    fc_p = _params("sitl_udp", **(fc_over or {}))
    co_p = _params("companion_udp", **(co_over or {}))
    fc_t = UdpTransport(("127.0.0.1", 0), None)
    co_t = UdpTransport(("127.0.0.1", 0), fc_t.local_address)
    fc_t.remote = co_t.local_address
    fc = MavlinkLink(fc_p, fc_t, clock_ns=fc_clock or time.monotonic_ns)
    co = MavlinkLink(co_p, co_t, clock_ns=co_clock or time.monotonic_ns)
    return fc, co


def _pump(links, until, timeout_s: float = 2.0) -> list:
    """Poll the links (waiting on their sockets) until ``until(received)`` or timeout."""
    got = {id(lk): [] for lk in links}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        select.select([lk.transport.fileno() for lk in links], [], [], 0.002)
        for lk in links:
            got[id(lk)] += lk.poll()
        if until([got[id(lk)] for lk in links]):
            break
    return [got[id(lk)] for lk in links]


def _ids(msgs) -> list[int]:
    return [m.get_msgId() for m in msgs]


# ---------------------------------------------------------------------------------------------
# Parameters and key files
# ---------------------------------------------------------------------------------------------
def test_link_parameter_files_load_and_pair_up() -> None:
    fc, co = load_link("sitl_udp"), load_link("companion_udp")
    assert (co.peer.system_id, co.peer.component_id) == (fc.identity.system_id, fc.identity.component_id)
    assert (fc.peer.system_id, fc.peer.component_id) == (co.identity.system_id, co.identity.component_id)
    assert (
        co.transport.udp_remote == fc.transport.udp_local
        and fc.transport.udp_remote == co.transport.udp_local
    )
    serial = load_link("companion_serial")
    assert serial.transport.kind == "serial" and serial.transport.serial_baud == 921600
    assert (
        serial.signing_enabled
        and serial.key_path() == Path("/etc/dsam-companion/mavlink_signing.key")
        and serial.timestamp_path() == Path("/var/lib/dsam-companion/mavlink_signing.timestamps")
    )


@pytest.mark.parametrize(
    ("over", "key", "rule"),
    [
        ({"transport.udp_local": "localhost"}, "transport.udp_local", "host:port"),
        ({"identity.mav_type": "QUADROTOR"}, "identity.mav_type", "MAV_TYPE enum name"),
        (
            {"signing.accept_unsigned": ("HEARTBEAT", "COMMAND_LONG")},
            "signing.accept_unsigned",
            "commands never",
        ),
        ({"timesync.best_of": 64}, "timesync.best_of", "<= window"),
        ({"transport.serial_baud": 921601}, "transport.serial_baud", "one of"),
    ],
)
def test_bad_link_parameters_name_key_and_rule(over: dict, key: str, rule: str) -> None:
    with pytest.raises(ParameterError) as ei:
        vary(load_link("companion_udp"), **over)
    assert ei.value.key == key and rule in ei.value.rule


def test_signing_key_file_rules(tmp_path: Path) -> None:
    hex_file = tmp_path / "k.hex"
    assert write_signing_key(hex_file, KEY) == KEY
    assert (hex_file.stat().st_mode & 0o777) == 0o600
    assert load_signing_key(hex_file) == KEY
    raw = tmp_path / "k.raw"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_signing_key(raw) == KEY
    for mode in (0o640, 0o604, 0o660):
        raw.chmod(mode)
        with pytest.raises(ParameterError) as ei:
            load_signing_key(raw)
        assert (
            ei.value.file == str(raw) and "group or others" in ei.value.rule and "chmod 600" in ei.value.rule
        )
    short = tmp_path / "short"
    short.write_bytes(KEY[:31])
    short.chmod(0o600)
    with pytest.raises(ParameterError, match="exactly 32 raw bytes or 64 hex"):
        load_signing_key(short)
    with pytest.raises(ParameterError, match="not found"):
        load_signing_key(tmp_path / "missing")


def test_link_refuses_to_start_with_a_group_readable_key(tmp_path: Path) -> None:
    key = tmp_path / "mavlink.key"
    write_signing_key(key, KEY)
    key.chmod(0o644)
    p = _params("companion_udp", **{"signing.key_file": str(key), "transport.udp_local": "127.0.0.1:0"})
    with pytest.raises(ParameterError) as ei:
        MavlinkLink(p)
    assert ei.value.file == str(key) and "chmod 600" in str(ei.value)


# ---------------------------------------------------------------------------------------------
# Signing
# ---------------------------------------------------------------------------------------------
def _signed_codecs(accept_unsigned=("HEARTBEAT", "RADIO_STATUS")):
    tx = MavlinkCodec(1, 191, signing_key=KEY, signing_link_id=3)
    rx = MavlinkCodec(1, 1, signing_key=KEY, accept_unsigned=accept_unsigned)
    return tx, rx


def test_signed_command_accepted_unsigned_command_refused_replay_refused() -> None:
    tx, rx = _signed_codecs()
    signed = tx.encode(rotor_speed_cmd(1, 1, 100, [500, 510, 520, 530]))
    assert signed[2] & dialect.MAVLINK_IFLAG_SIGNED and len(signed) == 10 + 14 + 2 + 13
    (m,) = rx.feed(signed)
    assert m.get_signed() and np.allclose(decode_rotor_cmd(m).rotor_speed_rad_s, [500, 510, 520, 530])

    unsigned = MavlinkCodec(1, 191).encode(rotor_speed_cmd(1, 1, 102, [0, 0, 0, 0]))
    assert rx.feed(unsigned) == [] and rx.stats.unsigned_rejected == 1

    assert rx.feed(signed) == [] and rx.stats.replayed == 1  # the very same frame again

    later = tx.encode(rotor_speed_cmd(1, 1, 104, [1, 2, 3, 4]))
    assert len(rx.feed(later)) == 1
    assert rx.stats.frames_accepted == 2 and rx.stats.bad_signature == 0


def test_unsigned_heartbeat_passes_but_is_marked_unsigned() -> None:
    _, rx = _signed_codecs()
    hb = MavlinkCodec(255, 190).encode(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    (m,) = rx.feed(hb)
    assert not m.get_signed() and rx.stats.unsigned_accepted == 1
    _, strict = _signed_codecs(accept_unsigned=())
    assert strict.feed(hb) == [] and strict.stats.unsigned_rejected == 1


def test_wrong_key_and_forged_future_timestamp_do_not_lock_out_the_genuine_stream() -> None:
    tx, rx = _signed_codecs()
    forger = MavlinkCodec(1, 191, signing_key=bytes(32), signing_link_id=3)  # same stream, wrong key
    forger.mav.signing.timestamp += 10**12  # far in the future
    forged = forger.encode(rotor_speed_cmd(1, 1, 1, [6000, 6000, 6000, 6000]))
    # (zeros after it let the parser finish rescanning the forged frame's bytes)
    assert rx.feed(forged + bytes(300)) == [] and rx.stats.bad_signature == 1
    assert rx.mav.signing.stream_timestamps == {}  # nothing learnt from a frame that failed
    # pymavlink's own check would now hold the forged timestamp for this stream and refuse this:
    assert len(rx.feed(tx.encode(rotor_speed_cmd(1, 1, 2, [100, 100, 100, 100])))) == 1


def test_new_stream_more_than_a_minute_old_is_refused() -> None:
    tx, rx = _signed_codecs()
    tx.mav.signing.timestamp -= 2 * 60 * 100_000  # 2 minutes ago (10 us units)
    frame = tx.mav.signing.timestamp
    msg = rotor_speed_cmd(1, 1, 1, [1, 1, 1, 1])
    buf = msg.pack(tx.mav)  # bypass encode(), which would move the timestamp up to now
    assert tx.mav.signing.timestamp == frame + 1
    assert rx.feed(buf) == [] and rx.stats.stale_stream == 1


# ---------------------------------------------------------------------------------------------
# Codec policy
# ---------------------------------------------------------------------------------------------
def _hb() -> dialect.MAVLink_message:
    return dialect.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)


def test_sequence_duplicates_late_frames_and_gaps() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191, reorder_window=16)
    frames = [tx.encode(_hb()) for _ in range(40)]
    assert len(rx.feed(frames[0] + frames[1] + frames[1])) == 2 and rx.stats.duplicate == 1
    assert len(rx.feed(frames[5])) == 1 and (rx.stats.seq_gaps, rx.stats.frames_lost) == (1, 3)
    assert rx.feed(frames[3]) == [] and rx.stats.late == 1  # arrived after a newer one
    assert len(rx.feed(frames[30])) == 1  # far ahead: accepted, gap counted
    assert rx.stats.frames_lost == 3 + 24
    # A sender that restarted far behind (more than the window): taken as a jump, accepted.
    restarted = MavlinkCodec(1, 1)
    assert len(rx.feed(restarted.encode(_hb()))) == 1
    # Different senders have their own sequences.
    other = MavlinkCodec(2, 1)
    assert len(rx.feed(other.encode(_hb()))) == 1 and rx.stats.duplicate == 1


def test_truncated_frame_does_not_swallow_the_next_one() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191)
    a = tx.encode(dialect.MAVLink_statustext_message(6, b"x" * 50, 0, 0))
    b = tx.encode(_hb())
    out = rx.feed(a[:20] + b)  # pymavlink alone would take b's bytes as the rest of a
    assert [bytes(m.get_msgbuf()) for m in out] == [b]  # at once, not after more bytes arrive
    assert rx.stats.truncated == 1
    s = rx.stats
    assert s.bytes_in == s.bytes_accepted + s.bytes_dropped + rx.pending_bytes


def test_mavlink1_and_unknown_ids_are_dropped_and_counted() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(1, 191)
    v1 = _hb().pack(tx.mav, force_mavlink1=True)
    assert rx.feed(v1) == [] and rx.stats.mavlink1 == 1
    f = bytearray(tx.encode(_hb()))
    f[7:10] = bytes([0x34, 0x12, 0x77])  # an id no dialect of ours knows, CRC made consistent
    crc = dialect.x25crc(bytes(f[1:-2]))
    crc.accumulate(bytes([77]))
    f[-2:] = crc.crc.to_bytes(2, "little")
    assert rx.feed(bytes(f)) == [] and rx.stats.unknown_id == 1
    assert rx.stats.bytes_in == rx.stats.bytes_accepted + rx.stats.bytes_dropped + rx.pending_bytes


def test_non_finite_commands_are_refused_before_anything_is_sent() -> None:
    fc, co = _pair()
    try:
        sent = co.codec.frames_sent
        for bad in ([np.nan, 0, 0, 0], [0, np.inf, 0, 0]):
            with pytest.raises(NonFiniteCommandError):
                co.send_rotor_speeds(bad, 0)
        with pytest.raises(NonFiniteCommandError):
            co.send_joint_positions([0.0, np.nan], 0)
        with pytest.raises(NonFiniteCommandError):
            co.send_command_long(dialect.MAV_CMD_COMPONENT_ARM_DISARM, [np.nan])
        assert co.codec.frames_sent == sent
        with pytest.raises(ValueError, match="4 elements"):
            co.send_rotor_speeds([1.0, 2.0], 0)
    finally:
        fc.close()
        co.close()


def test_sample_time_unwrapper() -> None:
    u = SampleTimeUnwrapper()
    w = 2**32
    ts = [w - 3000, w - 1000, 1000, 500, 3000, w // 2, w - 10, 20]  # wraps twice; 500 is late
    expected = [w - 3000, w - 1000, w + 1000, w + 500, w + 3000, w + w // 2, 2 * w - 10, 2 * w + 20]
    assert [u.unwrap(t) for t in ts] == expected


# ---------------------------------------------------------------------------------------------
# The link over UDP on loopback
# ---------------------------------------------------------------------------------------------
def test_sensor_and_commands_cross_the_link_with_heartbeats() -> None:
    fc, co = _pair()
    try:
        for k in range(5):
            fc.send_sensor(
                1000 * k, [0.1, 0.2, -0.3], [0.0, 0.0, 9.81], [1000.0, 1000.1, 999.9, 1000.0], [0.2, -0.1], 1
            )
        co_got, fc_got = [], []

        def enough(r):
            return _ids(r[1]).count(
                dialect.MAVLINK_MSG_ID_DSAM_SENSOR
            ) == 5 and dialect.MAVLINK_MSG_ID_HEARTBEAT in _ids(r[0])

        fc_got, co_got = _pump([fc, co], enough)
        sensors = [decode_sensor(m) for m in co_got if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR]
        assert [s.sample_time_us for s in sensors] == [0, 1000, 2000, 3000, 4000]
        assert np.allclose(sensors[0].rotor_speed_rad_s, [1000.0, 1000.1, 999.9, 1000.0])
        hb = next(m for m in co_got if m.get_msgId() == dialect.MAVLINK_MSG_ID_HEARTBEAT)
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (1, 1, dialect.MAV_TYPE_QUADROTOR)
        co.send_rotor_speeds([800.0, 801.0, 802.0, 803.0], 4000)
        co.send_joint_positions([0.3, -0.4], 4000)
        co.send_arm(True)
        co.send_statustext("companion: " + "long status text " * 5)

        def got_cmds(r):
            return (
                dialect.MAVLINK_MSG_ID_STATUSTEXT in _ids(r[0])
                and _ids(r[0]).count(dialect.MAVLINK_MSG_ID_STATUSTEXT) >= 2
            )

        fc_got, _ = _pump([fc, co], got_cmds)
        by_id = {}
        for m in fc_got:
            by_id.setdefault(m.get_msgId(), []).append(m)
        rc = decode_rotor_cmd(by_id[dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD][0])
        assert rc.sample_time_us == 4000 and np.allclose(rc.rotor_speed_rad_s, [800, 801, 802, 803])
        assert (rc.target_system, rc.target_component) == (1, 1)
        jc = decode_joint_cmd(by_id[dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD][0])
        assert np.allclose(jc.joint_pos_rad, [0.3, -0.4])
        cmd = by_id[dialect.MAVLINK_MSG_ID_COMMAND_LONG][0]
        assert (cmd.command, cmd.param1) == (dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        texts = by_id[dialect.MAVLINK_MSG_ID_STATUSTEXT]
        assert len({t.id for t in texts}) == 1 and [t.chunk_seq for t in texts] == list(range(len(texts)))
        assert b"".join(t.text.encode() if isinstance(t.text, str) else t.text for t in texts).decode() == (
            "companion: " + "long status text " * 5
        )
        assert fc.state is LinkState.ALIVE and co.state is LinkState.ALIVE
        for lk in (fc, co):
            assert lk.stats.parser["frames_dropped"] == 0
    finally:
        fc.close()
        co.close()


def test_link_loss_is_detected_and_recovery_counted() -> None:
    fc_clock, co_clock = FakeClock(), FakeClock()
    fc, co = _pair(fc_clock=fc_clock, co_clock=co_clock, co_over={"timing.frame_timeout_s": 0.1})
    try:
        assert co.state is LinkState.WAITING
        fc.send_sensor(0, [0, 0, 0], [0, 0, 9.81], [0, 0, 0, 0], [0, 0])
        _pump([co], lambda r: len(r[0]) > 0)
        assert co.state is LinkState.ALIVE
        co_clock.advance(0.09)
        co.poll()
        assert co.state is LinkState.ALIVE
        co_clock.advance(0.02)  # 0.11 s of silence > 0.1 s
        co.poll()
        assert co.state is LinkState.LOST and co.link_lost_events == 1
        fc.send_sensor(2000, [0, 0, 0], [0, 0, 9.81], [0, 0, 0, 0], [0, 0])
        _pump([co], lambda r: any(m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR for m in r[0]))
        assert co.state is LinkState.ALIVE and co.link_lost_events == 1
        # Frames keep coming but no HEARTBEAT for heartbeat_timeout_s: lost as well.
        for k in range(40):
            co_clock.advance(0.08)
            fc.send_sensor(3000 + k, [0, 0, 0], [0, 0, 9.81], [0, 0, 0, 0], [0, 0])
            _pump([co], lambda r: len(r[0]) > 0)
        assert co.state is LinkState.LOST and co.link_lost_events == 2
    finally:
        fc.close()
        co.close()


def test_with_signing_unsigned_frames_do_not_keep_the_link_alive(tmp_path: Path) -> None:
    key = tmp_path / "k"
    write_signing_key(key, KEY)
    co_clock = FakeClock()
    signed = {"signing.key_file": str(key)}
    fc, co = _pair(fc_over=signed, co_over=signed, co_clock=co_clock)
    co.close()  # a companion that learns its peer, so the intruder's datagrams are parsed
    co_t = UdpTransport(("127.0.0.1", 0), None)
    fc.transport.remote = co_t.local_address
    co = MavlinkLink(_params("companion_udp", **signed), co_t, clock_ns=co_clock)
    intruder = UdpTransport(("127.0.0.1", 0), co.transport.local_address)
    try:
        unsigned_fc = MavlinkCodec(1, 1)  # claims to be the flight controller
        intruder.write(unsigned_fc.encode(dialect.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)))
        intruder.write(unsigned_fc.encode(rotor_speed_cmd(1, 191, 0, [1, 1, 1, 1])))
        got = _pump([co], lambda r: co.codec.stats.unsigned_rejected >= 1)[0]
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_HEARTBEAT] and not got[0].get_signed()
        assert co.state is LinkState.WAITING and co.reply_peer is None  # unsigned: nobody learnt
        fc.send_sensor(0, [0, 0, 0], [0, 0, 9.81], [0, 0, 0, 0], [0, 0])
        got = _pump([co], lambda r: dialect.MAVLINK_MSG_ID_DSAM_SENSOR in _ids(r[0]))[0]
        assert all(m.get_signed() for m in got) and co.state is LinkState.ALIVE
        assert co.reply_peer == fc.transport.local_address
    finally:
        intruder.close()
        fc.close()
        co.close()


def test_timesync_converges_to_a_known_clock_offset() -> None:
    for offset_ns in (3_700_000_000_123, -42_000_000):
        fc, co = _pair(
            fc_over={"timing.timesync_rate_hz": 0.0},
            co_over={"timing.timesync_rate_hz": 50.0},
            fc_clock=lambda o=offset_ns: time.monotonic_ns() + o,
        )
        try:
            _pump([fc, co], lambda r, co=co: co.timesync.n_samples >= 16, timeout_s=5.0)
            ts = co.timesync
            assert ts.converged and ts.n_samples >= 16
            err = ts.offset_ns - offset_ns
            # The error of every sample is bounded by half its round trip; the estimate is the
            # median of the best ones, so it obeys the bound of the worst sample it used.
            assert abs(err) <= ts.error_bound_ns + 1000, (err, ts.error_bound_ns)
            assert abs(err) < 5_000_000  # (loopback round trips are ~0.1 ms; this allows a loaded machine)
            t_peer = time.monotonic_ns() + offset_ns
            assert abs(co.peer_time_to_local_ns(t_peer) - time.monotonic_ns()) < 6_000_000
            assert fc.timesync_requests_answered >= 16 and fc.timesync.n_samples == 0
        finally:
            fc.close()
            co.close()


def test_timesync_estimator_filters_queueing_delays() -> None:
    rng = np.random.default_rng(1)
    est = TimesyncEstimator(window=32, best_of=8, max_rtt_ns=20_000_000, min_samples=5)
    true_offset = 5_000_000_000
    t = 0
    for _ in range(64):
        t += 100_000_000
        up = 200_000 + int(rng.exponential(2_000_000))  # queueing makes delays long and uneven
        down = 200_000 + int(rng.exponential(2_000_000))
        est.add(t, t + up + true_offset, t + up + down)
    est.add(0, 0, 50_000_000)  # a 50 ms round trip: rejected
    assert est.rejected == 1 and est.converged
    assert abs(est.offset_ns - true_offset) <= est.error_bound_ns
    assert est.error_bound_ns < 1_500_000  # the best of 32 are much faster than the mean of 2.2 ms


def test_open_transport_from_parameters() -> None:
    t = open_transport(
        _params("sitl_udp", **{"transport.udp_local": "127.0.0.1:0", "transport.udp_remote": ""})
    )
    try:
        assert isinstance(t, UdpTransport) and t.local_address[0] == "127.0.0.1" and t.remote is None
        assert t.write(b"x") is False and t.tx_no_peer == 1  # nobody to answer yet
    finally:
        t.close()


def test_serial_transport_on_a_pty() -> None:
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    try:
        name = os.ttyname(slave)
        p = _params("companion_serial", **{"transport.serial_device": name, "signing.key_file": ""})
        link = MavlinkLink(p, clock_ns=FakeClock())
        assert isinstance(link.transport, SerialTransport)
        fc = MavlinkCodec(1, 1)
        os.write(master, fc.encode(dialect.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3)))
        got = []
        for _ in range(100):
            got += link.poll()
            if got:
                break
            time.sleep(0.005)
        assert _ids(got) == [dialect.MAVLINK_MSG_ID_HEARTBEAT] and link.state is LinkState.ALIVE
        link.send_rotor_speeds([300.0, 301.0, 302.0, 303.0], 77)
        data = b""
        for _ in range(100):
            r, _, _ = select.select([master], [], [], 0.01)
            if r:
                data += os.read(master, 4096)
            msgs = fc.feed(data) if data else []
            data = b""
            cmds = [m for m in msgs if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD]
            if cmds:
                break
        assert np.allclose(decode_rotor_cmd(cmds[0]).rotor_speed_rad_s, [300, 301, 302, 303])
        link.close()
    finally:
        os.close(master)
        os.close(slave)


# ---------------------------------------------------------------------------------------------
# What the control loop relies on: arrival time, one datagram per tick, housekeeping held back
# ---------------------------------------------------------------------------------------------
def _arrival_time_case() -> tuple[bool, str]:
    rx = UdpTransport(("127.0.0.1", 0), None)
    tx = UdpTransport(("127.0.0.1", 0), rx.local_address)
    try:
        assert rx.rx_time_monotonic_s is None and rx.read() == b""
        assert rx.kernel_rx_timestamps  # Linux: the kernel's SO_TIMESTAMPNS
        t_send = time.monotonic()
        tx.write(b"first")
        t_sent = time.monotonic()  # (the test may be preempted anywhere: bracket the write)
        tx.write(b"second")
        time.sleep(0.05)  # the receiver is busy elsewhere
        t_read = time.monotonic()
        assert rx.read() == b"firstsecond"
        assert t_read - t_sent >= 0.045
        t_rx = rx.rx_time_monotonic_s
        # the first datagram's arrival, not the read (>= 50 ms later)
        return (
            t_send - 1e-3 <= t_rx <= t_sent + 1e-3,
            f"arrival {t_rx:.6f}, sent in [{t_send:.6f}, {t_sent:.6f}]",
        )
    finally:
        rx.close()
        tx.close()


def test_udp_arrival_time_counts_the_time_a_datagram_waited_in_the_socket() -> None:
    """Three tries: on a loaded VM the kernel's stamp has been seen late once in a full test run
    (the stamp at the read, i.e. as if no time was spent queued); a transport that ignored the
    stamp fails all three."""
    results = [_arrival_time_case() for _ in range(3)]
    assert any(ok for ok, _ in results), [why for _, why in results]


class _CountingTransport:
    """Wraps a transport and records every write (one entry per system call)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.writes: list[bytes] = []

    def write(self, data: bytes) -> bool:
        self.writes.append(bytes(data))
        return self.inner.write(data)

    def read(self) -> bytes:
        return self.inner.read()

    def fileno(self) -> int:
        return self.inner.fileno()

    def close(self) -> None:
        self.inner.close()


class _Tlog:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write_frame(self, frame: bytes, t_unix_us: int | None = None) -> None:
        self.frames.append(bytes(frame))


def test_batched_commands_leave_in_one_write_and_arrive_in_order() -> None:
    fc, co = _pair()
    try:
        counting = _CountingTransport(co.transport)
        co.transport = counting
        co.tlog = tlog = _Tlog()
        with co.batched():
            a = co.send_rotor_speeds([800.0, 801.0, 802.0, 803.0], 4000)
            b = co.send_joint_positions([0.3, -0.4], 4000)
            with co.batched():  # nested blocks write once, at the outer end
                c = co.send_arm(True)
            assert counting.writes == [] and tlog.frames == []
        assert counting.writes == [a + b + c] and tlog.frames == [a, b, c]
        with pytest.raises(NonFiniteCommandError), co.batched():  # queued frames still go out
            d = co.send_joint_positions([0.1, 0.2], 4002)
            co.send_rotor_speeds([800.0, np.nan, 800.0, 800.0], 4002)
        assert counting.writes[-1] == d
        fc_got, _ = _pump([fc, co], lambda r: len(r[0]) >= 4)
        ids = [m.get_msgId() for m in fc_got if m.get_msgId() != dialect.MAVLINK_MSG_ID_HEARTBEAT]
        assert ids == [
            dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD,
            dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD,
            dialect.MAVLINK_MSG_ID_COMMAND_LONG,
            dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD,
        ]
        assert fc.stats.parser["frames_dropped"] == 0
    finally:
        fc.close()
        co.close()


def test_poll_without_service_holds_heartbeat_and_timesync_until_service() -> None:
    fc_clock, co_clock = FakeClock(), FakeClock()
    fc, co = _pair(co_over={"timing.timesync_rate_hz": 0.0}, fc_clock=fc_clock, co_clock=co_clock)
    try:
        counting = _CountingTransport(co.transport)
        co.transport = counting
        fc.poll()  # the FC sends its heartbeat and a TIMESYNC request
        time.sleep(0.02)
        got = co.poll(service=False)
        assert dialect.MAVLINK_MSG_ID_HEARTBEAT in _ids(got)
        assert counting.writes == []  # no heartbeat, no TIMESYNC answer yet
        assert co.timesync_requests_answered == 1
        co.service()
        sent = MavlinkCodec(99, 1).feed(b"".join(counting.writes))
        assert sorted(_ids(sent)) == sorted(
            [dialect.MAVLINK_MSG_ID_HEARTBEAT, dialect.MAVLINK_MSG_ID_TIMESYNC]
        )
        n = len(counting.writes)
        co.service()  # nothing due, nothing held
        assert len(counting.writes) == n
    finally:
        fc.close()
        co.close()
