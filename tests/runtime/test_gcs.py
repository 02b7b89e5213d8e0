"""The ground station (runtime/gcs.py): the one operator-command table both ends read, and what
:class:`GroundStation` makes of the companion's heartbeats, chunked texts, status and ACKs."""

from __future__ import annotations

from types import SimpleNamespace

from dsam_companion.io.mavlink import MavlinkCodec, dialect
from dsam_companion.runtime.gcs import (
    OPERATOR_COMMANDS,
    GroundStation,
    command_long,
    operator_command,
)
from dsam_companion.runtime.statemachine import Command, State
from dsam_companion.runtime.telemetry import STATE_CODE, heartbeat_mode


class FakeLink:
    """The ground station's link: frames the companion (system 1, component 191) sent."""

    def __init__(self):
        self.params = SimpleNamespace(peer=SimpleNamespace(system_id=1, component_id=191))
        self.transport = SimpleNamespace(fileno=lambda: -1)
        self.rx_time_monotonic_s = None
        self.tx = MavlinkCodec(1, 191)
        self.rx = MavlinkCodec(255, 190)
        self.inbox: list = []
        self.sent: list = []

    def put(self, msg) -> None:
        self.inbox += self.rx.feed(self.tx.encode(msg))

    def poll(self):
        out, self.inbox = self.inbox, []
        return out

    def send_command_long(self, command, params, **target):
        self.sent.append((command, list(params), target))
        self.put(dialect.MAVLink_command_ack_message(command, dialect.MAV_RESULT_ACCEPTED))

    def close(self):
        pass


def heartbeat(state: State):
    base, custom, status = heartbeat_mode(state)
    return dialect.MAVLink_heartbeat_message(dialect.MAV_TYPE_ONBOARD_CONTROLLER, 8, base, custom, status, 3)


def test_the_command_table_reads_the_same_both_ways():
    for name in OPERATOR_COMMANDS:
        command, params = command_long(name)
        assert operator_command(command, params[0]) is Command(name)
    assert operator_command(dialect.MAV_CMD_NAV_LOITER_UNLIM, 0) is None


def test_the_station_reads_state_texts_status_and_acks():
    link = FakeLink()
    st = GroundStation(link=link)
    link.put(heartbeat(State.READY))
    link.put(dialect.MAVLink_statustext_message(6, b"one frame", 0, 0))
    link.put(dialect.MAVLink_statustext_message(4, b"first half, ", 7, 0))
    link.put(dialect.MAVLink_statustext_message(4, b"second half", 7, 1))
    link.put(dialect.MAVLink_dsam_controller_status_message(1500, STATE_CODE[State.READY], 0, 0, 0, 0, 0))
    st.poll()
    assert st.state is State.READY and st.mode == "ESTIMATOR_CONVERGED" and st.heartbeats == 1
    assert st.texts == ["one frame", "first half, second half"]  # the chunks reassembled
    assert st.sim_s == 1.5 and [r.kind for r in st.log] == ["state", "text", "text", "status"]
    link.put(heartbeat(State.HOLD))  # HOLD shares FAILSAFE with FC_FAILSAFE: read back as that
    st.poll()
    assert st.state is State.FC_FAILSAFE and st.mode == "FAILSAFE" and len(st.heartbeat_log) == 2
    ok, text = st.command("takeoff", timeout_s=0.5, settle_s=0.0)
    assert ok and text == "accepted" and link.sent[0][0] == dialect.MAV_CMD_NAV_TAKEOFF
    assert link.sent[0][2] == {"target_system": 1, "target_component": 191}
    assert [n for _, n in st.sent] == ["takeoff"]


def test_status_prints_the_state_and_the_estimators_counts(monkeypatch, capsys):
    """``dsam-companion status``: the heartbeat's state by name and, once a second, the
    controller status with the estimator's counts (its MAVLink 2 extension fields, through the
    wire codec)."""
    import math

    from dsam_companion.io.mavlink.messages import controller_status_msg
    from dsam_companion.runtime import cli, gcs

    link = FakeLink()
    link.send_heartbeat = lambda: None
    link.put(heartbeat(State.HOLD))
    link.put(controller_status_msg(4200, STATE_CODE[State.HOLD], 0x40, 0.031, 0.8, 2.5, 3, 1234, 7, 9.5))
    link.put(controller_status_msg(4300, STATE_CODE[State.HOLD], 0x40, 0.031, 0.8, 2.5, 3, 1240, 7, 9.6))
    monkeypatch.setattr(gcs, "GroundStation", lambda name: GroundStation(link=link))
    assert cli.main(["status", "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("HEARTBEAT sys 1 comp 191 state FAILSAFE")
    (status,) = [x for x in out if x.startswith("STATUS")]  # the second one within the second: not printed
    assert "failsafe 0x0040" in status and "EE error 3.10 cm" in status and "misses 3" in status
    assert "EKF rejected 1234 re-anchored 7 NIS 9.50" in status
    assert math.isnan(controller_status_msg(0, 0, 0, 0, 0, 0, 0).ekf_nis_mean)  # unknown until a window
