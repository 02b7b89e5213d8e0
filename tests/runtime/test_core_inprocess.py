"""The companion core flying the SITL plant on its noisy sensors (EKF in the loop), in one
process: the nominal flight sequence and every failsafe the core owns, each ending landed or
held, with every event recorded."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dsam_companion.config import ParameterWarning, load_controller, load_vehicle
from dsam_companion.config.estimation import load_estimation
from dsam_companion.config.sitl import load_sitl
from dsam_companion.reference import build_reference, eight, hover
from dsam_companion.runtime.core import CompanionCore, CoreOptions
from dsam_companion.runtime.statemachine import Command, Severity, State
from experiments.core_loop import fly_core
from sitl.plant import Plant

START_Z = 0.5  # EE height of the test trajectories: a short climb


@pytest.fixture(scope="module")
def setup():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        v = load_vehicle("sim_nominal")
    c = load_controller("sim")
    e = load_estimation("default")
    s = load_sitl("ground")
    gains = (c.arm_model.kp_arm_per_s2, c.arm_model.kd_arm_per_s)
    trajectories = {
        "eight": build_reference(
            eight(center_world_m=(0, 0, START_Z), amplitude_m=0.4, duration_s=5.0, ramp_s=1.5, t_start_s=0.2),
            v,
            5.5,
            arm_model_gains=gains,
        ),
        "hover": build_reference(hover(p_e_world_m=(0, 0, START_Z)), v, 1.0, arm_model_gains=gains),
    }
    return v, c, e, s, trajectories


def make(setup, traj="hover", sitl=None, seed=1, **opts):
    v, c, e, s, trajectories = setup
    core = CompanionCore(
        v,
        c,
        e,
        trajectories[traj],
        CoreOptions(scheme=opts.pop("scheme", "nmpc-ff-cindi"), nmpc_kwargs={"deadline_s": math.inf}, **opts),
    )
    plant = Plant(v, sitl or s, seed=seed)
    x0 = core.mission.ground_state()
    plant.reset(np.r_[x0[0:3], x0[6:10], x0[13:15]], np.zeros(8), np.zeros(4))
    return core, plant


class Pilot:
    """Arms when ready, takes off, starts the trajectory after ``hover_s``, lands after the
    trajectory (and ``hover_s`` more): what an operator does from the ground station."""

    def __init__(self, hover_s: float = 0.5, fly_trajectory: bool = True, land: bool = True):
        self.hover_s, self.fly_trajectory, self.land = hover_s, fly_trajectory, land
        self.hover_since = None
        self.flown = False

    def __call__(self, t, out):
        if out.state is State.READY:
            return [(t, Command.ARM)]
        if out.state is State.ARMED:
            return [(t, Command.TAKEOFF)]
        if out.state is State.TRAJECTORY:
            self.flown = True
        if out.state is State.HOVER:
            self.hover_since = t if self.hover_since is None else self.hover_since
            if t - self.hover_since >= self.hover_s:
                self.hover_since = None
                if self.fly_trajectory and not self.flown:
                    return [(t, Command.START)]
                if self.land:
                    return [(t, Command.LAND)]
        return None


def states(flight):
    return [s for _, s in flight.states]


def test_nominal_flight_sequence_on_noisy_sensors(setup):
    core, plant = make(setup, "eight")
    flight = fly_core(core, plant, 16.0, on_tick=Pilot())
    assert states(flight) == [
        State.BOOT,
        State.SENSORS_ALIVE,
        State.READY,
        State.ARMED,
        State.TAKEOFF,
        State.HOVER,
        State.TRAJECTORY,
        State.HOVER,
        State.LAND,
        State.TOUCHDOWN,
        State.DISARMED,
    ]
    rec = flight.record.arrays()
    t = rec["t_s"]
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    t_hover = next(tt for tt, s in flight.states if s is State.HOVER)
    t_traj = next(tt for tt, s in flight.states if s is State.TRAJECTORY)
    assert e[(t > t_hover + 0.3) & (t < t_traj)].max() < 0.02  # hover on the EKF within 2 cm
    assert e[(t > t_traj) & (t < t_traj + 5.0)].max() < 0.15  # a 0.4 m eight
    # landed on the gear and disarmed: rotors stopped, at rest on the floor
    assert rec["p_b_world_m"][-1, 2] == pytest.approx(0.08, abs=0.01)
    assert np.all(rec["rotor_cmd_rad_s"][-1] == 0.0)
    assert core.dropped_commands == 0


def eight_error(flight) -> np.ndarray:
    rec = flight.record.arrays()
    t = rec["t_s"]
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    t_traj = next(tt for tt, s in flight.states if s is State.TRAJECTORY)
    return e[(t > t_traj) & (t < t_traj + 5.0)]


@pytest.mark.parametrize("scheme", ["nmpc-ff-indi", "nmpc-ff-cindi"])
def test_eight_with_the_real_time_delays(setup, scheme):
    """As the companion flies in real time: the plan flown two ticks after its solve's tick (the
    step runs on the worker thread beside the next tick; x0 predicted) and each command reaching
    the plant one inner period late. The EE RMSE stays within 2 cm on the 0.4 m eight, as
    without either delay. (Before the rotor-speed synchronisation delay, the INDI schemes lost
    the eight with a one-tick command delay alone: RMSE 5.6 cm, 27 % of ticks saturated.)"""
    errors = {}
    for delays in ((1, 0), (2, 1)):
        core, plant = make(setup, "eight", scheme=scheme, nmpc_plan_delay_ticks=delays[0])
        flight = fly_core(core, plant, 12.0, on_tick=Pilot(land=False), command_delay_ticks=delays[1])
        e = eight_error(flight)
        errors[delays] = float(np.sqrt(np.mean(e**2)))
        assert e.max() < 0.05, (delays, e.max())
    assert errors[(2, 1)] < 0.02, errors
    assert errors[(2, 1)] < 2.0 * errors[(1, 0)] + 0.005, errors


def test_mocap_loss_holds_on_the_imu_and_recovers(setup):
    core, plant = make(setup)
    lost = (3.6, 4.4)  # 0.8 s of no mocap while hovering

    def mocap_ok(m):
        return not (lost[0] <= m.t_arrival_s < lost[1])

    flight = fly_core(core, plant, 5.5, on_tick=Pilot(hover_s=10.0), mocap_filter=mocap_ok)
    assert State.HOLD in states(flight)
    t_hold = next(tt for tt, s in flight.states if s is State.HOLD)
    # mocap_timeout_s = 0.5 s after the last pose that arrived (captured ~10-20 ms before arrival)
    assert lost[0] + 0.5 - 0.03 <= t_hold <= lost[0] + 0.5 + 0.01
    assert flight.state_at(5.4) is State.HOVER  # mocap back: hovering again
    rec = flight.record.arrays()
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    sel = (rec["t_s"] > lost[0]) & (rec["t_s"] < lost[1] + 0.5)
    assert e[sel].max() < 0.05  # held on the IMU alone without drifting away
    assert any("mocap lost" in ev.text and ev.severity is Severity.WARNING for ev in flight.events)


def test_mocap_loss_beyond_the_hold_timeout_lands(setup):
    core, plant = make(setup)

    def mocap_ok(m):
        return m.t_arrival_s < 3.6

    flight = fly_core(core, plant, 10.0, on_tick=Pilot(hover_s=10.0), mocap_filter=mocap_ok)
    assert states(flight)[-4:] == [State.HOLD, State.LAND, State.TOUCHDOWN, State.DISARMED]
    rec = flight.record.arrays()
    assert rec["p_b_world_m"][-1, 2] == pytest.approx(0.08, abs=0.02)  # down on the gear
    x0 = core.mission.ground_state()
    assert np.linalg.norm(rec["p_b_world_m"][-1, 0:2] - x0[0:2]) < 0.15  # IMU-only drift while landing
    assert any(ev.severity is Severity.CRITICAL and "landing" in ev.text for ev in flight.events)


def test_operator_abort_lands(setup):
    core, plant = make(setup, "eight")
    pilot = Pilot(hover_s=0.3, land=False)

    def on_tick(t, out):
        if out.state is State.TRAJECTORY and t > 5.0:
            return [(t, Command.ABORT)]
        return pilot(t, out)

    flight = fly_core(core, plant, 10.0, on_tick=on_tick)
    assert states(flight)[-4:] == [State.TRAJECTORY, State.LAND, State.TOUCHDOWN, State.DISARMED]
    assert any("operator abort" in ev.text for ev in flight.events)
    assert flight.record.arrays()["p_b_world_m"][-1, 2] == pytest.approx(0.08, abs=0.01)


def test_estimator_divergence_lands(setup):
    core, plant = make(setup)
    real_output = core.ekf.output

    def sick_output():
        out = real_output()
        if out.t_s > 4.0:
            import dataclasses

            return dataclasses.replace(out, healthy=False)
        return out

    core.ekf.output = sick_output
    flight = fly_core(core, plant, 4.5, on_tick=Pilot(hover_s=10.0))
    assert states(flight)[-2:] == [State.HOVER, State.LAND]
    assert any("estimator diverged" in ev.text for ev in flight.events)


def test_non_finite_command_is_never_sent(setup):
    core, plant = make(setup)
    real_tick = core.scheme.tick

    def nan_tick(t, ci):
        cmd = real_tick(t, ci)
        if 3.5 < t < 3.6:
            import dataclasses

            return dataclasses.replace(cmd, rotor_speeds_rad_s=np.full(4, np.nan))
        return cmd

    core.scheme.tick = nan_tick
    flight = fly_core(core, plant, 4.5, on_tick=Pilot(hover_s=10.0))
    rec = flight.record.arrays()
    assert np.all(np.isfinite(rec["rotor_cmd_rad_s"]))
    ticks = np.arange(0, 4.5, 0.002)
    assert core.dropped_commands == int(np.sum((ticks > 3.5) & (ticks < 3.6)))  # every tick of the window
    assert flight.state_at(4.4) is State.HOVER  # and the vehicle kept flying
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    assert e[rec["t_s"] > 4.0].max() < 0.05
    assert any("non-finite command" in ev.text for ev in flight.events)


def test_takeoff_refused_away_from_the_start(setup):
    v, c, e, s, trajectories = setup
    core, plant = make(setup)
    x0 = core.mission.ground_state()
    plant.reset(np.r_[x0[0:2] + [0.5, 0.0], x0[2], x0[6:10], x0[13:15]], np.zeros(8), np.zeros(4))
    answers = []

    def on_tick(t, out):
        if out.state is State.READY:
            return [(t, Command.ARM)]
        if out.state is State.ARMED and not answers:
            answers.append(core.command(t, Command.TAKEOFF))
        return None

    flight = fly_core(core, plant, 1.0, on_tick=on_tick)
    assert answers and not answers[0][0] and "from the trajectory's start" in answers[0][1]
    assert states(flight)[-1] is State.ARMED


def test_nmpc_failure_takes_the_fallback_from_the_next_command_on(setup):
    """The solve runs after the tick's command (nmpc_after_command): a failed or late solve never
    reaches the rotors; the next tick already flies its fallback plan (shifted, then hover)."""
    core, plant = make(setup)
    assert core.scheme.nmpc_after_command
    nmpc = core.scheme.nmpc
    flight_box = {}

    def on_tick(t, out):
        if 3.5 < t < 3.56:
            nmpc.deadline_s = 0.0  # every solve is late: shifted plan, then hover
        else:
            nmpc.deadline_s = math.inf
        flight_box.setdefault("fallback", []).append((t, out.nmpc_solved, out.nmpc_ok))
        return Pilot.__call__(pilot, t, out)

    pilot = Pilot(hover_s=10.0)
    flight = fly_core(core, plant, 4.5, on_tick=on_tick)
    assert any(solved and not ok for t, solved, ok in flight_box["fallback"] if 3.5 < t < 3.6)
    assert any("NMPC fallback" in ev.text for ev in flight.events)
    rec = flight.record.arrays()
    e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    assert e[rec["t_s"] > 4.0].max() < 0.03
    assert flight.state_at(4.4) is State.HOVER


def test_sensor_noise_preset_is_what_the_estimator_expects(setup):
    """The EKF's noise beliefs match the SITL's default sensors (the tests above rely on it)."""
    v, c, e, s, _ = setup
    assert e.imu.gyro_noise_density_rad_s_sqrt_hz == s.imu.gyro_noise_density_rad_s_sqrt_hz
    assert e.imu.accel_noise_density_mps2_sqrt_hz == s.imu.accel_noise_density_mps2_sqrt_hz


def test_loop_collector_collects_only_when_stepped_and_restores_the_collector():
    import gc

    from dsam_companion.runtime.companion import LoopCollector

    class Node:
        def __init__(self):
            self.me = self  # a reference cycle: only the cyclic collector frees it

    was = gc.isenabled()
    collector = LoopCollector(gen0=100)
    collector.start()
    try:
        assert not gc.isenabled()
        for _ in range(500):
            Node()
        assert gc.get_count()[0] >= 500  # nothing collected them automatically
        collector.step(flying=True)
        assert collector.collections[0] == 1 and gc.get_count()[0] < 100
        gc.collect(0)  # (nine more young collections make the middle generation due)
        for _ in range(9):
            gc.collect(0)
        collector.step(flying=True)
        assert collector.collections[1] == 1
    finally:
        collector.stop()
    assert gc.isenabled() == was
