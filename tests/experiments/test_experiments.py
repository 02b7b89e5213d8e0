"""Every experiment file loads, its trajectory arguments fit, its sweep expands; `dsam-sim`
runs an experiment end to end and writes record, metrics and figures."""

from __future__ import annotations

import dataclasses
import json

import pytest

from dsam_companion.config.core import ParameterError
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.search import params_dir
from experiments.cli import main as dsam_sim
from experiments.runner import apply_case, make_trajectory, run_experiment, sweep_cases
from tests.experiments.test_every_experiment import METRIC_KEYS

FILES = sorted((params_dir() / "experiments").glob("*.toml"))

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_experiment_file_is_complete(path):
    exp = load_experiment(path)
    for case in sweep_cases(exp):
        c = apply_case(exp, case)
        traj = make_trajectory(c)
        target = traj(0.5 * c.duration_s)
        assert target.p_e_world_m.shape == (3,)


def test_bad_trajectory_argument_names_the_file_and_key(tmp_path):
    src = (params_dir() / "experiments" / "eight_disturbed.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("freq_hz = 0.2", "frequency = 0.2"))
    exp = load_experiment(bad)
    with pytest.raises(ParameterError) as err:
        make_trajectory(exp)
    assert err.value.key == "trajectory.args.frequency" and str(bad) in err.value.file


def test_list_shows_every_experiment(capsys):
    assert dsam_sim(["list"]) == 0
    out = capsys.readouterr().out
    for p in FILES:
        assert p.stem in out


def test_run_writes_record_metrics_and_figures(tmp_path):
    exp = dataclasses.replace(load_experiment("hover_disturbed"), duration_s=2.0)  # metrics from 1 s on
    res = run_experiment(exp, "nmpc-ff-cindi", out_dir=tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in METRIC_KEYS:  # the list
        assert key in m
    assert m["diverged"] is False and m["ee_pos_max_m"] < 0.05
    assert (tmp_path / "record.npz").stat().st_size > 0
    assert len(list((tmp_path / "figures").glob("*.png"))) >= 5
    assert res.metrics["sim_time_s"] == pytest.approx(2.0, abs=0.01)


def test_a_diverged_run_shows_no_error_figures():
    from experiments.cli import markdown_table

    ok = {"ee_pos_rmse_m": 0.05, "diverged": False, "wall_time_s": 3.0}
    bad = {"ee_pos_rmse_m": 0.001, "diverged": True, "wall_time_s": 1.0}
    table = markdown_table([("survivor", ok), ("diverged early", bad)], "scheme")
    survivor, diverged = table.splitlines()[2:4]
    assert "5.00" in survivor and "diverged" not in survivor.split("|")[2]
    assert "0.10" not in diverged and diverged.split("|")[2].strip() == "diverged"
    assert diverged.split("|")[-3].strip() == "yes"  # the diverged column itself


def test_an_experiment_file_outside_the_shipped_sets_runs_in_worker_processes(tmp_path):
    """compare/run with a path: the parallel workers load the same file, not a name."""
    from experiments.cli import _parallel

    f = tmp_path / "mine.toml"
    f.write_text(
        f'extends = "{params_dir() / "experiments" / "hover_disturbed.toml"}"\nname = "mine"\nduration_s = 3.0\n'
    )
    exp = load_experiment(f)
    jobs = [(exp.source, {}, s, tmp_path / s, False) for s in ("nmpc-ff", "nmpc-ff-cindi")]
    results = _parallel(jobs, 2)
    assert [m["experiment"] for m in results] == ["mine", "mine"]


def test_the_progress_bar_writes_plain_lines_into_a_file(tmp_path, monkeypatch):
    import io

    from experiments.runner import Progress

    err = io.StringIO()  # not a terminal, as a redirected stderr
    monkeypatch.setattr("sys.stderr", err)
    p = Progress(10.0, "eight", True)
    for k in range(1, 101):
        p.update(0.1 * k)
    p.close(10.0)
    lines = err.getvalue().splitlines()
    assert "\r" not in err.getvalue()
    assert lines[0] == "eight: 1.0/10.0 s simulated (10 %)"
    assert lines[-1] == "eight: 10.0/10.0 s simulated (100 %)"
    assert len(lines) == 10  # 10 .. 90 %, then the end
