"""The companion's ``events`` structured log carries what happened: the text of every
STATUSTEXT, its severity, the companion's state and the failsafe causes in force, written by
:class:`~dsam_companion.runtime.telemetry.Telemetry` and read back from the files on disk."""

from __future__ import annotations

from dsam_companion.io.log import FlightLog
from dsam_companion.io.mavlink import dialect
from dsam_companion.runtime.statemachine import Severity, State
from dsam_companion.runtime.telemetry import Telemetry
from dsam_companion.runtime.ticklog import EVENT_TEXT_BYTES, open_channels, read_events


def _telemetry(run_dir):
    log = FlightLog(run_dir)
    _, events = open_channels(log)
    tel = Telemetry(None, None, status_rate_hz=10.0, deadline_s=0.002, lockstep=True)
    tel.events = events
    return log, tel


def test_events_log_holds_text_state_and_causes(tmp_path):
    log, tel = _telemetry(tmp_path / "run")
    causes: set[str] = set()
    tel.causes = lambda: causes
    tel.heartbeat(State.HOVER, announce=True)
    tel.statustext(3.5, "hover -> trajectory: operator start", Severity.INFO)
    causes.add("mocap_lost")
    tel.heartbeat(State.HOLD, announce=True)
    tel.statustext(7.25, "trajectory -> hold: mocap lost for 0.50 s (Zürich arena)", Severity.CRITICAL)
    log.close()

    ev = read_events(tmp_path / "run")
    assert [e["t_fc_s"] for e in ev] == [3.5, 7.25]
    assert ev[0]["text"] == "hover -> trajectory: operator start"
    assert ev[0]["state"] == "HOVER" and ev[0]["failsafe_flags"] == 0
    assert ev[0]["severity"] == int(Severity.INFO)
    assert ev[1]["text"] == "trajectory -> hold: mocap lost for 0.50 s (Zürich arena)"
    assert ev[1]["state"] == "FAILSAFE"  # HOLD is DSAM_COMPANION_STATE_FAILSAFE on the wire
    assert ev[1]["failsafe_flags"] == dialect.DSAM_FAILSAFE_FLAGS_MOCAP_LOST
    assert ev[1]["severity"] == int(Severity.CRITICAL)


def test_a_long_text_is_cut_on_a_character_boundary(tmp_path):
    log, tel = _telemetry(tmp_path / "run")
    text = "ä" * 150  # 300 bytes of UTF-8: cut at 200 bytes, between two characters
    tel.statustext(1.0, text, Severity.WARNING)
    log.close()
    (ev,) = read_events(tmp_path / "run")
    assert ev["text"] == "ä" * (EVENT_TEXT_BYTES // 2)
    assert ev["state"] == "BOOT" and ev["failsafe_flags"] == 0
