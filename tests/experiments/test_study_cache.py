"""A study worker's caches: a second task of the same content builds neither its NMPC nor its
reference (the timing counters say so), and a task flown on a warm cache gives exactly the row
and record of the same task flown in a fresh process (cold caches); the reference's key follows
what it depends on."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.core import ParameterWarning, vary
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.study import load_study
from experiments.runner import load_param_sets
from experiments.study.plan import apply_overrides, plan_study
from experiments.study.worker import _STATS, fly_task, reference_key

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

ROOT = Path(__file__).resolve().parents[2]
STUDY = """
name = "cache"
description = "three short hovers with wind and a heavier or lighter base"
experiments = ["hover_disturbed"]
schemes = ["nmpc-ff-cindi"]
samples = 3
seed = 5
duration_s = 1.5
feedback = "truth"
metrics = ["ee_pos_rmse_m", "ee_pos_max_m", "rotor_saturation_fraction", "diverged"]

[vary."truth.base.mass_kg"]
distribution = "uniform"
low = 0.85
high = 1.15
apply = "scale"

[vary."sitl.disturbances.wind_force_world_n[0]"]
distribution = "uniform"
low = 0.0
high = 2.0
apply = "set"
"""

FRESH = """
import json, sys, warnings
warnings.simplefilter("ignore")
from dsam_companion.config.study import load_study
from experiments.study.plan import plan_study
from experiments.study.worker import fly_task
task = plan_study(load_study(sys.argv[1]))[int(sys.argv[2])]
row = fly_task(task, sys.argv[3])
json.dump(row, open(sys.argv[4], "w"))
"""

TIMING_METRICS = ("wall_time_s",)  # the machine's, not the flight's


def _study(tmp_path: Path) -> Path:
    path = tmp_path / "cache.toml"
    path.write_text(STUDY)
    return path


def _flight(row: dict) -> dict:
    return {k: v for k, v in row["metrics"].items() if k not in TIMING_METRICS}


def _record(out: Path, row: dict) -> dict[str, np.ndarray]:
    with np.load(out / row["log"] / "record.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_warm_caches_fly_the_row_of_a_fresh_process(tmp_path):
    study = _study(tmp_path)
    tasks = plan_study(load_study(study))
    warm = tmp_path / "warm"
    first = fly_task(tasks[0], str(warm))
    refs, solvers = _STATS["reference_builds"], _STATS["solver_builds"]
    second = fly_task(tasks[1], str(warm))
    assert first["status"] == second["status"] == "ok", (first["error"], second["error"])
    # the second sample varies the plant and the wind only: neither is rebuilt
    assert second["timing"]["reference_built"] == 0 and second["timing"]["solver_built"] == 0
    assert (_STATS["reference_builds"], _STATS["solver_builds"]) == (refs, solvers)
    assert second["timing"]["worker_reference_builds"] == refs
    assert 0.0 < second["timing"]["flight_s"] < second["timing"]["wall_s"]
    assert second["timing"]["cpu_s"] > 0.0

    fresh = tmp_path / "fresh"
    out_json = tmp_path / "fresh.json"
    subprocess.run(
        [sys.executable, "-c", FRESH, str(study), "1", str(fresh), str(out_json)],
        check=True,
        cwd=ROOT,
        timeout=600,
    )
    cold = json.loads(out_json.read_text())
    assert cold["status"] == "ok", cold["error"]
    assert cold["timing"]["reference_built"] == 1 and cold["timing"]["solver_built"] == 1
    assert json.dumps(_flight(cold)) == json.dumps(_flight(second))  # every float bit for bit
    a, b = _record(warm, second), _record(fresh, cold)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k, strict=True)
    # the first sample's record differs (another plant): the comparison can fail
    assert not np.array_equal(_record(warm, first)["p_b_world_m"], a["p_b_world_m"])


def test_a_cached_reference_cannot_be_written(tmp_path):
    from experiments.study.worker import cached_reference

    task = plan_study(load_study(_study(tmp_path)))[0]
    exp = load_experiment(task.experiment)
    sets = load_param_sets(exp)
    table = cached_reference(exp, sets, task.duration_s)
    assert cached_reference(exp, sets, task.duration_s) is table
    with pytest.raises(ValueError, match="read-only"):
        table.x_ref[0, 0] = 1.0


def test_the_reference_key_follows_what_the_reference_depends_on(tmp_path):
    task = plan_study(load_study(_study(tmp_path)))[0]
    exp = load_experiment(task.experiment)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        sets = load_param_sets(exp)
    key = reference_key(exp, sets, 1.5)
    # the plant and the SITL world are not in it
    plant = apply_overrides(
        sets,
        [("truth", "base.mass_kg", "scale", 1.1), ("sitl", "disturbances.wind_force_world_n[0]", "set", 1.0)],
    )
    assert reference_key(exp, plant, 1.5) == key
    # the flight's length, the trajectory, the controller's model and options are
    assert reference_key(exp, sets, 2.0) != key

    def with_args(**args):
        return dataclasses.replace(exp, trajectory=dataclasses.replace(exp.trajectory, args=args))

    assert reference_key(with_args(), sets, 1.5) == key  # hover's defaults, as in the file
    assert reference_key(with_args(eta1_rad=0.0), sets, 1.5) != key  # (its arguments, not their effect)
    assert reference_key(with_args(eta1_rad=1e-12), sets, 1.5) != reference_key(
        with_args(eta1_rad=0.0), sets, 1.5
    )
    width = apply_overrides(sets, [("controller", "contact.transition_width_m", "scale", 2.0)])
    assert reference_key(exp, width, 1.5) != key
    model = dataclasses.replace(
        sets, vehicle=vary(sets.vehicle, gravity_mps2=sets.vehicle.gravity_mps2 + 1e-9)
    )
    assert reference_key(exp, model, 1.5) != key
