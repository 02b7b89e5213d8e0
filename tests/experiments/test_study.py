"""The study engine end to end: a small study on a LocalCluster of 2 workers, the same study
through a `dask scheduler` and `dask worker` processes started here on loopback, resume after the
client was killed, a failing task recorded, the same table whatever the number of workers, and
the summary that `dsam-sim study-report` writes."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments.cli import main as dsam_sim

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

BIN = Path(sys.executable).parent
SMALL = """
name = "small"
description = "two short hovers with wind and a heavier or lighter base, two schemes"
experiments = ["hover_disturbed"]
schemes = ["nmpc-ff-indi", "nmpc-ff-cindi"]
samples = 2
seed = 3
duration_s = 2.0
feedback = "truth"
metrics = ["ee_pos_rmse_m", "ee_pos_max_m", "rotor_saturation_fraction", "diverged"]

[vary."truth.base.mass_kg"]
distribution = "uniform"
low = 0.85
high = 1.15
apply = "scale"

[vary."sitl.disturbances.wind_force_world_n[0]"]
distribution = "normal"
mean = 1.0
std = 0.5
apply = "set"
"""


def rows(out: Path) -> list[dict[str, str]]:
    with (out / "results.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("study") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="module")
def two_workers(small, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("two") / "out"
    assert dsam_sim(["study", str(small), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    return out


def test_local_cluster_of_two_workers_flies_every_task(two_workers):
    table = rows(two_workers)
    assert [int(r["index"]) for r in table] == [0, 1, 2, 3]
    assert {r["scheme"] for r in table} == {"nmpc-ff-indi", "nmpc-ff-cindi"}
    for r in table:
        assert r["status"] == "ok" and r["failed"] == "false", r
        assert 0.0 < float(r["ee_pos_rmse_m"]) < 0.1
        assert json.loads((two_workers / r["log"] / "metrics.json").read_text())["scheme"] == r["scheme"]
    # one draw per sample, the same for both schemes; the draws differ between samples
    assert table[0]["truth.base.mass_kg"] == table[1]["truth.base.mass_kg"] != table[2]["truth.base.mass_kg"]
    with (two_workers / "timing.csv").open(newline="") as fh:
        timing = list(csv.DictReader(fh))
    assert len({t["worker"] for t in timing}) == 2  # both workers flew
    # the two schemes share one NMPC: each worker built it once, whatever it flew after
    assert all(int(t["worker_solver_builds"]) == 1 for t in timing)
    assert sum(int(t["solver_built"]) for t in timing) == 2
    assert (two_workers / "summary.md").is_file()


def test_same_seed_same_table_with_one_worker(small, two_workers, tmp_path):
    out = tmp_path / "one"
    assert dsam_sim(["study", str(small), "--out", str(out), "--workers", "1", "--quiet", "--no-report"]) == 0
    assert (out / "results.csv").read_bytes() == (two_workers / "results.csv").read_bytes()


def _wait_for_file(path: Path, timeout_s: float) -> dict:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.is_file() and path.stat().st_size > 0:
            return json.loads(path.read_text())
        time.sleep(0.2)
    raise AssertionError(f"{path} did not appear in {timeout_s} s")


def test_separate_scheduler_and_worker_processes(small, two_workers, tmp_path):
    """The real distributed path: a `dask scheduler` and two `dask worker` processes on loopback,
    the study submitted by a `dsam-sim` process to the scheduler's address."""
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = [
        subprocess.Popen(
            [BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", sched_file],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    try:
        address = _wait_for_file(sched_file, 60)["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [BIN / "dask", "worker", address, "--nthreads", "1", "--nworkers", "1",
                     "--no-dashboard", "--host", "127.0.0.1", "--memory-limit", "0"],
                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                )
            )  # fmt: skip
        out = tmp_path / "dist"
        run = subprocess.run(
            [BIN / "dsam-sim", "study", small, "--out", out, "--scheduler", address, "--quiet", "--no-report"],
            env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        assert (out / "results.csv").read_bytes() == (two_workers / "results.csv").read_bytes()
        with (out / "timing.csv").open(newline="") as fh:
            workers = {t["worker"].rpartition(":")[2] for t in csv.DictReader(fh)}
        assert workers and str(run.args) and all(int(pid) != os.getpid() for pid in workers)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_resume_after_the_client_is_killed(small, two_workers, tmp_path):
    out = tmp_path / "resume"
    proc = subprocess.Popen(
        [BIN / "dsam-sim", "study", small, "--out", out, "--workers", "1", "--quiet", "--no-report"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and proc.poll() is None:
            if (out / "results.csv").is_file() and len(rows(out)) >= 1:
                break
            time.sleep(0.1)
        assert proc.poll() is None, "the study ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # the client and its LocalCluster, mid-study
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    before = {r["task_id"] for r in rows(out)}
    assert 1 <= len(before) < 4
    run = subprocess.run(
        [BIN / "dsam-sim", "study", small, "--out", out, "--workers", "1", "--quiet", "--no-report"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert f"{4 - len(before)} flown now, {len(before)} already done" in run.stdout
    assert (out / "results.csv").read_bytes() == (two_workers / "results.csv").read_bytes()


def test_a_failing_task_is_recorded_and_the_study_goes_on(tmp_path):
    path = tmp_path / "failing.toml"
    path.write_text(
        SMALL.replace("samples = 2", "samples = 4").replace('schemes = ["nmpc-ff-indi", "nmpc-ff-cindi"]', 'schemes = ["nmpc-ff-cindi"]')
        .replace('distribution = "uniform"\nlow = 0.85\nhigh = 1.15', 'distribution = "choice"\nvalues = [1.0, -1.0]')
    )  # fmt: skip
    out = tmp_path / "out"
    assert dsam_sim(["study", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    table = rows(out)
    assert len(table) == 4
    bad = [r for r in table if float(r["truth.base.mass_kg"]) < 0]
    good = [r for r in table if float(r["truth.base.mass_kg"]) > 0]
    assert bad and good  # the seed draws both
    for r in bad:
        assert r["status"] == "failed" and r["failed"] == "true" and r["ee_pos_rmse_m"] == "nan"
        assert "base.mass_kg" in r["error"] and "must be > 0" in r["error"]
    assert all(r["status"] == "ok" for r in good)
    summary = (out / "summary.md").read_text()
    assert f"| 4 | {100.0 * len(bad) / 4:.1f} |" in summary and "## Failed tasks" in summary


def test_report_writes_summary_and_figures(two_workers, capsys):
    assert dsam_sim(["study-report", str(two_workers)]) == 0
    text = capsys.readouterr().out
    assert "| hover_disturbed | – | nmpc-ff-cindi | 2 | 0.0 |" in text
    figures = {p.name for p in (two_workers / "figures").glob("*.png")}
    assert "distribution_ee_pos_rmse_m.png" in figures and "failures.png" in figures
    assert "ee_pos_rmse_m_vs_truth_base_mass_kg.png" in figures


def test_a_scaled_parameter_is_plotted_as_a_factor_of_the_nominal(two_workers, monkeypatch, tmp_path):
    """The base mass is varied as a factor (0.85-1.15), not in kg: its axis says so; the wind,
    set in newtons, keeps its name."""
    import json

    from experiments.study import plots
    from experiments.study.report import load_results

    assert json.loads((two_workers / "study.json").read_text())["scaled"] == ["truth.base.mass_kg"]
    labels = {}

    def save(fig, path):
        labels[path.name] = fig.axes[0].get_xlabel()
        plots.plt.close(fig)
        return path

    monkeypatch.setattr(plots, "_save", save)
    table, params, metrics = load_results(two_workers)
    plots.plot_study(table, params, metrics, tmp_path, scaled={"truth.base.mass_kg"})
    assert labels["ee_pos_rmse_m_vs_truth_base_mass_kg.png"] == "truth.base.mass_kg: factor of the nominal"
    assert (
        labels["ee_pos_rmse_m_vs_sitl_disturbances_wind_force_world_n_0.png"]
        == "sitl.disturbances.wind_force_world_n[0]"
    )
    assert labels["failures.png"] == "truth.base.mass_kg: factor of the nominal"


@pytest.mark.parametrize(
    "edit, key, rule",
    [
        (("samples = 2", "samples = 2\nsample = 3"), "sample", "unknown key"),
        (("samples = 2", 'samples = "two"'), "samples", "must be an integer"),
        (('distribution = "normal"', 'distribution = "gauss"'), "vary.sitl.disturbances.wind_force_world_n[0].distribution", "must be one of"),
        (("std = 0.5", "std = -0.5"), "vary.sitl.disturbances.wind_force_world_n[0].std", "must be > 0"),
        (("high = 1.15", "high = 0.5"), "vary.truth.base.mass_kg.high", "must be > low"),
        (("truth.base.mass_kg", "truth.base.weight_kg"), "vary.truth.base.weight_kg", "names no parameter"),
        (('"diverged"]', '"diverged", "ee_rmse"]'), "metrics", "unknown metric"),
        (('feedback = "truth"', 'feedback = "imu"'), "feedback", "must be one of"),
        (("duration_s = 2.0", "duration_s = 20.0"), "duration_s", "must be <="),
    ],
)  # fmt: skip
def test_bad_study_is_one_line_and_creates_nothing(tmp_path, capsys, edit, key, rule):
    path = tmp_path / "bad.toml"
    path.write_text(SMALL.replace(*edit))
    out = tmp_path / "out"
    assert dsam_sim(["study", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and f"'{key}'" in err and rule in err, err
    assert not out.exists()


def test_shipped_studies_plan_and_the_sweep_study_is_the_experiments_sweeps():
    from dsam_companion.config.experiment import load_experiment
    from dsam_companion.config.search import params_dir
    from dsam_companion.config.study import load_study
    from experiments.runner import sweep_cases
    from experiments.study.plan import plan_study

    for path in sorted((params_dir() / "studies").glob("*.toml")):
        assert plan_study(load_study(path)), path
    tasks = plan_study(load_study("sweep_penetration_force"))
    expected = [
        (name, case)
        for name in ("sweep_penetration_force", "sweep_penetration_force_unaware")
        for case in sweep_cases(load_experiment(name))
    ]
    assert [(t.experiment_name, {k: v for k, v in t.case if k in dict(t.values)}) for t in tasks] == expected
    assert all(t.seed == 8 or t.experiment_name.endswith("unaware") for t in tasks)  # the files' own seeds
    compare = plan_study(load_study("compare_eight"))
    assert [t.scheme for t in compare] == ["nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi"]
    assert {t.seed for t in compare} == {load_experiment("eight_disturbed").seed} and not compare[0].overrides


def test_more_samples_keep_the_first_samples_draws(small, tmp_path):
    from dsam_companion.config.study import load_study
    from experiments.study.plan import plan_study

    bigger = tmp_path / "bigger.toml"
    bigger.write_text(small.read_text().replace("samples = 2", "samples = 5"))
    a, b = plan_study(load_study(small)), plan_study(load_study(bigger))
    assert len(b) == 10 and b[: len(a)] == a


def test_samples_option_flies_the_first_samples_of_the_file(small, two_workers, tmp_path):
    out = tmp_path / "one"
    assert (
        dsam_sim(["study", str(small), "--out", str(out), "--samples", "1", "--workers", "1", "--quiet"]) == 0
    )
    first = rows(out)
    full = {r["task_id"]: r for r in rows(two_workers)}
    assert len(first) == 2 and len(full) == 4  # one sample x two schemes, of two samples
    for r in first:
        assert r == full[r["task_id"]]  # the same draws, the same flight, the same metrics


def test_rows_of_a_changed_study_are_kept_aside(small, two_workers, tmp_path):
    """Resume keys are the tasks' contents (a grown study keeps its rows: see the plan test); rows of tasks a
    changed file no longer has are kept in results_superseded.csv, never lost."""
    import shutil

    out = tmp_path / "grown"
    shutil.copytree(two_workers, out)
    changed = tmp_path / "changed.toml"
    changed.write_text(
        small.read_text().replace("std = 0.5", "std = 0.25").replace("samples = 2", "samples = 1")
    )
    assert (
        dsam_sim(["study", str(changed), "--out", str(out), "--workers", "1", "--quiet", "--no-report"]) == 0
    )
    assert len(rows(out)) == 2
    with (out / "results_superseded.csv").open(newline="") as fh:
        assert [r["task_id"] for r in csv.DictReader(fh)] == [r["task_id"] for r in rows(two_workers)]


def test_compare_jobs_without_dask_fly_in_the_process(tmp_path, monkeypatch, capsys):
    """`dsam-sim compare` / sweeps with only the sim extra: the same engine, one job after another."""
    import importlib.util

    from dsam_companion.config.search import params_dir
    from experiments.cli import _parallel

    f = tmp_path / "short.toml"
    f.write_text(
        f'extends = "{params_dir() / "experiments" / "hover_disturbed.toml"}"\nname = "short"\nduration_s = 1.5\n'
    )
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a)
    )
    jobs = [(str(f), {}, s, tmp_path / s, False) for s in ("nmpc-ff-indi", "nmpc-ff-cindi")]
    metrics = _parallel(jobs, 2)
    assert [m["scheme"] for m in metrics] == ["nmpc-ff-indi", "nmpc-ff-cindi"]
    assert all((tmp_path / s / "record.npz").is_file() for s in ("nmpc-ff-indi", "nmpc-ff-cindi"))
    assert "Dask distributed is not installed" in capsys.readouterr().err
