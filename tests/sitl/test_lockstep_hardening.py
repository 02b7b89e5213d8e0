"""Lockstep that no spoofed frame can poison, seen from outside the SITL process: a raw-socket
companion that ignores the first sensor frame, spoofs an LS_ACK from a foreign system id and
acknowledges a frame that is not the waiting one. The SITL must not advance on either, must
re-send the same frame (same sample time, new sequence number) and go on once the genuine
ACK comes."""

from __future__ import annotations

import select
import socket
import time

from dsam_companion.io import lockstep
from dsam_companion.io.mavlink import MavlinkCodec, dialect

from .test_server import Loopback, _summary, _wait

PEER = (1, 191)  # the SITL link's peer: the companion


class RawCompanion:
    """The companion's UDP endpoint with our own codec, nothing of MavlinkLink."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.codec = MavlinkCodec(*PEER)
        self.rx = MavlinkCodec(*PEER)
        self.fc_addr: tuple[str, int] | None = None

    def send(self, msg, src=PEER) -> None:
        codec = self.codec if src == PEER else MavlinkCodec(*src)
        assert self.fc_addr is not None
        self.sock.sendto(codec.encode(msg), self.fc_addr)

    def heartbeat(self):
        return dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_ONBOARD_CONTROLLER,
            dialect.MAV_AUTOPILOT_INVALID,
            0,
            0,
            dialect.MAV_STATE_ACTIVE,
            3,
        )

    def next_sensor(self, timeout_s: float = 20.0, keep_alive: bool = False):
        """(message, sequence number) of the next DSAM_SENSOR."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if keep_alive and self.fc_addr is not None:
                self.send(self.heartbeat())
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if not r:
                continue
            data, addr = self.sock.recvfrom(65535)
            self.fc_addr = addr
            for m in self.rx.feed(data):
                if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                    return m, m.get_seq()
        raise AssertionError("no DSAM_SENSOR from the SITL")

    def close(self) -> None:
        self.sock.close()


def test_spoofed_and_stale_acks_do_not_advance_and_an_unanswered_frame_is_resent(tmp_path):
    lb = Loopback(tmp_path)
    comp_port, fc_port = lb.comp_port, lb.fc_port
    comp = RawCompanion(comp_port)
    comp.fc_addr = ("127.0.0.1", fc_port)
    proc, run_dir = lb.start("ls", "--clock", "lockstep", "--duration", "0.02", "--no-mocap-wait")
    try:
        first, seq0 = comp.next_sensor(keep_alive=True)  # the handshake needs our heartbeat
        t0 = first.sample_time_us
        assert t0 == 2000
        # ignore it; a foreign system acknowledges it, the peer acknowledges a later frame
        comp.send(lockstep.ack_message(t0), src=(42, 191))
        comp.send(lockstep.ack_message(t0), src=(1, 99))
        comp.send(lockstep.ack_message(t0 + 2000))
        again, seq1 = comp.next_sensor()
        assert again.sample_time_us == t0 and seq1 != seq0  # the same frame, sent again
        assert list(again.get_payload()) == list(first.get_payload())
        seen = [t0, t0]
        comp.send(lockstep.ack_message(t0))
        while seen[-1] < 20000:
            m, _ = comp.next_sensor()
            comp.send(lockstep.ack_message(m.sample_time_us))  # a re-sent one: the same ACK
            if m.sample_time_us != seen[-1]:
                seen.append(m.sample_time_us)
        assert _wait(proc) == 0, lb.stderr("ls")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        comp.close()
    # after the genuine ACK: every frame once, in order (no duplicate from a poisoned wait)
    assert seen[2:] == list(range(4000, 20001, 2000))
    s = _summary(run_dir)
    assert s["exit_reason"] == "duration" and s["frames"] == 10
    assert s["lockstep_resends"] >= 1
    # the foreign system's ACK is dropped by the link's source allowlist or by the lockstep
    # wait; the ACK from the peer's system but another component passes the link and not the wait
    assert s["lockstep_acks_foreign"] >= 1
    assert s["lockstep_acks_foreign"] + s["link"]["foreign_source"] == 2
    assert s["lockstep_acks_other"] == 1
