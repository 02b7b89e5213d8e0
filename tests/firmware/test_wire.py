"""The wire between the C flight-controller side (fc_host on UDP) and our Python link's codec:
10^5 frames each way, every one decoded with its exact values, 0 decode errors; the same
signed (MAVLink 2 signing of mavgen's C code against pymavlink's)."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

from dsam_companion.io.dialect.generated import dsam
from dsam_companion.io.mavlink import MavlinkCodec

N = 100_000
BATCH = 200
T0_US = (1 << 32) - 2000 * (N // 2)  # the FC's sample clock wraps halfway through the stream
KEY = bytes(range(1, 33))
F32 = np.float32


def _free_udp_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class Host:
    """fc_host on two loopback ports, and our socket facing it."""

    def __init__(self, binary, *args: str, signed: bool = False):
        fc_port, our_port = _free_udp_ports(2)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", our_port))
        self.sock.settimeout(5.0)
        self.fc_addr = ("127.0.0.1", fc_port)
        cmd = [str(binary), "--local", f"127.0.0.1:{fc_port}", "--remote", f"127.0.0.1:{our_port}", *args]
        if signed:
            cmd += ["--key-hex", KEY.hex()]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert json.loads(self.proc.stdout.readline()) == {"ready": True}, self.proc.stderr.read()
        self.codec = MavlinkCodec(1, 191, signing_key=KEY if signed else None)

    def send(self, msg) -> None:
        self.sock.sendto(self.codec.encode(msg), self.fc_addr)

    def recv(self) -> list:
        data = self.sock.recv(4096)
        return self.codec.feed_datagram(data)

    def finish(self, timeout: float = 30.0) -> dict:
        out, err = self.proc.communicate(timeout=timeout)
        self.sock.close()
        assert self.proc.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])


def _trigger():
    return dsam.MAVLink_heartbeat_message(
        dsam.MAV_TYPE_ONBOARD_CONTROLLER, dsam.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


def expected_sensor(k: int) -> tuple:
    """The pattern of fc_host's sensor_pattern, as the core encodes it (clip, 0.1 rad/s, flags)."""
    flags = 0
    gyro = [F32(((k * 7 + i * 3) % 2001) - 1000) * F32(0.01) for i in range(3)]
    acc = [F32(((k * 13 + i * 5) % 3001) - 1500) * F32(0.01) for i in range(3)]
    if k % 97 == 0:
        gyro[0] = F32(34.906585)
        flags |= dsam.DSAM_SENSOR_FLAGS_GYRO_SATURATED
    if k % 7 == 3:
        w = [65535] * 4
        flags |= dsam.DSAM_SENSOR_FLAGS_ROTOR_STALE
    else:
        w = [0 if k % 5 == 0 else (k * 31 + i * 17) % 65535 for i in range(4)]
    if k % 11 == 4:
        eta = [F32(0.0), F32(0.0)]
        flags |= dsam.DSAM_SENSOR_FLAGS_JOINT_STALE
    else:
        eta = [F32(((k * 19 + j * 7) % 6283) - 3141) * F32(0.001) for j in range(2)]
    return (T0_US + 2000 * k) % (1 << 32), gyro, acc, w, eta, flags


def _stream(fw_bin, n: int, signed: bool) -> tuple[dict, dict, float]:
    h = Host(fw_bin["fc_host"], "--stream", str(n), "--batch", str(BATCH), "--t0-us", str(T0_US),
             "--duration-s", "120", signed=signed)  # fmt: skip
    got = 0
    mismatches = []
    t0 = time.perf_counter()
    while got < n:
        h.send(_trigger())  # releases the next batch
        want = min(got + BATCH, n)
        while got < want:
            for m in h.recv():
                if m.get_msgId() != dsam.MAVLINK_MSG_ID_DSAM_SENSOR:
                    continue
                assert m.get_signed() == signed
                st, g, a, w, eta, flags = expected_sensor(got)
                ok = (
                    m.sample_time_us == st
                    and [F32(x) for x in m.gyro_body_rad_s] == g
                    and [F32(x) for x in m.specific_force_body_m_s2] == a
                    and list(m.rotor_speed_decirad_s) == w
                    and [F32(x) for x in m.joint_angle_rad] == eta
                    and m.status_flags == flags
                )
                if not ok and len(mismatches) < 5:
                    mismatches.append((got, m.to_dict()))
                got += 1
    elapsed = time.perf_counter() - t0
    stats = h.codec.stats.as_dict()
    summary = h.finish()
    assert mismatches == [], mismatches
    return stats, summary, elapsed


def _fnv(h: int, data: bytes) -> int:
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def command(k: int):
    st = (T0_US + 2000 * k) % (1 << 32)
    if k % 2 == 0:
        w = [0, 0, 0, 0] if k % 6 == 0 else [(k * 37 + i * 11) % 65536 for i in range(4)]
        m = dsam.MAVLink_dsam_rotor_speed_cmd_message(1, 1, st, w)
        key = struct.pack("<II4I", m.id, st, *w)
    else:
        e = [float(F32((k * 0.000731) % 6.5 - 3.2)), float(F32(-((k * 0.00191) % 3.0)))]
        if k % 1001 == 1:
            e[0] = float("nan")  # a foreign sender's floats can carry NaN: decoded, then dropped
        m = dsam.MAVLink_dsam_joint_position_cmd_message(1, 1, st, e)
        key = struct.pack("<II", m.id, st) + struct.pack("<2f", *e)
    return m, key


def _sink(fw_bin, n: int, signed: bool) -> tuple[dict, int, float]:
    h = Host(fw_bin["fc_host"], "--sink", str(n), "--batch", str(BATCH), "--duration-s", "120", signed=signed)
    hsh = 14695981039346656037
    t0 = time.perf_counter()
    for k in range(n):
        m, key = command(k)
        hsh = _fnv(hsh, key)
        h.send(m)
        if (k + 1) % BATCH == 0:  # wait for the FC's heartbeat that acknowledges the batch
            while not any(x.get_msgId() == dsam.MAVLINK_MSG_ID_HEARTBEAT for x in h.recv()):
                pass
    elapsed = time.perf_counter() - t0
    return h.finish(), hsh, elapsed


@pytest.mark.parametrize("signed,n", [(False, N), (True, 5000)])
def test_every_c_sensor_frame_decodes_in_python_with_its_values(fw_bin, signed, n):
    stats, summary, elapsed = _stream(fw_bin, n, signed)
    assert summary["streamed"] == n and summary["udp_send_errors"] == 0
    assert stats["frames_accepted"] == n and stats["frames_dropped"] == 0 and stats["internal_errors"] == 0
    assert stats["bytes_dropped"] == 0 and stats["seq_gaps"] == 0
    assert summary["bad_crc"] == 0 and summary["bad_signature"] == 0
    print(f"C->Python: {n} frames in {elapsed:.2f} s, 0 decode errors ({json.dumps(stats)})")


@pytest.mark.parametrize("signed,n", [(False, N), (True, 5000)])
def test_every_python_command_decodes_in_c_with_its_values(fw_bin, signed, n):
    summary, hsh, elapsed = _sink(fw_bin, n, signed)
    assert summary["rotor_cmds"] + summary["joint_cmds"] == n
    assert summary["rotor_cmds"] == (n + 1) // 2
    assert summary["frames_ok"] == n and summary["bad_crc"] == 0 and summary["bad_signature"] == 0
    assert summary["mavlink1_ignored"] == 0
    assert summary["hash"] == f"{hsh:016x}", "decoded command fields differ from what was sent"
    print(f"Python->C: {n} frames in {elapsed:.2f} s, 0 decode errors ({json.dumps(summary)})")


def test_unsigned_commands_do_not_reach_a_signing_fc(fw_bin):
    h = Host(fw_bin["fc_host"], "--sink", "10", "--duration-s", "1", signed=True)
    h.codec = MavlinkCodec(1, 191)  # no key
    for k in range(10):
        h.send(command(k)[0])
    summary = h.finish()
    assert summary["rotor_cmds"] + summary["joint_cmds"] == 0 and summary["bad_signature"] == 10
