"""Progress off a terminal (a log file, a pipe, pytest's capture): plain lines at every 10 %
and a last one at 100 % of the time actually flown; never a carriage return."""

from __future__ import annotations

from experiments.runner import Progress


def test_plain_lines_every_tenth_and_the_end_at_100_percent(capsys):
    p = Progress(20.0, "eight", True)
    for k in range(1, 301):
        p.update(k * 0.05)  # 15 s of the 20 expected: the run ended early
    p.close(15.0)
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert lines[0] == "eight: 2.0/20.0 s simulated (10 %)"
    assert len(lines) == 8  # 10 .. 70 %, then the end
    assert lines[-1] == "eight: 15.0/15.0 s simulated (100 %)"


def test_no_progress_when_disabled_or_short(capsys):
    for p in (Progress(20.0, "off", False), Progress(2.0, "short", True)):
        p.update(1.0)
        p.close(2.0)
    assert capsys.readouterr().err == ""
