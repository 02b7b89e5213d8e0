"""Fault injection of the SITL (``[faults]``): off in every shipped set, layered over a shipped
set by a test's own file, validated with the key named, and each fault doing exactly what it
says in the plant / FC alone (against the same seed without the fault), plus the FC clock reset
seen from outside a ``dsam-sitl`` process."""

from __future__ import annotations

import math
import select
import socket
import tomllib
import warnings

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, ParameterWarning
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import MOCAP_FUTURE_STAMP_OFFSET_S, load_sitl, write_fault_overlay
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.io.mavlink import MavlinkCodec, dialect, rotor_speed_cmd
from sitl.autopilot import FlightController
from sitl.plant import Plant
from sitl.run import simulate
from sitl.stabiliser import HoldStabiliser

from .test_autopilot import arm_cmd, wire
from .test_server import Loopback, _wait

HOVER_Q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def hold(vehicle, sitl_file, duration_s=1.0, seed=1):
    """The plant held at 1 m by the test stabiliser; (plant, recording)."""
    p = Plant(vehicle, load_sitl(sitl_file), seed=seed)
    p.reset(HOVER_Q0)
    st = HoldStabiliser(p, [0.0, 0.0, 1.0])
    return p, simulate(p, lambda t, b: (st.command(), (0.0, 0.0)), duration_s, 0.002)


# ---------------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------------
def test_faults_are_off_in_every_shipped_set():
    for f in sorted((params_dir() / "sitl").glob("*.toml")):
        fl = load_sitl(f).faults
        assert fl.mocap_outage is None and fl.torque_pulse() is None, f.name
        assert fl.mocap_future_stamp_at_s < 0 and fl.fc_clock_reset_at_s < 0, f.name


def test_an_overlay_extends_a_shipped_set_and_changes_only_the_faults(tmp_path):
    path = write_fault_overlay(
        tmp_path / "s.toml", "ground", mocap_outage_s=[1.0, 2.5], fc_clock_reset_at_s=3.0
    )
    assert tomllib.loads(path.read_text())["extends"] == str(
        (params_dir() / "sitl" / "ground.toml").resolve()
    )
    over, base = load_sitl(path), load_sitl("ground")
    assert over.faults.mocap_outage == (1.0, 2.5) and over.faults.fc_clock_reset_at_s == 3.0
    assert over.faults.mocap_future_stamp_at_s == -1.0  # the rest of [faults] from the base
    ma, mb = over.to_mapping(), base.to_mapping()
    assert set(ma) == set(mb)
    for k in set(ma) - {"name", "description", "faults"}:
        np.testing.assert_equal(ma[k], mb[k], err_msg=k)


@pytest.mark.parametrize(
    "faults,key",
    [
        ({"mocap_outage_s": [2.0, 1.0]}, "faults.mocap_outage_s"),
        ({"mocap_outage_s": [1.0, 2.0, 3.0]}, "faults.mocap_outage_s"),
        ({"mocap_outage_s": [-1.0, 2.0]}, "faults.mocap_outage_s"),
        ({"torque_pulse_at_s": 1.0}, "faults.torque_pulse_duration_s"),  # on, but 0 s long
        ({"torque_pulse_body_nm": [1.0, 0.0]}, "faults.torque_pulse_body_nm"),
        ({"fc_clock_reset_at_s": math.inf}, "faults.fc_clock_reset_at_s"),
        ({"mocap_future_stamp_at_s": "soon"}, "faults.mocap_future_stamp_at_s"),
        ({"bogus_s": 1.0}, "faults.bogus_s"),
    ],
)
def test_bad_faults_name_their_key(tmp_path, faults, key):
    with pytest.raises(ParameterError) as e:
        write_fault_overlay(tmp_path / "bad.toml", "ground", **faults)
    assert e.value.key == key


# ---------------------------------------------------------------------------------------------
# each fault in the plant / FC alone
# ---------------------------------------------------------------------------------------------
def test_mocap_outage_publishes_nothing_in_its_window_and_leaves_the_rest_as_without(vehicle, tmp_path):
    path = write_fault_overlay(tmp_path / "s.toml", "default", mocap_outage_s=[0.3, 0.6])
    p, rec = hold(vehicle, path)
    _, ref = hold(vehicle, "default")
    inside = [s for s in ref.mocap if 0.3 <= s.t_capture_s < 0.6]
    assert len(inside) >= 30  # 120 Hz for 0.3 s, a few random dropouts
    assert not any(0.3 <= s.t_capture_s < 0.6 for s in rec.mocap)
    assert p.mocap.frames_outage >= len(inside)
    outside = [s for s in ref.mocap if not 0.3 <= s.t_capture_s < 0.6]
    assert [(s.frame_number, s.t_capture_s, s.t_arrival_s) for s in rec.mocap] == [
        (s.frame_number, s.t_capture_s, s.t_arrival_s) for s in outside
    ]
    assert all(np.array_equal(a.p_world_m, b.p_world_m) for a, b in zip(rec.mocap, outside, strict=True))
    assert any(s.t_capture_s >= 0.6 for s in rec.mocap)  # and it comes back


def test_one_mocap_pose_is_stamped_1000_s_in_the_future(vehicle, tmp_path):
    path = write_fault_overlay(tmp_path / "s.toml", "default", mocap_future_stamp_at_s=0.5)
    _, rec = hold(vehicle, path)
    _, ref = hold(vehicle, "default")
    assert len(rec.mocap) == len(ref.mocap)
    changed = [(a, b) for a, b in zip(rec.mocap, ref.mocap, strict=True) if a.t_capture_s != b.t_capture_s]
    assert len(changed) == 1
    a, b = changed[0]
    first_after = next(s for s in ref.mocap if s.t_capture_s >= 0.5 - 1e-9 and not s.occluded)
    assert b.frame_number == first_after.frame_number
    assert a.t_capture_s == pytest.approx(b.t_capture_s + MOCAP_FUTURE_STAMP_OFFSET_S)
    assert a.t_arrival_s == b.t_arrival_s and np.array_equal(a.p_world_m, b.p_world_m)


def test_torque_pulse_flips_the_held_vehicle(vehicle, tmp_path):
    path = write_fault_overlay(
        tmp_path / "s.toml",
        "default",
        torque_pulse_body_nm=[2.0, 0.0, 0.0],
        torque_pulse_at_s=0.2,
        torque_pulse_duration_s=0.1,
    )

    def tilt_deg(rec):
        q = rec.truth.q
        return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 4] ** 2 + q[:, 5] ** 2), -1.0, 1.0)))

    p, rec = hold(vehicle, path)
    _, ref = hold(vehicle, "default")
    t = rec.truth.t_s
    assert np.array_equal(rec.truth.q[t < 0.2], ref.truth.q[t < 0.2])  # nothing before the pulse
    assert tilt_deg(ref).max() < 1.0
    assert tilt_deg(rec).max() > 90.0  # the stabiliser cannot hold it: upside down
    assert p.disturbances.tp == [(0.2, 0.2 + 0.1, (2.0, 0.0, 0.0), False)]


def test_fc_clock_restarts_from_zero_and_commands_follow_the_new_clock(vehicle, tmp_path):
    path = write_fault_overlay(tmp_path / "s.toml", "ground", fc_clock_reset_at_s=0.3)
    p = Plant(vehicle, load_sitl(path), seed=0)
    p.reset(p.ground_rest_pose(), omega_rotor0=np.zeros(4))
    fc = FlightController(p)
    fc.handle(arm_cmd(True))
    frames = []
    while p.t_s < 0.6 - 1e-9:
        cmd = frames[-1][1] if frames else 0
        fc.handle(wire(rotor_speed_cmd(1, 1, cmd, [100.0] * 4)))  # echoes the last frame's time
        out = fc.step()
        if out.sensor is not None:
            frames.append((p.t_s, out.sample_time_us))
    t = np.array([f[0] for f in frames])
    st = np.array([f[1] for f in frames])
    before, after = st[t < 0.3 - 1e-9], st[t >= 0.3 - 1e-9]
    assert np.all(np.diff(before) == 2000) and before[-1] == 298_000
    assert after[0] == 0 and np.all(np.diff(after) == 2000)  # counts from 0 again
    assert fc.stats.clock_resets == 1
    # the companion's commands echoed the new clock: applied, no failsafe
    assert fc.failsafe is None and fc.stats.rotor_cmds_stale == 0
    # a command echoing the old clock is from the FC's future now: dropped
    fc.handle(wire(rotor_speed_cmd(1, 1, 590_000, [100.0] * 4)))
    assert fc.stats.rotor_cmds_stale == 1


def test_fc_clock_reset_seen_from_outside_a_sitl_process(tmp_path):
    """``dsam-sitl --sitl <overlay>`` in real time: its DSAM_SENSOR frames on the wire count
    from 0 again at the reset, and it keeps sending."""
    lb = Loopback(tmp_path)
    comp_port = lb.comp_port
    overlay = write_fault_overlay(tmp_path / "s.toml", "ground", fc_clock_reset_at_s=0.4)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", comp_port))
    codec = MavlinkCodec(1, 191)
    proc, _ = lb.start("reset", "--sitl", str(overlay), "--duration", "0.8")
    seen = []
    try:
        while proc.poll() is None or select.select([rx], [], [], 0)[0]:
            if select.select([rx], [], [], 0.2)[0]:
                for m in codec.feed(rx.recv(65535)):
                    if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_SENSOR:
                        seen.append(m.sample_time_us)
        assert _wait(proc) == 0, lb.stderr("reset")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        rx.close()
    st = np.array(seen)
    k = int(np.argmax(np.diff(st) < 0)) + 1  # the first frame after the reset
    assert st[k - 1] == 398_000 and st[k] == 0
    assert np.all(np.diff(st[:k]) > 0) and np.all(np.diff(st[k:]) > 0)
    assert st[-1] == 400_000  # 0.8 s: it kept sending after the reset
    assert len(st) >= 0.9 * 400  # UDP on loopback: practically all 400 frames
