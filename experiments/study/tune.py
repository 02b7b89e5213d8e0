"""``dsam-sim tune``: search controller weights (NMPC cost weights, INDI gains) over a study's
samples with Optuna, every trial's flights run as tasks on the study engine's Dask cluster.

The study's ``[vary]`` entries whose key starts with ``controller.`` are the search space (a
uniform one searches [low, high]; lognormal [median e^-2sigma, median e^2sigma] on a log scale;
normal mean +- 2 std; choice and grid their values); the other entries draw the samples every
trial flies (the same samples for every trial). A trial's objective, minimised, is the mean EE
position RMSE over its flights, a failed flight (raised or diverged) counting as
``experiments.metrics.DIVERGENCE_EE_ERROR_M`` (1 m). NMPC weights are runtime parameters of
the compiled solver: a worker builds it once for the whole search.

Writes ``trials.csv`` (per trial its values, objective and failures), ``best_controller.toml``
(the experiment's controller file extended with the best trial's values: ``dsam-sim run``
and the companion take it as any controller file) and ``tune.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterError
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.search import resolve_param_file
from dsam_companion.config.study import StudyParams, Variation

from ..metrics import DIVERGENCE_EE_ERROR_M
from .engine import make_client
from .plan import Task, _get, plan_study
from .worker import fly_task


@dataclass
class TuneOutcome:
    best_trial: int
    best_value: float
    best_params: dict[str, Any]
    controller_file: Path
    trials_file: Path


def suggest(trial, v: Variation):
    """Optuna's suggestion for one search-space entry."""
    d = v.distribution
    if d in ("choice", "grid"):
        return trial.suggest_categorical(v.key, list(v.arg("values")))
    if d == "uniform":
        return trial.suggest_float(v.key, v.arg("low"), v.arg("high"))
    if d == "lognormal":
        m, s = v.arg("median"), v.arg("sigma")
        return trial.suggest_float(v.key, m * math.exp(-2 * s), m * math.exp(2 * s), log=True)
    return trial.suggest_float(v.key, v.arg("mean") - 2 * v.arg("std"), v.arg("mean") + 2 * v.arg("std"))


def objective(results: list[dict[str, Any]]) -> tuple[float, int]:
    """(mean EE position RMSE, failures) of a trial's flights, a failure counting 1 m."""
    errs, failed = [], 0
    for r in results:
        m = r.get("metrics", {})
        if r["status"] != "ok" or m.get("diverged") or not math.isfinite(m.get("ee_pos_rmse_m", math.nan)):
            failed += 1
            errs.append(DIVERGENCE_EE_ERROR_M)
        else:
            errs.append(float(m["ee_pos_rmse_m"]))
    return float(np.mean(errs)), failed


def _trial_tasks(tasks: list[Task], space: tuple[Variation, ...], params: dict[str, Any]) -> list[Task]:
    extra = tuple(("controller", v.key.partition(".")[2], v.apply, params[v.key]) for v in space)
    return [dataclasses.replace(t, overrides=t.overrides + extra) for t in tasks]


def _toml_value(v: Any) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_controller(path: Path, base_file: Path, name: str, values: dict[str, Any]) -> Path:
    """A controller file extending ``base_file`` with ``values`` (dotted keys below the file's top)."""
    sections: dict[str, list[str]] = {}
    for key, value in values.items():
        section, _, leaf = key.rpartition(".")
        sections.setdefault(section, []).append(f"{leaf} = {_toml_value(value)}")
    lines = [
        f"# Tuned by dsam-sim tune over the samples of the study {name}; the rest as {base_file.name}.",
        f"extends = {json.dumps(str(base_file.resolve()))}",
        f'name = "{name}_tuned"',
        f'description = "{base_file.stem} with the weights dsam-sim tune found over the study {name}"',
    ]
    for section, items in sections.items():
        lines += ["", f"[{section}]", *items]
    path.write_text("\n".join(lines) + "\n")
    return path


def _resolved(base, space: tuple[Variation, ...], params: dict[str, Any]) -> dict[str, Any]:
    """The best values as the controller file holds them (a scale applied to the file's value)."""
    out: dict[str, Any] = {}
    for v in space:
        path = v.key.partition(".")[2]
        leaf, _, idx = path.partition("[")
        cur = out.get(leaf, _get(base, leaf))
        value = params[v.key]
        if isinstance(cur, np.ndarray):
            cur = np.array(cur, dtype=float)
            sel = slice(None) if not idx else int(idx.rstrip("]"))
            cur[sel] = cur[sel] * value if v.apply == "scale" else value
            out[leaf] = cur
        else:
            out[leaf] = cur * value if v.apply == "scale" else value
    return out


def tune(
    study: StudyParams,
    out_dir: str | Path,
    *,
    trials: int,
    parallel: int = 1,
    scheduler: str | None = None,
    workers: int | None = None,
    cache_dir: str | None = None,
) -> TuneOutcome:
    """Run the search (see the module); returns the best trial and the files written."""
    import optuna

    space = tuple(v for v in study.vary if v.key.startswith("controller."))
    if not space:
        raise ParameterError(
            study.source, "vary", "tune needs at least one controller.* entry (the search space)"
        )
    samples_study = dataclasses.replace(study, vary=tuple(v for v in study.vary if v not in space))
    samples_study._set_provenance(study.source, study.assumptions)
    plan_study(study)  # every key checked before anything is flown
    tasks = plan_study(samples_study)
    exps = {load_experiment(f).controller for f in study.experiment_files()}
    if len(exps) != 1:
        raise ParameterError(
            study.source, "experiments", "tune needs experiments that share one controller file"
        )
    base_file = resolve_param_file("controller", exps.pop())
    base = load_controller(base_file)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    search = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=study.seed))
    client, cluster = make_client(scheduler, workers)
    rows: list[dict[str, Any]] = []
    try:
        while len(rows) < trials:
            batch = [search.ask() for _ in range(min(parallel, trials - len(rows)))]
            flights = []
            for trial in batch:
                params = {v.key: suggest(trial, v) for v in space}
                futs = [
                    client.submit(fly_task, t, None, cache_dir, pure=False)
                    for t in _trial_tasks(tasks, space, params)
                ]
                flights.append((trial, params, futs))
            for trial, params, futs in flights:
                value, failed = objective(client.gather(futs))
                search.tell(trial, value)
                rows.append({"trial": trial.number, **params, "objective": value, "failed": failed})
                print(f"trial {trial.number}: objective {value:.6g} ({failed} failed) {params}", flush=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    trials_file = out / "trials.csv"
    with trials_file.open("w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows({k: repr(v) if isinstance(v, float) else v for k, v in r.items()} for r in rows)
    best = search.best_trial
    best_params = {v.key: best.params[v.key] for v in space}
    controller_file = write_controller(
        out / "best_controller.toml", base_file, study.name, _resolved(base, space, best_params)
    )
    load_controller(controller_file)  # the file written is a valid controller file
    (out / "tune.json").write_text(
        json.dumps(
            {
                "study": study.name,
                "best_trial": best.number,
                "best_value": best.value,
                "best_params": best_params,
            },
            indent=2,
        )
        + "\n"
    )
    return TuneOutcome(best.number, float(best.value), best_params, controller_file, trials_file)


__all__ = ["TuneOutcome", "objective", "suggest", "tune", "write_controller"]
