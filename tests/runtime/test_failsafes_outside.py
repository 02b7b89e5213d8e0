"""Issue 14: every failsafe fires within its stated time after its cause, measured from outside.

Four real-time loopback flights (``tools/failsafe_times.py``: SITL and companion as processes
on free ports, our own ground station recording the receive time of each STATUSTEXT; causes
timed by the SITL's own tlog and truth log, or by the wall time this process acted):

1. a future-stamped mocap pose, then a 1 s mocap outage: HOLD, then HOVER when the poses
   return; then the operator's abort: LAND -> TOUCHDOWN -> DISARMED, the FC accepting the disarm;
2. a 2.7 s mocap outage: HOLD, LAND after the hold timeout; NMPC failure injected in the landing
   (the fallback reported); a 2 N m torque pulse flips it: CRASHED, the FC's motors commanded to 0
   and disarmed;
3. one NaN rotor command (replaced, never on the wire to the FC); a horizontal force pulse:
   tracking error -> LAND (limit lowered, see ``TRACKING_LIMIT_M``); the SITL SIGKILLed:
   FC_FAILSAFE.

4. the estimator reports itself unhealthy (``[fault_injection]``: no outside cause isolates it,
   a mocap outage lands the vehicle long before the filter's uncertainty passes its limit):
   LAND -> TOUCHDOWN -> DISARMED.
Each bound is the statemachine docstring's reaction time plus what lies outside the companion
(mocap latency, frame period, the command's loop iteration) and ``OUTSIDE_S`` (10 ms) for the
measurement itself. About 50-60 s of wall time.

The suite runs beside other tests on a 2-core machine, where a real-time process can be
descheduled for tens of milliseconds: here each reaction must come, in order, no earlier than
its cause allows and no later than its bound plus ``SCHED_SLACK_S``. The bounds themselves are
measured, on a machine left to the flight, by ``python tools/failsafe_times.py`` (exit 1 on a
bound missed), as speed is measured by the benchmarks.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from dsam_companion.runtime.statemachine import State

# real-time flights share one test worker (pyproject: --dist loadgroup): on a 2-core machine two
# of them at once, beside the other worker's tests, starve each other's control loops
pytestmark = pytest.mark.xdist_group("realtime")


_PATH = Path(__file__).resolve().parents[2] / "tools" / "failsafe_times.py"
_spec = importlib.util.spec_from_file_location("failsafe_times", _PATH)
ft = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("failsafe_times", ft)
_spec.loader.exec_module(ft)


def _fly(k: int, tmp_path):
    """Flight ``k`` of ``tools/failsafe_times.py``, flown by its test (a failed real-time test
    is flown again, tests/conftest.py)."""
    return ft.FLIGHTS[k](tmp_path / f"flight{k}")


def _rows(res) -> dict[str, object]:
    return {r.reaction + " <- " + r.cause: r for r in res.rows}


SCHED_SLACK_S = 0.1  # what a loaded CI machine may add to a reaction (see the module doc)


def _assert_rows(res, n: int) -> None:
    assert not res.problems, res.problems
    assert len(res.rows) == n, [r.cause for r in res.rows]
    bad = [
        (r.cause, r.measured_s, r.bound_s)
        for r in res.rows
        if r.bound_s is not None
        and not (r.measured_s is not None and -ft.OUTSIDE_S <= r.measured_s <= r.bound_s + SCHED_SLACK_S)
    ]
    assert not bad, (
        f"reactions outside their bounds (cause, measured s, bound s): {bad}\n{ft.table(res.rows)}"
    )


def test_mocap_loss_and_return_then_operator_abort_lands_and_disarms(tmp_path):
    res = _fly(1, tmp_path)
    _assert_rows(res, 3)
    c = res.checks
    assert c["future_stamped_poses_sent"] == 1  # the SITL sent it; the mocap failsafe still fired
    assert c["mocap_flag"]  # DSAM_CONTROLLER_STATUS.failsafe_flags carried MOCAP_LOST
    r = {row.reaction: row for row in res.rows}
    assert r["HOLD (STATUSTEXT)"].measured_s >= 0.5 - 0.01  # not before mocap_timeout_s either
    # abort: land, touch down, disarm -- and the FC accepted the companion's disarm (its own
    # command-timeout failsafe never ran)
    assert c["after_abort"] == ["land", "touchdown", "disarmed"]
    assert c["fc_armed_last"] == 0.0
    assert c["fc_failsafe_ever"] is False
    assert c["fc_disarms"] == 1 and c["fc_disarms_refused"] == 0


def test_hold_timeout_lands_nmpc_failure_reported_crash_stops_motors(tmp_path):
    res = _fly(2, tmp_path)
    _assert_rows(res, 4)
    c = res.checks
    assert c["mocap_flag"] and c["nmpc_flag"] and c["crash_flag"]
    assert 2.0 - 0.01 <= c["hold_to_land_s"] <= 2.0 + ft.WATCH_S + ft.OUTSIDE_S + SCHED_SLACK_S
    assert c["state_before_crash"] == "land"  # flipped in the landing, in the air
    assert c["height_at_pulse_m"] > 0.2
    # CRASHED: the FC was commanded 0 rad/s from 50 ms after the tilt passed the limit, and it
    # disarmed within 0.1 s
    assert c["fc_rotor_cmd_max_after"] == 0.0
    assert c["fc_armed_last"] == 0.0
    assert c["fc_disarmed_after_cause_s"] is not None and c["fc_disarmed_after_cause_s"] < 0.1


def test_nonfinite_command_tracking_error_and_fc_link_loss(tmp_path):
    res = _fly(3, tmp_path)
    _assert_rows(res, 3)
    c = res.checks
    assert c["nonfinite_flag"] and c["link_flag"]
    assert c["fc_rotor_cmd_all_finite"]  # the NaN never reached the flight controller
    assert c["max_displacement_m"] > ft.TRACKING_LIMIT_M and c["max_tilt_deg"] < 60.0
    assert c["state_before_kill"] is State.LAND


def test_estimator_unhealthy_lands(tmp_path):
    res = _fly(4, tmp_path)
    _assert_rows(res, 1)
    c = res.checks
    assert c["estimator_flag"]
    assert c["after_fault"][:1] == ["land"] and c["after_fault"][-1] == "disarmed", c["after_fault"]
