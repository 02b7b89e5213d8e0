"""The main job end to end: the SITL and the companion as two processes on loopback (MAVLink
over UDP, mocap over Zenoh in peer mode without a router), in lockstep; the logs open with
standard MAVLink tools; a ground station sees the vehicle."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning, load_vehicle
from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.sitl import load_sitl
from dsam_companion.io.dialect import install_dialect
from dsam_companion.runtime.companion import build_core
from dsam_companion.runtime.statemachine import Command, State
from experiments.core_loop import fly_core
from experiments.metrics import compute_metrics
from sitl.plant import Plant

from .shared_flight import LOOPBACK_CAMPAIGN as CAMPAIGN
from .shared_flight import LOOPBACK_GROUP

pytestmark = LOOPBACK_GROUP


@pytest.fixture(scope="module")
def loopback_run(loopback_flight):
    return loopback_flight.code, loopback_flight.out


def test_loopback_flight_completes_and_writes_everything(loopback_run):
    code, out = loopback_run
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert not m["diverged"]
    assert m["ee_pos_max_m"] < 0.15
    for f in ("record.npz", "companion/flight.tlog", "sitl/flight.tlog"):
        assert (out / f).stat().st_size > 0
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "ee_path_3d.png" in figures and "rotor_speeds.png" in figures
    rec = np.load(out / "record.npz")
    assert rec["p_b_world_m"][-1, 2] == pytest.approx(0.08, abs=0.01)  # landed on the gear
    assert rec["p_b_world_m"][:, 2].max() > 0.45  # and it flew


def test_loopback_matches_the_in_process_flight(loopback_run):
    """Same campaign, scheme and SITL seed flown in one process (no transport), the operator's
    commands replayed at the simulated times the loopback's companion took them: the EE RMSE
    over the trajectory agrees within 20 %."""
    from dsam_companion.io.log import read_structured_log
    from dsam_companion.runtime.companion import STATE_CODE

    code, out = loopback_run
    m_loop = json.loads((out / "metrics.json").read_text())
    tick = read_structured_log(out / "companion")["tick"]
    first = {}
    for t, code_ in zip(tick["t_fc_s"], tick["state"], strict=True):
        first.setdefault(int(code_), float(t))
    script = [
        (first[STATE_CODE[State.ARMED]], Command.ARM),
        (first[STATE_CODE[State.TAKEOFF]], Command.TAKEOFF),
        (first[STATE_CODE[State.TRAJECTORY]], Command.START),
        (first[STATE_CODE[State.LAND]], Command.LAND),
    ]
    campaign = load_campaign(out / "params" / "campaign.toml")
    core = build_core(campaign)
    core.scheme.nmpc.deadline_s = math.inf  # as in lockstep
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle(campaign.vehicle)
    plant = Plant(vehicle, load_sitl("ground"), seed=0)
    x0 = core.mission.ground_state()
    plant.reset(np.r_[x0[0:3], x0[6:10], x0[13:15]], np.zeros(8), np.zeros(4))
    flight = fly_core(core, plant, script[-1][0] + 4.0, script=script)
    assert [s for _, s in flight.states][-1] is State.DISARMED
    rec = flight.record.arrays()
    t0 = next(t for t, s in flight.states if s is State.TRAJECTORY)
    t1 = next(t for t, s in flight.states if t > t0 and s is not State.TRAJECTORY)
    sel = {k: v[(rec["t_s"] >= t0) & (rec["t_s"] < t1)] for k, v in rec.items()}
    m_in = compute_metrics(sel, speed_min_rad_s=0.0, speed_max_rad_s=2000.0)
    assert m_loop["ee_pos_rmse_m"] == pytest.approx(m_in["ee_pos_rmse_m"], rel=0.2)


def test_tlog_opens_with_mavlogdump(loopback_run):
    _, out = loopback_run
    install_dialect()
    tool = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    assert tool is not None
    res = subprocess.run(
        [
            sys.executable,
            tool,
            "--dialect",
            "dsam",
            "--types",
            "DSAM_SENSOR,DSAM_ROTOR_SPEED_CMD,STATUSTEXT",
            str(out / "companion" / "flight.tlog"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "DSAM_SENSOR" in res.stdout and "DSAM_ROTOR_SPEED_CMD" in res.stdout
    assert "armed by operator" in res.stdout  # the companion's status text is in the log


def test_a_ground_station_sees_heartbeat_and_status_text(tmp_path):
    """pymavlink's mavutil, as a ground station does, connected to the companion's GCS port."""
    from pymavlink import mavutil

    from dsam_companion.config.link import load_link
    from experiments.loopback import isolated_params

    camp_file, sitl_link, mocap_file, client = isolated_params(tmp_path, CAMPAIGN)
    gcs_address = load_link(client).transport.udp_remote

    sitl = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl.cli",
            "--clock",
            "realtime",
            "--log-dir",
            str(tmp_path / "sitl"),
            "--link",
            sitl_link,
            "--mocap",
            mocap_file,
            "--quiet",
            "--duration",
            "20",
        ]
    )
    comp = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dsam_companion.runtime.cli",
            "fly",
            "--campaign",
            camp_file,
            "--log-dir",
            str(tmp_path / "comp"),
            "--max-duration",
            "20",
        ]
    )
    try:
        gcs = mavutil.mavlink_connection(
            f"udpout:{gcs_address}", source_system=255, source_component=190, dialect="common"
        )
        deadline = time.monotonic() + 30
        heartbeat = None
        texts: list[str] = []
        acks = []
        armed_sent = False
        while time.monotonic() < deadline and not (
            heartbeat is not None and acks and any("ready -> armed" in t for t in texts)
        ):
            gcs.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            m = gcs.recv_match(type=["HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"], blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191:
                heartbeat = m
                if m.custom_mode == 2 and not armed_sent:  # DSAM_COMPANION_STATE_ESTIMATOR_CONVERGED
                    # the operator arms from the ground station: an ACK and status texts come back
                    gcs.mav.command_long_send(
                        1, 191, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                    )
                    armed_sent = True
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            if m.get_type() == "COMMAND_ACK":
                acks.append(m)
        assert heartbeat is not None and heartbeat.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert acks and acks[0].result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert any("ready -> armed" in t for t in texts), texts
        gcs.close()
    finally:
        for p in (comp, sitl):
            p.terminate()
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def test_controller_status_is_sent_and_logged(loopback_run):
    """DSAM_CONTROLLER_STATUS at the campaign's 10 Hz (FC clock) in the companion's tlog: states
    in flight order, no failsafe cause in a nominal lockstep flight other than the wall-clock
    ones (late ticks, a link silent for 0.1 s of wall time: in lockstep the wall clock means
    nothing, and a loaded machine shows both), the estimated EE error of the flight, NMPC solve
    times, a deadline-miss count that only grows."""
    from dsam_companion.io.log import iter_tlog
    from dsam_companion.io.mavlink import dialect
    from dsam_companion.runtime.companion import STATE_CODE

    _, out = loopback_run
    mav = dialect.MAVLink(None)
    status = []
    for _, frame in iter_tlog(out / "companion" / "flight.tlog"):
        m = mav.decode(bytearray(frame))
        if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS:
            status.append(m)
    t_s = np.array([m.time_boot_ms for m in status]) * 1e-3
    # one per 0.1 s of FC time, to the FC link and the ground-station link (both in this tlog)
    assert len(status) == pytest.approx(2 * (t_s[-1] - t_s[0]) / 0.1, rel=0.05)
    states = [m.state for m in status]
    # (ARMED lasts only until the operator, who takes off as soon as the heartbeat that announces
    # it arrives, sends the take-off: in lockstep a few milliseconds, less than a status period)
    order = [STATE_CODE[s] for s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.LAND)]
    firsts = [states.index(c) for c in order]
    assert firsts == sorted(firsts)
    traj = [m for m in status if m.state == STATE_CODE[State.TRAJECTORY]]
    wall_clock = dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_OVERRUN | dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST
    other = sorted({m.failsafe_flags & ~wall_clock for m in status} - {0})
    assert not other, f"failsafe flags in a nominal flight: {other}"
    err = np.array([m.ee_pos_err_m for m in traj])
    m_loop = json.loads((out / "metrics.json").read_text())
    assert 0.0 < err.max() < 3 * m_loop["ee_pos_max_m"] + 0.01  # the estimate's view of the same flight
    assert all(0.0 < m.nmpc_solve_ms < 1000.0 for m in traj)
    misses = [m.deadline_misses for m in status]
    assert misses == sorted(misses)
    on_ground = {STATE_CODE[s] for s in (State.BOOT, State.SENSORS_ALIVE, State.READY)}
    ground = [m for m in status if m.state in on_ground]
    assert ground and all(math.isnan(m.ee_pos_err_m) for m in ground)
