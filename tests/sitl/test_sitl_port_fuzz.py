"""Hostile input to the SITL's own port, from outside the process: a running ``python -m sitl.cli
--clock realtime`` gets 5000 random datagrams and 2000 valid-CRC random frames of the dialect
(the project's fuzzer, ``sitl/adversary.py``) from the companion's address, so the SITL's link
parses them all; it must keep sending its sensor frames on its own clock and exit 0 on SIGINT."""

from __future__ import annotations

import json
import select
import signal
import socket
import time

import numpy as np

from dsam_companion.io.mavlink import MavlinkCodec, dialect
from sitl.adversary import COMPANION_ID, FC_ID, RandomDatagrams, ValidFrames, mav2_frame

from .test_server import Loopback, _wait

N_RANDOM = 5000
N_VALID = 2000
BATCH = 25  # datagrams per burst, a burst every 10 ms: 2500 datagrams/s


# messages the emulator acts on, and where their target system/component sit in the payload
TARGETED = {
    dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD: 12,
    dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD: 12,
    dialect.MAVLINK_MSG_ID_COMMAND_LONG: 30,
}


def targeted_frame(rng: np.random.Generator) -> bytes:
    """A valid-CRC frame from the peer addressed to the FC (1/1), every other byte random:
    commands with random (NaN, huge, stale) values, random COMMAND_LONGs, now and then an ARM."""
    mid = int(rng.choice(list(TARGETED)))
    cls = dialect.mavlink_map[mid]
    payload = bytearray(rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes())
    at = TARGETED[mid]
    payload[at : at + 2] = bytes(FC_ID)
    if mid == dialect.MAVLINK_MSG_ID_COMMAND_LONG and rng.random() < 0.3:
        payload[28:30] = dialect.MAV_CMD_COMPONENT_ARM_DISARM.to_bytes(2, "little")
    return mav2_frame(mid, bytes(payload), seq=int(rng.integers(256)), system=1, component=191)


class CompanionPort:
    """The socket at the companion's address: the SITL sends its frames here, and everything we
    send from here passes the SITL link's address filter, as a spoofed source would."""

    def __init__(self, port: int, fc_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", port))
        self.fc = ("127.0.0.1", fc_port)
        self.codec = MavlinkCodec(*COMPANION_ID)
        self.sample_times: list[int] = []

    def drain(self, wait_s: float = 0.0) -> None:
        while select.select([self.sock], [], [], wait_s)[0]:
            wait_s = 0.0
            for m in self.codec.feed(self.sock.recv(65535)):
                if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                    self.sample_times.append(m.sample_time_us)

    def frames_until(self, n: int, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.sample_times) < n and time.monotonic() < deadline:
            self.drain(0.05)


def test_the_sitl_survives_random_datagrams_and_valid_random_frames_on_its_port(tmp_path):
    lb = Loopback(tmp_path)
    port = CompanionPort(lb.comp_port, lb.fc_port)
    proc, run_dir = lb.start("fuzz", "--clock", "realtime")
    rng = np.random.default_rng(14)
    junk = RandomDatagrams(max_len=600)
    # from anyone, from the link's peer (they reach the emulator), and from the peer addressed
    # to the FC (they reach the emulator's command handlers)
    gens = (ValidFrames(senders=None), ValidFrames(senders=[COMPANION_ID]), targeted_frame)
    datagrams = [junk(rng) for _ in range(N_RANDOM)]
    datagrams += [gens[k % 3](rng) for k in range(N_VALID)]
    order = rng.permutation(len(datagrams))
    try:
        port.frames_until(20, timeout_s=30.0)  # it is up and sending
        assert len(port.sample_times) >= 20, lb.stderr("fuzz")
        for i in range(0, len(order), BATCH):
            for k in order[i : i + BATCH]:
                port.sock.sendto(datagrams[k], port.fc)
            port.drain(0.01)
            assert proc.poll() is None, lb.stderr("fuzz")
        n_after_fuzz = len(port.sample_times)
        port.frames_until(n_after_fuzz + 200, timeout_s=30.0)  # it goes on sending
        assert len(port.sample_times) >= n_after_fuzz + 200 and proc.poll() is None, lb.stderr("fuzz")
        proc.send_signal(signal.SIGINT)
        assert _wait(proc) == 0, lb.stderr("fuzz")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        port.sock.close()
    assert "Traceback" not in lb.stderr("fuzz")
    st = np.array(port.sample_times)
    assert np.all(np.diff(st) > 0)  # its own clock, undisturbed (loopback UDP keeps the order)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["exit_reason"] == "stopped"
    # the junk was parsed, not filtered by address: the codec dropped bytes and accepted frames
    # from the peer's id that the fuzzer made (the genuine companion never spoke)
    link = s["link"]
    assert link["foreign_address"] == 0
    assert link["frames_dropped"] + link["foreign_source"] + link["own_id_spoof"] > 0
    assert link["frames_received"] >= N_VALID // 4
    fc = s["fc"]  # and the emulator handled the commands addressed to it
    assert fc["commands_long"] > 0
    assert fc["rotor_cmds_ignored"] + fc["rotor_cmds_applied"] + fc["rotor_cmds_stale"] > 0
    assert fc["joint_cmds_ignored"] + fc["joint_cmds_applied"] + fc["joint_cmds_stale"] > 0
