"""The C flight controller flies with the Python companion, in real time, over real sockets.

Three processes (``c_fc_flight.CFlight``): the plant with its mocap (``dsam-sitl --fc
external``), ``fc_host --plant`` built here with ``gcc -Wall -Wextra -Werror -std=c99`` (the
C core, its Dynamixel packets and ``fc_land.c``), and ``dsam-companion fly``; our ground
station flies the mission (arm, take-off, the eight, land).

1. the campaign: it completes to the disarm, the end effector's error over the eight is
   bounded (truth from the plant), the vehicle stands on the floor disarmed, and no frame was
   lost or failed to decode either way;
2. the FC's own failsafe: the companion SIGKILLed in hover, the C FC's command timeout lands
   the vehicle with the ported landing controller, asserted from the plant's truth (as
   ``tests/sitl/test_autopilot.py::test_failsafe_lands_a_hovering_vehicle`` asserts the
   emulator's).
The arming refusals and stale-command rules are the C unit tests' (``test_build.py`` runs
``firmware/test/test_fc_core.c``).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dsam_companion.io.log import iter_tlog, read_structured_log
from dsam_companion.io.mavlink import dialect
from dsam_companion.runtime.statemachine import State
from experiments.loopback import _parse_timing, fly_mission, write_results

from .c_fc_flight import CFlight

pytestmark = pytest.mark.xdist_group("realtime")

EE_RMSE_BOUND_M = 0.03  # the emulator's loopback flies the eight at ~0.6 cm RMSE (README)


def _tilt_deg(q: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 4] ** 2 + q[:, 5] ** 2), -1.0, 1.0)))


def _fc_frames(comp_dir) -> tuple[dict[int, int], int, int]:
    """From the companion's tlog: frames per message id the companion sent (system 1 component
    191), and the FC's frames it received (1/1) with the sequence gaps among them after the
    first second (the link's start)."""
    sent: dict[int, int] = {}
    got = gaps = 0
    last = t0 = None
    for t_us, fr in iter_tlog(comp_dir / "flight.tlog"):
        msgid = fr[7] | fr[8] << 8 | fr[9] << 16
        if (fr[5], fr[6]) == (1, 191):
            sent[msgid] = sent.get(msgid, 0) + 1
        elif (fr[5], fr[6]) == (1, 1):
            t0 = t_us if t0 is None else t0
            got += 1
            if last is not None and t_us - t0 > 1_000_000 and fr[4] != (last + 1) % 256:
                gaps += 1
            last = fr[4]
    return sent, got, gaps


def test_the_companion_flies_the_campaign_through_the_c_fc(fw_bin, tmp_path):
    f = CFlight(tmp_path, fw_bin["fc_host"], max_s=120.0)
    t0 = time.monotonic()
    f.start()
    try:
        code = fly_mission(f.op, f.campaign, f.alive, lambda: f.procs["comp"].poll() is not None)
    finally:
        f.stop()
    assert code == 0, f"the mission did not complete; texts: {f.op.texts[-10:]}"
    metrics = write_results(f.out, f.campaign, _parse_timing(f.comp_stdout), time.monotonic() - t0)
    assert not metrics["diverged"]
    assert metrics["ee_pos_rmse_m"] < EE_RMSE_BOUND_M, metrics
    fc, plant = f.fc_summary, f.plant_summary()
    assert fc["armed"] == 0 and fc["arms"] == 1 and fc["disarms"] == 1 and fc["failsafes"] == 0
    truth = read_structured_log(f.sitl_dir)["truth"]
    assert abs(truth["q"][-1, 2] - truth["q"][0, 2]) < 0.01  # back on the floor
    assert np.abs(truth["v"][-1, 0:3]).max() < 0.01
    # no frame lost or garbled: the companion -> FC commands all decoded by the C side
    sent, got, gaps = _fc_frames(f.comp_dir)
    assert fc["bad_crc"] == 0 and fc["mavlink1_ignored"] == 0
    assert fc["rotor_cmds"] == sent[dialect.MAVLINK_MSG_ID_DSAM_ROTOR_SPEED_CMD] > 1000
    assert fc["joint_cmds"] == sent[dialect.MAVLINK_MSG_ID_DSAM_JOINT_POSITION_CMD]
    assert fc["rotor_cmds_stale"] == 0
    # ... and the FC's frames all arrived in sequence at the companion
    assert got > 5000 and gaps == 0
    assert plant["malformed"] == 0 and plant["seq_gaps"] == 0 and fc["plant_bad_samples"] == 0
    assert plant["mocap_published"] > 1000


def test_a_killed_companion_the_c_fc_lands_the_vehicle(fw_bin, tmp_path):
    f = CFlight(tmp_path, fw_bin["fc_host"], max_s=90.0)
    f.start()
    try:
        for states, cmd in (({State.READY}, "arm"), ({State.ARMED}, "takeoff"), ({State.HOVER}, None)):
            assert f.op.wait_for(states, 60.0, f.alive) is not None, f"not {states}: {f.op.texts[-5:]}"
            if cmd:
                f.op.send(cmd)
        time.sleep(1.5)
        f.kill_companion()
        time.sleep(8.0)  # 0.5 m at 0.4 m/s, the detector's 0.5 s, margin for a loaded machine
    finally:
        f.stop()
    fc = f.fc_summary
    assert fc["failsafes"] == 1 and fc["failsafe_landings"] == 1 and fc["failsafe_cuts"] == 0
    assert fc["armed"] == 0
    logs = read_structured_log(f.sitl_dir)
    cmd, truth = logs["fc"], logs["truth"]
    t_fs = cmd["t_s"][np.argmax(cmd["failsafe"] > 0)]
    t_off = cmd["t_s"][(cmd["t_s"] > t_fs) & (cmd["armed"] == 0)][0]
    tt = truth["t_s"]
    hovering = (tt > t_fs - 0.5) & (tt < t_fs)
    assert truth["q"][hovering, 2].min() > truth["q"][0, 2] + 0.3  # it was flying
    feet = truth["ground_force_world_n"][:, 2] > 0.0
    t_td = tt[(tt > t_fs) & feet][0]
    k_td = np.searchsorted(tt, t_td)
    v_td = truth["v"][k_td, 0:3]
    assert -0.8 < v_td[2] < -0.2, v_td  # a landing, not a fall (0.4 m/s commanded)
    assert np.linalg.norm(v_td[0:2]) < 0.5
    landing = (tt >= t_fs) & (tt <= t_off)
    assert _tilt_deg(truth["q"][landing]).max() < 10.0
    assert t_td < t_off < t_td + 3.0  # disarmed by the land detector after the touchdown
    end = tt > t_off + 1.0
    assert np.abs(truth["v"][end, 0:3]).max() < 0.01 and not math.isnan(t_off)
