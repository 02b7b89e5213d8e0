"""Lockstep means it: two runs of the main job (``dsam-sim loopback``, lockstep, the short
campaign), started as the user starts them, produce the same flight bit for bit: the SITL's
truth, FC and mocap logs, the companion's tick and events logs (apart from its wall-clock
timing fields) and ``metrics.json`` (apart from its wall-clock figures, named below). The
operator's commands act at simulated times (the SITL's operator barrier), no deadline figure or
DEADLINE_OVERRUN appears, the vehicle's parameter warning is printed once per run of the
command, and the progress is plain lines to 100 % (stderr is a pipe here)."""

from __future__ import annotations

import json

import pytest

from dsam_companion.io.log import iter_tlog, read_structured_log
from dsam_companion.io.mavlink import dialect
from dsam_companion.runtime.ticklog import read_events

from .shared_flight import LOOPBACK_GROUP, fly_loopback

# measured on the wall clock: the only fields that may differ between two lockstep runs
WALL_CLOCK_METRICS = {
    "wall_time_s",
    "tick_latency_median_ms",
    "tick_latency_p99_ms",
    "tick_latency_max_ms",
    "tick_control_cpu_per_frame_ms",
    "tick_nmpc_call_wall_median_ms",
    "tick_nmpc_call_wall_p99_ms",
    "tick_nmpc_call_cpu_median_ms",
}
WALL_CLOCK_TICK_FIELDS = {"latency_s", "queued_s", "core_tick_s", "after_command_s"}


pytestmark = LOOPBACK_GROUP


@pytest.fixture(scope="module")
def two_runs(loopback_flight, tmp_path_factory):
    """(exit status, output directory, stdout, stderr) of two runs, one after the other (at
    the same time, on a loaded 2-core machine, a companion's start can outlast the SITL's
    60 s handshake): the suite's shared loopback flight and one more."""
    return [tuple(loopback_flight), tuple(fly_loopback(tmp_path_factory.mktemp("determinism") / "b"))]


def test_both_runs_complete(two_runs):
    for code, out, _, err in two_runs:
        assert code == 0, err
        assert (out / "metrics.json").is_file()


def test_the_metrics_are_identical_apart_from_wall_clock_figures(two_runs):
    (_, a, _, _), (_, b, _, _) = two_runs
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ma.keys() == mb.keys()
    assert WALL_CLOCK_METRICS <= ma.keys()  # the exclusions name real fields
    differ = {k for k in ma if ma[k] != mb[k]}
    assert differ <= WALL_CLOCK_METRICS, {k: (ma[k], mb[k]) for k in differ - WALL_CLOCK_METRICS}
    assert not [k for k in ma if "deadline" in k]  # simulated time has no wall-clock deadline


@pytest.mark.parametrize("channel", ["truth", "fc", "mocap"])
def test_the_sitl_logs_are_identical(two_runs, channel):
    (_, a, _, _), (_, b, _, _) = two_runs
    ta, tb = (read_structured_log(d / "sitl")[channel] for d in (a, b))
    assert len(ta) > 1000 if channel != "mocap" else len(ta) > 100
    assert ta.tobytes() == tb.tobytes()


def test_the_companion_logs_are_identical_apart_from_its_timing(two_runs):
    (_, a, _, _), (_, b, _, _) = two_runs
    ta, tb = (read_structured_log(d / "companion")["tick"] for d in (a, b))
    assert len(ta) == len(tb)
    for name in ta.dtype.names:
        if name not in WALL_CLOCK_TICK_FIELDS:
            assert ta[name].tobytes() == tb[name].tobytes(), name
    ea, eb = (read_events(d / "companion") for d in (a, b))
    assert ea == eb
    texts = [e["text"] for e in ea]
    assert any(t.startswith("hover -> trajectory") for t in texts), texts
    assert any("-> disarmed" in t for t in texts), texts


def test_no_deadline_overrun_is_reported_in_lockstep(two_runs):
    mav = dialect.MAVLink(None)
    for _, out, _, _ in two_runs:
        status = []
        for _, frame in iter_tlog(out / "companion" / "flight.tlog"):
            m = mav.decode(bytearray(frame))
            if m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS:
                status.append(m)
        assert len(status) > 100
        assert not [m for m in status if m.failsafe_flags & dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_OVERRUN]
        assert all(m.deadline_misses == 0 for m in status)


def test_the_vehicle_warning_is_printed_once_per_run(two_runs):
    for _, _, out, err in two_runs:
        assert (out + err).count("break the triangle inequality") == 1, err


def test_progress_is_plain_lines_to_100_percent_off_a_terminal(two_runs):
    for _, _, _, err in two_runs:
        lines = [ln for ln in err.splitlines() if ln.startswith("loopback: ") and " %)" in ln]
        assert "\r" not in err
        assert lines and lines[-1].endswith("(100 %)"), err
        t_end = float(lines[-1].split()[1].split("/")[0])
        assert t_end > 10.0  # simulated seconds: take-off, the 6.5 s eight, landing
