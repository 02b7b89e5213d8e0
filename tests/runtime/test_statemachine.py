"""The flight state machine: nominal sequence, arming rules, every failsafe transition."""

from __future__ import annotations

import math

import pytest

from dsam_companion.runtime.statemachine import (
    Command,
    FailsafeTimeouts,
    Health,
    Severity,
    State,
    StateMachine,
)

OK = Health(imu_age_s=0.002, mocap_age_s=0.01, joints_age_s=0.01, estimator_converged=True)
NO_MOCAP = Health(imu_age_s=0.002, mocap_age_s=math.inf, joints_age_s=0.01, estimator_converged=True)


def flying_sm(state=State.HOVER) -> StateMachine:
    sm = StateMachine()
    sm.update(0.0, OK)
    sm.update(0.1, OK)
    assert sm.state is State.READY
    assert sm.command(0.2, Command.ARM)[0]
    assert sm.command(0.3, Command.TAKEOFF)[0]
    sm.update(2.0, OK, takeoff_done=True)
    assert sm.state is State.HOVER
    if state is State.TRAJECTORY:
        assert sm.command(2.1, Command.START)[0]
    return sm


def test_nominal_sequence():
    sm = flying_sm(State.TRAJECTORY)
    assert sm.state is State.TRAJECTORY and sm.flying
    sm.update(10.0, OK, trajectory_done=True)
    assert sm.state is State.HOVER
    assert sm.command(10.5, Command.LAND)[0] and sm.state is State.LAND
    sm.update(12.0, OK, landed=True)
    assert sm.state is State.TOUCHDOWN and sm.sends_commands
    sm.update(12.5, OK)
    assert sm.state is State.TOUCHDOWN
    sm.update(13.0, OK, spun_down=True)
    assert sm.state is State.DISARMED and not sm.sends_commands
    texts = [e.text for e in sm.events]
    assert any("ready to arm" in t for t in texts) and any("landed" in t for t in texts)


def test_boot_waits_for_every_sensor_and_the_estimator():
    sm = StateMachine()
    sm.update(0.0, Health(0.002, math.inf, 0.01, False))
    assert sm.state is State.BOOT
    sm.update(0.1, Health(0.002, 0.01, 0.01, False))
    assert sm.state is State.SENSORS_ALIVE
    ok, why = sm.command(0.15, Command.ARM)
    assert not ok and "ready" in why and sm.state is State.SENSORS_ALIVE
    sm.update(0.2, OK)
    assert sm.state is State.READY


def test_arming_only_on_command_and_never_disarm_in_flight():
    sm = StateMachine()
    for k in range(20):
        sm.update(0.1 * k, OK)
    assert sm.state is State.READY  # converged estimator does not arm by itself
    sm = flying_sm()
    ok, why = sm.command(3.0, Command.DISARM)
    assert not ok and "in flight" in why and sm.state is State.HOVER
    ok, _ = sm.command(3.0, Command.START)
    assert ok
    ok, _ = sm.command(3.1, Command.TAKEOFF)
    assert not ok


def test_mocap_loss_holds_then_recovers():
    sm = flying_sm(State.TRAJECTORY)
    sm.update(5.0, Health(0.002, 0.4, 0.01, True))
    assert sm.state is State.TRAJECTORY
    sm.update(5.1, Health(0.002, 0.6, 0.01, True))
    assert sm.state is State.HOLD
    assert sm.events[-1].severity is Severity.WARNING
    sm.update(6.0, OK)
    assert sm.state is State.HOVER


def test_mocap_loss_beyond_hold_timeout_lands():
    sm = flying_sm()
    sm.update(5.0, NO_MOCAP)
    assert sm.state is State.HOLD
    sm.update(6.9, NO_MOCAP)
    assert sm.state is State.HOLD
    sm.update(7.01, NO_MOCAP)
    assert sm.state is State.LAND and sm.events[-1].severity is Severity.CRITICAL


def test_estimator_divergence_lands():
    sm = flying_sm(State.TRAJECTORY)
    sm.update(4.0, Health(0.002, 0.01, 0.01, True, estimator_diverged=True))
    assert sm.state is State.LAND and "diverged" in sm.events[-1].text


def test_imu_loss_hands_over_to_the_flight_controller():
    sm = flying_sm()
    sm.update(4.0, Health(0.2, 0.01, 0.01, True))
    assert sm.state is State.FC_FAILSAFE and not sm.sends_commands


@pytest.mark.parametrize("state", [State.HOVER, State.TRAJECTORY])
def test_operator_abort_lands(state):
    sm = flying_sm(state)
    ok, _ = sm.command(4.0, Command.ABORT)
    assert ok and sm.state is State.LAND


def test_custom_timeouts():
    sm = StateMachine(FailsafeTimeouts(mocap_timeout_s=0.1))
    sm.update(0.0, OK)
    sm.update(0.0, OK)
    sm.command(0.0, Command.ARM)
    sm.command(0.0, Command.TAKEOFF)
    sm.update(0.5, Health(0.002, 0.15, 0.01, True))
    assert sm.state is State.HOLD


def test_a_vehicle_that_does_not_follow_its_reference_lands():
    sm = flying_sm()
    sm.update(4.0, Health(0.002, 0.01, 0.01, True, tracking_error_m=0.3))
    assert sm.state is State.HOVER
    sm.update(4.1, Health(0.002, 0.01, 0.01, True, tracking_error_m=0.6))
    assert sm.state is State.LAND and "from its reference" in sm.events[-1].text
