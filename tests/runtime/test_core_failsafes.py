"""The core's failsafes on a clock, landing and crash, flown against the SITL plant in one
process (EKF in the loop): each fires within its stated time after its cause (see the
statemachine module's docstring), and the core never returns commands where it must not."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dsam_companion.config.campaign import FailsafeParams, MissionParams, load_campaign
from dsam_companion.config.core import ParameterError
from dsam_companion.io.mavlink import SensorSample
from dsam_companion.runtime.core import CoreOptions, _DeadlineWindow
from dsam_companion.runtime.statemachine import (
    Command,
    FailsafeTimeouts,
    Severity,
    State,
)
from experiments.core_loop import fly_core

from . import test_core_inprocess as _base
from .test_core_inprocess import Pilot, make, states

setup = _base.setup  # the module's fixture: vehicle, controller, estimator, SITL, trajectories

DT = 0.002


def tilt_deg(q_wxyz) -> float:
    qx, qy = float(q_wxyz[1]), float(q_wxyz[2])
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))


def first(flight, state) -> float:
    return next(t for t, s in flight.states if s is state)


# -- options: nothing of the campaign lost -----------------------------------------------------
def test_core_options_carry_every_campaign_failsafe_and_mission_field():
    camp = load_campaign("sitl_eight")
    fs = dataclasses.replace(camp.failsafe, max_tracking_error_m=0.123, crash_tilt_deg=45.0)
    opt = CoreOptions(mission=camp.mission, failsafe=fs)
    assert opt.failsafe is fs and opt.mission is camp.mission
    # the state machine reads the campaign's section itself: every FailsafeTimeouts field exists there
    names = {f.name for f in dataclasses.fields(FailsafeParams)}
    assert {f.name for f in dataclasses.fields(FailsafeTimeouts)} <= names
    # one home per limit: CoreOptions declares none of the campaign's mission or failsafe fields
    own = {f.name for f in dataclasses.fields(CoreOptions)}
    assert not own & (names | {f.name for f in dataclasses.fields(MissionParams)})
    # one limit changed: the section replaced (validated), the rest kept
    opt2 = CoreOptions(mission=dataclasses.replace(camp.mission, landed_height_m=0.02), failsafe=fs)
    assert opt2.mission.landed_height_m == 0.02 and opt2.mission.spindown_s == camp.mission.spindown_s
    with pytest.raises(ParameterError):
        dataclasses.replace(camp.mission, landed_height_m=-1.0)


def test_campaign_failsafe_limits_reach_the_state_machine(setup):
    fs = dataclasses.replace(load_campaign("sitl_eight").failsafe, max_tracking_error_m=0.123)
    core, _ = make(setup, failsafe=fs)
    assert core.sm.timeouts.max_tracking_error_m == 0.123


# -- mocap times ---------------------------------------------------------------------------------
@dataclasses.dataclass
class Pose:
    t_capture_s: float
    p_world_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    q_wxyz: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    occluded: bool = False


def test_implausible_mocap_times_are_rejected_and_counted(setup):
    core, _ = make(setup)
    core.tick(SensorSample.at(1.0, np.zeros(3), np.array([0, 0, 9.81]), np.zeros(4), np.zeros(2)))
    core.on_mocap(Pose(1000.0), t_arrival_s=1.0)  # +999 s: future
    core.on_mocap(Pose(1.01), t_arrival_s=1.0)  # 10 ms in the future (limit 5 ms)
    core.on_mocap(Pose(0.70), t_arrival_s=1.0)  # 300 ms old (limit 250 ms)
    core.on_mocap(Pose(1000.0))  # no arrival given: far past the newest frame
    assert core.counters["mocap_rejected_time"] == 4
    core.on_mocap(Pose(math.nan), t_arrival_s=1.0)
    core.on_mocap(Pose(0.99, p_world_m=np.array([0.0, np.inf, 0.0])), t_arrival_s=1.0)
    core.on_mocap(Pose(0.99), t_arrival_s=math.nan)
    assert core.counters["mocap_rejected_nonfinite"] == 3
    core.after_command()
    assert core.counters["mocap_initialized"] == 0 and core._t_mocap == -math.inf  # nothing fused
    core.on_mocap(Pose(0.99), t_arrival_s=1.003)
    core.after_command()
    assert core.counters["mocap_initialized"] == 1 and core._t_mocap == 1.003  # aged from arrival


def test_a_future_stamped_pose_does_not_blind_the_mocap_failsafe(setup):
    """One pose stamped +1000 s, then an outage: HOLD within mocap_timeout_s + one tick of the
    arrival of the last pose the estimator took (poses aged from their arrival)."""
    core, plant = make(setup)
    on_mocap = core.on_mocap
    last = {"arrival": -math.inf}
    injected = []

    def with_arrival(m, t_arrival_s=None):
        if m.t_arrival_s >= 3.6:
            return  # the outage
        if m.t_arrival_s >= 3.5 and not injected:
            injected.append(m)
            on_mocap(dataclasses.replace(m, t_capture_s=m.t_capture_s + 1000.0), m.t_arrival_s)
        on_mocap(m, m.t_arrival_s)
        last["arrival"] = m.t_arrival_s

    core.on_mocap = with_arrival
    flight = fly_core(core, plant, 4.3, on_tick=Pilot(hover_s=10.0))
    assert injected and State.HOLD in states(flight)
    t_hold = first(flight, State.HOLD)
    timeout = core.options.failsafe.mocap_timeout_s
    assert last["arrival"] + timeout < t_hold <= last["arrival"] + timeout + DT + 1e-9
    assert core.counters["mocap_rejected_time"] == 1
    assert core.active_causes() == {"mocap_lost"}


# -- the clock: FC link lost --------------------------------------------------------------------
def frame(t, armed=None, plant=None):
    eta = np.zeros(2) if plant is None else plant.state.q[7:9]
    return SensorSample.at(t, np.zeros(3), np.array([0.0, 0.0, 9.81]), np.zeros(4), eta, fc_armed=armed)


def test_watch_without_frames_hands_over_to_the_fc_within_the_imu_timeout(setup):
    core, plant = make(setup)
    flight = fly_core(core, plant, 3.6, on_tick=Pilot(hover_s=10.0))
    assert flight.states[-1][1] is State.HOVER
    t_last = core._t_last_tick
    timeout = core.options.failsafe.imu_timeout_s
    t_fs, events = None, []
    for k in range(1, 200):  # the runtime's clock every millisecond, no frame
        t = t_last + 1e-3 * k
        new = core.watch(t)
        events += new
        if core.sm.state is State.FC_FAILSAFE:
            t_fs = t
            break
        assert not new
    assert t_fs is not None and timeout < t_fs - t_last <= timeout + 1e-3 + 1e-9
    assert [e.severity for e in events] == [Severity.CRITICAL] and "IMU lost" in events[0].text
    assert core.active_causes() == {"fc_link"}
    # frames again, the FC still armed (its own failsafe flying): no command, no repeat of the event
    out = core.tick(frame(t_fs + 0.01, armed=True, plant=plant))
    assert out.state is State.FC_FAILSAFE and out.rotor_speed_cmd_rad_s is None and out.joint_cmd_rad is None
    assert not out.events
    # the FC landed and disarmed
    out = core.tick(frame(t_fs + 0.012, armed=False, plant=plant))
    assert out.state is State.DISARMED
    assert out.events and "flight controller landed and disarmed" in out.events[-1].text


def test_watch_never_raises_and_ignores_a_non_finite_clock(setup):
    core, _ = make(setup)
    assert core.watch(math.nan) == [] and core.watch(math.inf) == []
    assert core.sm.state is State.BOOT


def test_a_frame_time_going_back_is_not_ticked_on(setup):
    core, plant = make(setup)
    fly_core(core, plant, 3.6, on_tick=Pilot(hover_s=10.0))
    assert core.sm.state is State.HOVER
    out = core.tick(frame(0.0, plant=plant))  # an FC reboot's first frame
    assert out.rotor_speed_cmd_rad_s is None and core.counters["frames_rejected_time"] == 1
    assert core.sm.state is State.HOVER


def test_fc_link_fault_in_flight_stops_commanding(setup):
    core, plant = make(setup)
    fly_core(core, plant, 3.6, on_tick=Pilot(hover_s=10.0))
    core.fc_link_fault(3.6, "FC sample clock reset")
    assert core.sm.state is State.FC_FAILSAFE
    assert "FC sample clock reset" in core.sm.events[-1].text
    out = core.tick(frame(0.002, armed=True, plant=plant))  # the rebooted FC's clock
    assert out.rotor_speed_cmd_rad_s is None and out.state is State.FC_FAILSAFE
    out = core.tick(frame(0.004, armed=False, plant=plant))
    assert out.state is State.DISARMED


def test_fc_link_fault_on_the_ground_restarts_on_the_new_clock(setup):
    core, plant = make(setup)
    fly_core(core, plant, 1.0)
    assert core.sm.state is State.READY
    core.fc_link_fault(1.0, "FC sample clock reset")
    assert core.sm.state is State.BOOT and not core.ekf.initialized
    # the FC's clock starts again from 0: the core comes back to READY on it
    _, plant2 = make(setup, seed=2)
    flight = fly_core(core, plant2, 1.0)
    assert states(flight)[-3:] == [State.BOOT, State.SENSORS_ALIVE, State.READY]
    assert core.counters["frames_rejected_time"] == 0


# -- landing -------------------------------------------------------------------------------------
def test_landing_touches_down_spins_down_and_disarms_at_low_thrust(setup):
    core, plant = make(setup)
    flight = fly_core(core, plant, 8.0, on_tick=Pilot(hover_s=0.5, fly_trajectory=False))
    assert states(flight)[-3:] == [State.LAND, State.TOUCHDOWN, State.DISARMED]
    rec = flight.record.arrays()
    t, w = rec["t_s"], rec["rotor_cmd_rad_s"]
    t_td, t_dis = first(flight, State.TOUCHDOWN), first(flight, State.DISARMED)
    assert t_dis - t_td == pytest.approx(core.options.mission.spindown_s, abs=DT + 1e-9)
    spin = (t >= t_td) & (t < t_dis)
    thrust = np.sum(w[spin] ** 2, axis=1)
    assert np.all(np.diff(thrust) <= 1e-6)  # the ramp only goes down
    hover = float(np.sum(core._w_hover**2))
    assert thrust[0] > 0.7 * hover  # it started from flight thrust
    assert thrust[-1] < 0.3 * hover  # the command the FC sees when asked to disarm
    # down on the gear, level, and the landed check saw it
    i = np.searchsorted(t, t_td)
    assert rec["p_b_world_m"][i, 2] == pytest.approx(core.options.mission.ground_z_m, abs=0.015)
    assert tilt_deg(rec["q_IB_wxyz"][i]) < core.options.mission.landed_max_tilt_deg
    assert not core.active_causes()


# -- crash ---------------------------------------------------------------------------------------
def test_a_flip_is_a_crash_motors_stopped_within_the_tick(setup):
    """Rotor 0 fails in hover: the vehicle flips. The first tick whose estimate is tilted beyond
    crash_tilt_deg is CRASHED with every rotor command 0 and stop_motors; CRASHED stays, is
    never reported as landed, and only the operator's disarm ends it."""
    core, plant = make(setup)
    step = plant.step
    t_fault = 3.6

    def failing_rotor(rotor_cmd, joint_cmd, dt_s):
        if plant.state.t_s >= t_fault:
            rotor_cmd = np.array(rotor_cmd, dtype=float)
            rotor_cmd[0] = 0.0
        return step(rotor_cmd, joint_cmd, dt_s=dt_s)

    plant.step = failing_rotor
    seen = []
    pilot = Pilot(hover_s=10.0)

    def on_tick(t, out):
        seen.append((t, out.state, tilt_deg(out.q_est[3:7]), out.rotor_speed_cmd_rad_s, out.stop_motors))
        return pilot(t, out)

    flight = fly_core(core, plant, 4.6, on_tick=on_tick)
    limit = core.options.failsafe.crash_tilt_deg
    k = next(i for i, s in enumerate(seen) if s[2] > limit)  # the first tick estimated beyond the limit
    t, state, _, rotors, stop = seen[k]
    assert t > t_fault and state is State.CRASHED and stop and np.all(rotors == 0.0)
    assert seen[k - 1][1] is not State.CRASHED
    assert all(s[1] is State.CRASHED and np.all(s[3] == 0.0) and s[4] for s in seen[k:])
    crash_events = [e for e in flight.events if "crash" in e.text]
    assert len(crash_events) == 1 and crash_events[0].severity is Severity.EMERGENCY
    assert not any("landed" in e.text for e in flight.events)
    assert core.active_causes() == {"crash"}
    assert not core.command(4.6, Command.LAND)[0]
    assert core.command(4.6, Command.DISARM)[0] and core.sm.state is State.DISARMED


# -- sustained deadline misses -------------------------------------------------------------------
@pytest.mark.parametrize("miss_every", [2, 5])
def test_sustained_deadline_misses_land(setup, miss_every):
    """Half the ticks missed from t0 on: LAND once the window (0.5 s) is covered, one CRITICAL
    event. A fifth of them (under the 30 % limit): it keeps hovering."""
    core, plant = make(setup)
    pilot = Pilot(hover_s=10.0)
    t0 = 3.4
    n = [0]

    def on_tick(t, out):
        if t >= t0:
            core.record_deadline(t, n[0] % miss_every == 0)
            n[0] += 1
        return pilot(t, out)

    flight = fly_core(core, plant, 4.2, on_tick=on_tick)
    window = core.options.failsafe.deadline_window_s
    landing = [e for e in flight.events if "missed their deadline" in e.text]
    if miss_every == 2:
        t_land = first(flight, State.LAND)
        assert t0 + window <= t_land <= t0 + window + 2 * DT + 1e-9
        assert len(landing) == 1 and landing[0].severity is Severity.CRITICAL
        assert "deadline_sustained" in core.active_causes()
    else:
        assert not landing and core.sm.state is State.HOVER


def test_deadline_window_counts_only_the_last_window():
    w = _DeadlineWindow(0.5)
    for k in range(250):  # 0.5 s all missed
        w.record(k * DT, True)
    assert w.fraction(0.5) == 1.0
    f = 1.0
    for k in range(250, 750):  # then 1 s on time: the misses leave the window
        f = w.record(k * DT, False)
    assert f == 0.0
    assert w.record(0.0, True) == 0.0  # the clock went back: starts again, window not covered yet
