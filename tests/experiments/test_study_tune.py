"""`dsam-sim tune`: Optuna trials flown as Dask tasks over a study's samples; the best
controller file it writes is a valid controller file holding the best trial's values."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from experiments.cli import main as dsam_sim

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

TUNE = """
name = "tiny_tune"
description = "two trials over one short windy hover"
experiments = ["hover_disturbed"]
schemes = ["nmpc-ff-cindi"]
samples = 1
seed = 4
duration_s = 2.0
feedback = "truth"
metrics = ["ee_pos_rmse_m", "diverged"]

[vary."controller.nmpc.weights.Q_p_E"]
distribution = "uniform"
low = 0.05
high = 5.0
apply = "scale"

[vary."sitl.disturbances.wind_force_world_n[0]"]
distribution = "uniform"
low = 1.0
high = 2.0
apply = "set"
"""


def test_tune_writes_trials_and_the_best_controller(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TUNE)
    out = tmp_path / "tune"
    assert dsam_sim(["tune", str(path), "--out", str(out), "--trials", "3", "--workers", "1"]) == 0
    with (out / "trials.csv").open(newline="") as fh:
        trials = list(csv.DictReader(fh))
    assert len(trials) == 3
    objectives = [float(t["objective"]) for t in trials]
    assert len(set(objectives)) == 3 and all(0.0 < o < 0.1 for o in objectives)  # the weight matters
    best = min(trials, key=lambda t: float(t["objective"]))
    tuned = load_controller(out / "best_controller.toml")
    nominal = load_controller("sim_thesis")
    factor = float(best["controller.nmpc.weights.Q_p_E"])
    np.testing.assert_allclose(tuned.nmpc.weights.Q_p_E, np.asarray(nominal.nmpc.weights.Q_p_E) * factor)
    np.testing.assert_array_equal(tuned.nmpc.weights.Q_v, nominal.nmpc.weights.Q_v)
    assert f"best trial {best['trial']}" in capsys.readouterr().out


def test_tune_without_a_controller_entry_is_refused(tmp_path, capsys):
    path = tmp_path / "no_space.toml"
    path.write_text(TUNE.replace("controller.nmpc.weights.Q_p_E", "truth.base.mass_kg"))
    assert dsam_sim(["tune", str(path), "--out", str(tmp_path / "o"), "--trials", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'vary'" in err and "controller.*" in err
    assert not (tmp_path / "o").exists()
