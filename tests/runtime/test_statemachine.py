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


def test_events_are_bounded_and_counted():
    from dsam_companion.runtime.statemachine import EVENTS_KEPT

    sm = StateMachine()
    for k in range(3 * EVENTS_KEPT):
        sm.report(0.001 * k, Severity.INFO, f"event {k}")
    assert len(sm.events) == EVENTS_KEPT and sm.events_total == 3 * EVENTS_KEPT
    assert sm.events[-1].text == f"event {3 * EVENTS_KEPT - 1}"
    seen = sm.events_total
    sm.report(1.0, Severity.INFO, "new")
    assert [e.text for e in sm.events_since(seen)] == ["new"]
    assert sm.events_since(sm.events_total) == []
    # more new events than are kept: the newest kept ones
    assert len(sm.events_since(0)) == EVENTS_KEPT


@pytest.mark.parametrize("state", [State.HOVER, State.TRAJECTORY, State.TOUCHDOWN])
def test_tilt_beyond_the_limit_is_a_crash_and_terminal(state):
    sm = flying_sm(State.TRAJECTORY if state is State.TRAJECTORY else State.HOVER)
    if state is State.TOUCHDOWN:
        sm.command(3.0, Command.LAND)
        sm.update(4.0, OK, landed=True)
        assert sm.state is State.TOUCHDOWN
    sm.update(4.1, Health(0.002, 0.01, 0.01, True, tilt_deg=59.0))
    assert sm.state is state
    sm.update(4.2, Health(0.002, 0.01, 0.01, True, tilt_deg=61.0))
    assert sm.state is State.CRASHED and sm.events[-1].severity is Severity.EMERGENCY
    assert sm.sends_commands and sm.armed and sm.active_causes(OK) == {"crash"}
    # terminal: level again, landed, spun down, IMU lost: nothing moves it
    sm.update(5.0, Health(1.0, 0.01, 0.01, True), landed=True, spun_down=True)
    assert sm.state is State.CRASHED
    for cmd in (Command.LAND, Command.ABORT, Command.ARM, Command.TAKEOFF):
        assert not sm.command(5.1, cmd)[0]
    assert sm.command(5.2, Command.DISARM)[0] and sm.state is State.DISARMED
    assert not any("landed" in e.text for e in sm.events)


def test_landing_goes_through_touchdown_and_never_disarms_while_spinning():
    sm = flying_sm()
    sm.command(3.0, Command.LAND)
    sm.update(3.5, OK, spun_down=True)  # not down yet: stays landing
    assert sm.state is State.LAND
    sm.update(4.0, OK, landed=True)
    assert sm.state is State.TOUCHDOWN
    assert not sm.command(4.1, Command.DISARM)[0]
    sm.update(5.0, OK, spun_down=True)
    assert sm.state is State.DISARMED


def test_fc_failsafe_ends_when_the_fc_reports_disarmed():
    sm = flying_sm()
    sm.update(4.0, Health(0.2, 0.01, 0.01, True))
    assert sm.state is State.FC_FAILSAFE and sm.active_causes(None) == {"fc_link"}
    sm.update(5.0, Health(0.002, 0.01, 0.01, True, fc_armed=None))
    sm.update(5.1, Health(0.002, 0.01, 0.01, True, fc_armed=True))
    assert sm.state is State.FC_FAILSAFE  # frames back, the FC still flying its failsafe
    sm.update(5.2, Health(0.002, 0.01, 0.01, True, fc_armed=False))
    assert sm.state is State.DISARMED and "flight controller landed and disarmed" in sm.events[-1].text


def test_fc_link_fault_armed_hands_over_on_the_ground_restarts():
    sm = flying_sm()
    assert not sm.fc_link_fault(4.0, "FC clock reset")
    assert sm.state is State.FC_FAILSAFE and "FC clock reset" in sm.events[-1].text
    sm = StateMachine()
    sm.update(0.0, OK)
    sm.update(0.1, OK)
    assert sm.state is State.READY
    assert sm.fc_link_fault(0.2, "FC clock reset") and sm.state is State.BOOT
    sm.update(0.0, OK)  # the new clock
    sm.update(0.01, OK)
    assert sm.state is State.READY


def test_sustained_deadline_misses_land_once():
    sm = flying_sm(State.TRAJECTORY)
    sm.update(4.0, Health(0.002, 0.01, 0.01, True, deadline_miss_fraction=0.3))
    assert sm.state is State.TRAJECTORY
    sm.update(4.1, Health(0.002, 0.01, 0.01, True, deadline_miss_fraction=0.31))
    assert sm.state is State.LAND and sm.events[-1].severity is Severity.CRITICAL
    n = sm.events_total
    sm.update(4.2, Health(0.002, 0.01, 0.01, True, deadline_miss_fraction=0.9))
    assert sm.state is State.LAND and sm.events_total == n
    assert "deadline_sustained" in sm.active_causes(Health(0.002, 0.01, 0.01, True))


def test_active_causes_name_the_conditions_in_force():
    sm = flying_sm()
    assert sm.active_causes(OK) == set()
    h = Health(0.002, 0.6, 0.01, True, tracking_error_m=0.6, deadline_miss_fraction=0.5)
    assert sm.active_causes(h) == {"mocap_lost", "tracking_error", "deadline_sustained"}
    sm.update(4.0, NO_MOCAP)
    assert sm.state is State.HOLD and sm.active_causes(OK) == {"mocap_lost"}  # latched by the hold
    sm.update(4.1, OK)
    assert sm.state is State.HOVER and sm.active_causes(OK) == set()


def test_nmpc_failing_in_a_row_lands_after_its_limit_and_not_before():
    from dsam_companion.runtime.statemachine import FailsafeTimeouts, Health, State, StateMachine

    sm = StateMachine(FailsafeTimeouts(nmpc_failure_land_s=0.5))
    sm.state = State.HOVER
    h = Health(imu_age_s=0.0, mocap_age_s=0.0, joints_age_s=0.0, estimator_converged=True)
    h.nmpc_failing_s = 0.49
    assert sm.update(1.0, h) is State.HOVER and "nmpc_failure" in sm.active_causes(h)
    h.nmpc_failing_s = 0.51
    assert sm.update(1.02, h) is State.LAND and sm.cause == "nmpc_failure"
    assert "NMPC failing" in sm.events[-1].text
