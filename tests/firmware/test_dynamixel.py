"""The joints' last hop in C (firmware/src/dxl.c) against the Dynamixel SDK (Protocol 2.0):
the SDK writes its SYNC_WRITE / SYNC_READ instruction packets to a pseudo-terminal, and the C
encoder's bytes must be the same, byte stuffing and CRC-16 included; status packets built by C
(the servos' answers) are read back by the SDK's GroupSyncRead and by C's own parser."""

from __future__ import annotations

import os
import random
import select
import subprocess

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

GOAL, PRESENT, LEN = 116, 132, 4
# position values whose little-endian bytes hold FF FF FD (the stuffing case) or other edges
EDGES = [0x00FDFFFF, 0xFDFFFF00, 0xFFFFFFFF, 0, 2048, 4095, 0x7FFFFFFF, 0x80000000, 0xFFFFFDFF]


class Dxl:
    def __init__(self, binary):
        self.p = subprocess.Popen([str(binary)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __call__(self, line: str) -> str:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()
        return self.p.stdout.readline().strip()

    def close(self):
        self.p.stdin.close()
        self.p.wait(timeout=5)


@pytest.fixture
def bus(fw_bin):
    master, slave = os.openpty()
    port = PortHandler(os.ttyname(slave))
    assert port.openPort() and port.setBaudRate(1_000_000)
    dxl = Dxl(fw_bin["dxl_tool"])
    yield master, port, PacketHandler(2.0), dxl
    dxl.close()
    port.closePort()
    os.close(master)
    os.close(slave)


def _read_all(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0.005 if out else 0.5)[0]:
        out += os.read(fd, 4096)
    return out


def _le(v: int) -> list[int]:
    return list(v.to_bytes(4, "little"))


def _cases(n: int):
    rng = random.Random(16)
    for k in range(n):
        ids = rng.sample(range(0, 253), 2) if k % 3 else [1, 2]
        vals = [EDGES[k % len(EDGES)] if k < 2 * len(EDGES) else rng.getrandbits(32) for _ in ids]
        if k % len(EDGES) == 1:
            vals[1] = rng.getrandbits(32)
        if k % 10 == 5:  # FF FF FD inside the parameters: stuffing
            vals[k % 2] = 0xFDFFFF00 | rng.getrandbits(8)
        yield ids, vals


def _sdk_stuffed(ph: PacketHandler, wire: bytes) -> bytes:
    """The SDK's own addStuffing and CRC applied to a packet it sent: dynamixel-sdk's Python
    txPacket calls addStuffing but drops its result whenever stuffing lengthens the packet (the
    function rebinds its local list), so the SDK puts such packets on the bus unstuffed, against
    Protocol 2.0. This is what its stuffing function says the packet must be."""
    pkt = list(wire)
    out = ph.addStuffing(pkt)
    n = out[5] | (out[6] << 8)
    total = n + 7
    crc = ph.updateCRC(0, out, total - 2)
    return bytes(out[: total - 2] + [crc & 0xFF, crc >> 8])


def test_sync_write_of_goal_positions_is_the_sdks_byte_for_byte(bus):
    master, port, ph, dxl = bus
    stuffed = same = 0
    for ids, vals in _cases(300):
        g = GroupSyncWrite(port, ph, GOAL, LEN)
        for i, v in zip(ids, vals, strict=True):
            assert g.addParam(i, _le(v))
        assert g.txPacket() == COMM_SUCCESS
        sdk = _read_all(master)
        c = bytes.fromhex(
            dxl(
                f"W {GOAL} {LEN} "
                + " ".join(f"{i} {bytes(_le(v)).hex()}" for i, v in zip(ids, vals, strict=True))
            )
        )
        if c == sdk:
            same += 1
            continue
        # only a packet that needs stuffing may differ: then C's bytes are the SDK's stuffing
        assert c == _sdk_stuffed(ph, sdk) and len(c) > len(sdk), (ids, [hex(v) for v in vals])
        assert b"\xff\xff\xfd" in sdk[7:-2]
        stuffed += 1
    assert stuffed >= 5 and same >= 250  # both paths exercised
    print(
        f"SYNC_WRITE: {same} packets identical to the SDK's wire bytes, {stuffed} stuffed per the SDK's addStuffing"
    )


def test_goal_positions_in_rad_become_ticks_around_2048(bus):
    master, port, ph, dxl = bus
    for rad in ([0.0, 0.0], [1.5707964, -3.1415927], [-1.8325957, 0.001]):
        ticks = [2048 + round(r * 4096 / (2 * 3.141592653589793)) for r in rad]
        g = GroupSyncWrite(port, ph, GOAL, LEN)
        for i, t in zip((1, 2), ticks, strict=True):
            g.addParam(i, _le(t & 0xFFFFFFFF))
        g.txPacket()
        assert bytes.fromhex(dxl(f"G {rad[0]!r} {rad[1]!r}")) == _read_all(master), rad


def test_sync_read_of_present_positions_and_the_servos_answers(bus):
    master, port, ph, dxl = bus
    for ids, vals in _cases(200):
        g = GroupSyncRead(port, ph, PRESENT, LEN)
        for i in ids:
            assert g.addParam(i)
        assert g.txPacket() == COMM_SUCCESS
        sdk = _read_all(master)
        assert bytes.fromhex(dxl(f"R {PRESENT} {LEN} {ids[0]} {ids[1]}")) == sdk, ids
        # the servos answer: status packets built by C, read by the SDK and by C's parser
        answers = [dxl(f"S {i} 0 {bytes(_le(v)).hex()}") for i, v in zip(ids, vals, strict=True)]
        os.write(master, b"".join(bytes.fromhex(a) for a in answers))
        assert g.rxPacket() == COMM_SUCCESS, ids
        for i, v in zip(ids, vals, strict=True):
            assert g.isAvailable(i, PRESENT, LEN) and g.getData(i, PRESENT, LEN) == v
        for a, i, v in zip(answers, ids, vals, strict=True):
            assert dxl(f"P {a}") == f"{i} 0 {bytes(_le(v)).hex()}"


def test_c_parser_rejects_a_corrupted_status_packet(bus):
    _, _, _, dxl = bus
    good = bytes.fromhex(dxl(f"S 1 0 {bytes(_le(0x00FDFFFF)).hex()}"))
    bad = bytearray(good)
    bad[9] ^= 0x01
    assert dxl(f"P {bad.hex()}") == "error -1"
    assert dxl(f"P {good[:-3].hex()}") == "error 0"  # incomplete
