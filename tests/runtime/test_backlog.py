"""Real time: frames the flight controller sent while the companion was starting up are fed to
the estimator but are not deadline misses (the control loop was not running yet)."""

from __future__ import annotations

import time
import warnings

import numpy as np

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.link import load_link
from dsam_companion.io.mavlink import MavlinkLink, sensor_msg
from dsam_companion.runtime.companion import Companion
from experiments.loopback import isolated_params


def test_frames_queued_before_the_loop_starts_are_counted_apart_not_as_misses(tmp_path):
    camp_file, sitl_link, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        comp = Companion(load_campaign(camp_file), tmp_path / "comp")  # real time (no lockstep)
    fc = MavlinkLink(load_link(sitl_link))  # the flight controller's end of the link
    try:
        for k in range(12):
            fc.send(sensor_msg(2000 * (k + 1), np.zeros(3), [0.0, 0.0, 9.81], np.zeros(4), np.zeros(2)))
        time.sleep(0.3)  # queued at the companion before its loop runs
        comp.run(max_duration_s=0.3, exit_when_disarmed=False)
    finally:
        fc.close()
    t = comp.timing
    assert t.frames_before_loop == 12
    assert t.misses == 0 and t.skipped == 0 and t.latency.count == 0
    assert comp.core.skipped_frames == 12  # each one went into the estimator


def test_a_bad_cpu_latency_request_is_refused_before_the_companion_starts(tmp_path):
    import pytest

    camp_file, _, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    with pytest.raises(ValueError, match="integer >= 0 us"):
        Companion(load_campaign(camp_file), tmp_path / "comp", cpu_latency_us=-5)
    assert not (tmp_path / "comp").exists()  # refused before anything was opened or written


def test_under_a_log_root_each_arming_starts_a_flight_directory_of_its_own(tmp_path):
    """The service (``fly --log-root``): the time on the ground before arming and each flight
    are separate run directories; the flight's tlog holds the arm command sent at arming."""
    from dsam_companion.io.log import iter_tlog, new_run_dir
    from dsam_companion.io.mavlink import MavlinkCodec, dialect
    from dsam_companion.runtime.statemachine import State

    camp_file, _, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    root = tmp_path / "logs"
    first = new_run_dir(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        comp = Companion(load_campaign(camp_file), first, log_root=root)
    try:
        comp.core.sm.state = State.ARMED
        comp._after_state_change()
        flight = comp.log.run_dir
        comp.log.flush()
        assert sorted(p for p in root.iterdir() if p.is_dir()) == sorted([first, flight]) and flight != first
        assert comp.fc.tlog is comp.log.tlog
        codec = MavlinkCodec(250, 1)
        msgs = [m for _t, fr in iter_tlog(flight / "flight.tlog") for m in codec.feed(fr)]
        arm = [m for m in msgs if m.get_msgId() == dialect.MAVLINK_MSG_ID_COMMAND_LONG]
        assert arm and arm[0].command == dialect.MAV_CMD_COMPONENT_ARM_DISARM and arm[0].param1 == 1.0
    finally:
        comp.close()


def test_a_tick_that_raises_is_counted_and_reported_and_the_loop_goes_on(tmp_path):
    """Whatever a frame does to the control code, the loop survives: the failed tick sends no
    command, is counted, and is reported once (STATUSTEXT), and the next frames are read."""
    from dsam_companion.io.mavlink import dialect

    camp_file, sitl_link, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        comp = Companion(load_campaign(camp_file), tmp_path / "comp")

    def broken_tick(sample):
        raise ZeroDivisionError("a frame the code did not expect")

    comp.core.tick = broken_tick
    fc = MavlinkLink(load_link(sitl_link))
    got = []
    try:
        comp._drain_backlog = lambda: None  # every frame through the loop's tick

        def send_frames():
            for k in range(20):
                fc.send(sensor_msg(2000 * (k + 1), np.zeros(3), [0.0, 0.0, 9.81], np.zeros(4), np.zeros(2)))
                time.sleep(0.004)

        import threading

        th = threading.Thread(target=send_frames)
        th.start()
        comp.run(max_duration_s=0.4, exit_when_disarmed=False)
        th.join()
        time.sleep(0.05)
        got = fc.poll()
    finally:
        fc.close()
    # every frame was ticked (and failed), or absorbed when a newer one was already waiting
    assert comp.tick_errors >= 1 and comp.tick_errors + comp.timing.skipped == 20
    texts = [m.text for m in got if m.get_msgId() == dialect.MAVLINK_MSG_ID_STATUSTEXT]
    assert sum("control tick failed" in t for t in texts) == 1, texts  # once, not 20 times
    cmds = [m for m in got if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD]
    assert cmds == []  # a failed tick commands nothing
