"""MAVLink link lost in flight (the companion process dies, SIGKILL): the flight controller's own
50 ms command timeout takes over and lands the vehicle; the companion's log survives up to the
last 0.1 s before the kill. Real-time clock, both processes on loopback (free ports)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dsam_companion.config.campaign import load_campaign
from dsam_companion.io.log import read_structured_log
from dsam_companion.runtime.statemachine import State
from experiments.loopback import Operator, _start_pose, isolated_params

# real-time flights share one test worker (pyproject: --dist loadgroup): on a 2-core machine two
# of them at once, beside the other worker's tests, starve each other's control loops
pytestmark = pytest.mark.xdist_group("realtime")


# Both processes run SCHED_FIFO where the user may (as the service runs the companion; the SITL
# stands in for the flight controller's own processor), so that the real-time flight does not
# depend on what the other test workers do on the same cores; without the right they run as usual.
RT_PRIORITY = 10


def test_companion_killed_in_flight_the_flight_controller_lands(tmp_path):
    camp_file, sitl_link, mocap_file, client = isolated_params(tmp_path, "sitl_eight_short")
    x, y, z, yaw = _start_pose(load_campaign(camp_file))
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--clock", "realtime", "--link", sitl_link, "--mocap", mocap_file,
         f"--start={x},{y},{z},{yaw}", "--log-dir", str(tmp_path / "sitl"), "--quiet", "--duration", "60",
         "--rt-priority", str(RT_PRIORITY)]
    )  # fmt: skip
    comp = subprocess.Popen(
        [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", camp_file,
         "--log-dir", str(tmp_path / "comp"), "--max-duration", "60", "--rt-priority", str(RT_PRIORITY)]
    )  # fmt: skip
    op = Operator(client)
    try:

        def alive():
            return comp.poll() is None and sitl.poll() is None

        assert op.wait_for({State.READY}, 60, alive) is State.READY
        op.send("arm")
        assert op.wait_for({State.ARMED}, 10, alive) is State.ARMED
        op.send("takeoff")
        assert op.wait_for({State.TAKEOFF, State.HOVER}, 30, alive) is not None
        # kill it once airborne (0.35 m up, climbing or hovering): the test is the FC's
        # failsafe, not the hover, which a loaded CI machine can spoil (NMPC steps late)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and alive():
            time.sleep(0.25)
            try:
                if read_structured_log(tmp_path / "sitl")["truth"]["q"][-1, 2] > 0.35:
                    break
            except (OSError, KeyError, ValueError):
                continue
        assert alive(), "the companion ended before the kill"
        time.sleep(0.5)
        comp.send_signal(signal.SIGKILL)  # the link is gone: no goodbye, no log flush
        comp.wait(timeout=10)
        # the FC's failsafe levels, descends at 0.4 m/s and disarms on touchdown: watch its log
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline:
            time.sleep(0.5)
            try:
                fc_now = read_structured_log(tmp_path / "sitl")["fc"]
            except (OSError, KeyError, ValueError):
                continue
            if np.any(fc_now["failsafe"] > 0) and fc_now["armed"][-1] == 0.0:
                # disarmed on touchdown; an IMU-only landing may touch down tilted or sliding:
                # give it up to 5 s to come to rest (seen: 5.5 cm/s half a second after disarm)
                settle = time.monotonic() + 5.0
                while time.monotonic() < settle:
                    time.sleep(0.25)
                    try:
                        v_now = read_structured_log(tmp_path / "sitl")["truth"]["v"][-1, 0:3]
                    except (OSError, KeyError, ValueError):
                        continue
                    if np.linalg.norm(v_now) < 0.02:
                        break
                time.sleep(0.5)  # a little more of the vehicle at rest in the truth log
                break
    finally:
        op.close()
        if comp.poll() is None:
            comp.kill()
        sitl.send_signal(signal.SIGINT)
        sitl.wait(timeout=30)
    logs = read_structured_log(tmp_path / "sitl")
    fc, truth = logs["fc"], logs["truth"]
    assert np.any(fc["failsafe"] > 0), "the FC's command-timeout failsafe never engaged"
    z_truth = truth["q"][:, 2]
    assert z_truth.max() > 0.35  # it was flying
    # and the FC put it down: near the floor (gear height 0.08 m level; an IMU-only landing may
    # touch down tilted or sliding) and at rest
    assert z_truth[-1] < 0.15
    assert np.linalg.norm(truth["v"][-1, 0:3]) < 0.05
    assert fc["armed"][-1] == 0.0  # and disarmed
    # the companion's log: everything up to the kill, minus at most the last 0.1 s of the flush
    tick = read_structured_log(tmp_path / "comp")["tick"]
    t_fc_failsafe = fc["t_s"][np.argmax(fc["failsafe"] > 0)]
    last_tick = tick["t_fc_s"][-1]
    assert t_fc_failsafe - 0.05 - 0.1 - 0.05 <= last_tick <= t_fc_failsafe
