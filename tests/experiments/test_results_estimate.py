"""tools/results_estimate.py from outside: its Markdown table of a 1 s prefix of the disturbed
hover, flown on the study engine in its own process (--jobs 1) and on two Dask workers (--jobs 2):
the same rows, in the jobs' order, each the row of a direct ``run_experiment`` of that flight."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.experiment import load_experiment
from experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "results_estimate.py"
ROW = re.compile(r"^\| hover_disturbed \| (nmpc-ff|nmpc-ff-indi|nmpc-ff-cindi) \|( [^|]+ \|){5}$")


def _tool():
    spec = importlib.util.spec_from_file_location("results_estimate", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table(*args: str) -> list[str]:
    done = subprocess.run(
        [sys.executable, str(TOOL), "hover_disturbed", "--duration", "1", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


@pytest.fixture(scope="module")
def one_worker() -> list[str]:
    return _table("--jobs", "1")


def test_the_table_of_one_worker(one_worker):
    tool = _tool()
    assert "\n".join(one_worker[:2]) == tool.HEAD
    rows = one_worker[2:]
    assert [ROW.match(r).group(1) for r in rows] == list(tool.SCHEMES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        exp = load_experiment("hover_disturbed")
        truth, est = (
            run_experiment(exp, "nmpc-ff-cindi", plots=False, duration_s=1.0, feedback=fb).metrics
            for fb in ("truth", "estimate")
        )
    assert rows[2] == tool.row("hover_disturbed", "nmpc-ff-cindi", truth, est)


def test_two_workers_print_the_same_table(one_worker):
    assert _table("--jobs", "2") == one_worker


def test_estimate_only_leaves_the_truth_out(one_worker):
    rows = _table("--estimate-only")[2:]
    assert len(rows) == 3
    for mine, full in zip(rows, one_worker[2:], strict=True):
        cells, full_cells = mine.split(" | "), full.split(" | ")
        assert cells[2] == "–" and cells[3] == full_cells[3]  # no truth; the same estimate


def test_a_failing_flight_is_one_line_and_exit_1(tmp_path):
    shipped = ROOT / "dsam_companion" / "params" / "experiments" / "hover_disturbed.toml"
    bad = tmp_path / "bad.toml"
    bad.write_text(shipped.read_text().replace("args = {}", "args = { bogus_m = 1.0 }", 1))
    done = subprocess.run(
        [sys.executable, str(TOOL), str(bad), "--duration", "1", "--estimate-only"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert done.returncode == 1
    assert done.stdout.strip() == _tool().HEAD  # no row for a flight that did not fly
    assert "Traceback" not in done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("results_estimate: hover_disturbed") and "unknown argument of hover" in last
