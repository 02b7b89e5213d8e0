"""fc_host's real-time mode with its trivial plant, driven by our codec: heartbeat, TIMESYNC
answered, arming, applied rotor commands seen in the telemetry, and the 50 ms command-timeout
failsafe (no landing controller on the host: the motors stop and the FC disarms)."""

from __future__ import annotations

import time

from dsam_companion.io.dialect.generated import dsam

from .test_wire import Host


def test_arm_fly_and_command_timeout_over_udp(fw_bin):
    h = Host(fw_bin["fc_host"], "--duration-s", "2.0")
    h.sock.settimeout(0.5)
    msgs = []

    def pump(seconds: float, each=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                got = h.recv()
            except TimeoutError:
                continue
            msgs.extend(got)
            for m in got:
                if each is not None and m.get_msgId() == dsam.MAVLINK_MSG_ID_DSAM_SENSOR:
                    each(m)

    pump(0.1)
    h.send(dsam.MAVLink_timesync_message(0, 12345))
    h.send(dsam.MAVLink_command_long_message(1, 1, dsam.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    # the command timer starts at arming: commands follow at once, one per sensor frame
    pump(0.6, lambda s: h.send(dsam.MAVLink_dsam_rotor_speed_cmd_message(1, 1, s.sample_time_us, [3000] * 4)))
    pump(0.4)  # silence: the timeout
    summary = h.finish()
    ids = [m.get_msgId() for m in msgs]
    sensors = [m for m in msgs if m.get_msgId() == dsam.MAVLINK_MSG_ID_DSAM_SENSOR]
    texts = [m.text for m in msgs if m.get_msgId() == dsam.MAVLINK_MSG_ID_STATUSTEXT]
    assert dsam.MAVLINK_MSG_ID_HEARTBEAT in ids
    ts = [m for m in msgs if m.get_msgId() == dsam.MAVLINK_MSG_ID_TIMESYNC]
    assert len(ts) == 1 and ts[0].ts1 == 12345 and ts[0].tc1 > 0
    assert texts[0] == "Armed"
    assert [t for t in texts if t.startswith("FC failsafe: no command")][0].endswith("ms, motors stop")
    armed = [s for s in sensors if s.status_flags & dsam.DSAM_SENSOR_FLAGS_ARMED]
    assert armed and max(max(s.rotor_speed_decirad_s) for s in armed) > 2500  # the plant spun up
    assert not sensors[-1].status_flags & dsam.DSAM_SENSOR_FLAGS_ARMED
    assert summary["rotor_cmds_applied"] > 20 and summary["failsafes"] == 1 and summary["armed"] == 0
    assert summary["bad_crc"] == 0 and summary["timesync_answered"] == 1
