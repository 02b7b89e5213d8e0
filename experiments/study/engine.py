"""``dsam-sim study``: a study's tasks flown on Dask distributed, their rows written as they
arrive, resumable.

    run_study(load_study("hover_wind"), "runs/hover_wind")                    # a LocalCluster
    run_study(study, out, scheduler="tcp://10.0.0.5:8786")                     # any scheduler

Without a scheduler address a ``LocalCluster`` of ``workers`` processes (one thread each: the
flights are CPU-bound numpy/CasADi) runs on this machine; with one, the same code submits to
that scheduler (``dask scheduler`` + ``dask worker`` started by hand, dask-jobqueue on SLURM).
Workers need this package installed and ``out`` on a file system they share with the client
(each writes its task's record there).

The output directory:

* ``results.csv``: one row per task (``RESULT_HEAD`` columns, the varied values, the
  collected metrics, ``failed``, ``log``). Rows are appended as tasks finish; at the end the
  table is rewritten in task order, so that the same study and seed give the same file
  whatever the number of workers. Floats are written with ``repr`` (they read back exactly).
* ``timing.csv``: per task the worker, its wall and CPU time, whether it built a solver or a reference,
  and its flight time alone (``flight_s``; machine facts, kept out of the result table).
* ``study.json``: the study file, its task count, varied parameters and metrics; a directory
  holding the results of another study (by name) is refused.
* ``runs/<task_id>/``: each flight's ``record.npz`` and ``metrics.json``.

Interrupted and started again with the same study, it flies only the tasks without a row. A
task's id hashes everything it flies: a study grown by more samples keeps its rows and flies the
new ones; rows of tasks a changed file no longer has move to ``results_superseded.csv``.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dsam_companion.config.study import StudyParams

from .plan import Task, plan_study
from .worker import fly_task

RESULT_HEAD = ("index", "task_id", "experiment", "case", "sample", "scheme", "seed")
RESULT_TAIL = ("status", "error", "failed", "log")
TIMING_COLUMNS = (
    "task_id",
    "worker",
    "wall_s",
    "cpu_s",
    "solver_built",
    "worker_solver_builds",
    "worker_tasks",
    "reference_built",
    "worker_reference_builds",
    "flight_s",
)


@dataclass
class StudyOutcome:
    n_tasks: int
    n_flown: int  # this run
    n_skipped: int  # rows already there (resumed)
    n_failed: int  # in the whole table
    out_dir: Path


def value_columns(tasks: list[Task]) -> list[str]:
    seen: dict[str, None] = {}
    for t in tasks:
        for k, _ in t.values:
            seen.setdefault(k, None)
    return list(seen)


def result_columns(study: StudyParams, tasks: list[Task]) -> list[str]:
    return [*RESULT_HEAD, *value_columns(tasks), *study.metrics, *RESULT_TAIL]


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    if hasattr(v, "item"):
        return _cell(v.item())
    return str(v)


def result_row(study: StudyParams, task: Task, res: dict[str, Any]) -> dict[str, str]:
    m = res.get("metrics", {})
    ok = res["status"] == "ok"
    row = {
        "index": task.index,
        "task_id": task.task_id,
        "experiment": task.experiment_name,
        "case": task.label,
        "sample": task.sample,
        "scheme": task.scheme,
        "seed": task.seed,
        **dict(task.values),
        **{k: m.get(k, float("nan")) for k in study.metrics},
        "status": res["status"],
        "error": res["error"],
        "failed": (not ok) or bool(m.get("diverged", False)),
        "log": res["log"],
    }
    return {k: _cell(v) for k, v in row.items()}


def read_table(path: Path, columns: list[str] | None = None) -> list[dict[str, str]]:
    """The rows of a CSV table; a row cut short (the writer was killed) is dropped."""
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if columns is not None and reader.fieldnames != columns:
            return []
        return [r for r in reader if None not in r and all(v is not None for v in r.values())]


class TableWriter:
    """Appends rows to a CSV file (header first), each flushed to the OS as it is written."""

    def __init__(self, path: Path, columns: list[str], rows: list[dict[str, str]]):
        self.path, self.columns = path, columns
        tmp = path.with_suffix(".tmp")
        with tmp.open("w", newline="") as fh:  # the rows kept, without a torn last line
            w = csv.DictWriter(fh, columns)
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, path)
        self._fh = path.open("a", newline="")
        self._w = csv.DictWriter(self._fh, columns)

    def write(self, row: dict[str, str]) -> None:
        self._w.writerow(row)
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def _check_dir(out: Path, study: StudyParams, tasks: list[Task]) -> None:
    marker = out / "study.json"
    n_tasks = len(tasks)
    mine = {
        "study": str(Path(study.source).resolve()),
        "name": study.name,
        "description": study.description,
        "tasks": n_tasks,
        "parameters": value_columns(tasks),
        "scaled": [v.key for v in study.vary if v.apply == "scale"],  # values are factors of the nominal
        "metrics": list(study.metrics),
    }
    if marker.is_file():
        theirs = json.loads(marker.read_text())
        if theirs.get("name") != study.name:
            raise SystemExit(
                f"dsam-sim study: {out} holds the results of another study ({theirs.get('name')}); "
                "choose another --out"
            )
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps(mine, indent=2) + "\n")


def _keep_superseded(out: Path, rows: list[dict[str, str]]) -> None:
    """Rows of tasks the study no longer has (its file was changed) into results_superseded.csv."""
    if not rows:
        return
    path = out / "results_superseded.csv"
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]), extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerows(rows)


def make_client(scheduler: str | None, workers: int | None):
    """A Dask client of ``scheduler``, or of a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, memory_limit=0
    )
    return Client(cluster), cluster


def run_study(
    study: StudyParams,
    out_dir: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    cache_dir: str | None = None,
    tasks: list[Task] | None = None,
) -> StudyOutcome:
    """Fly every task of ``study`` without a row in ``out_dir/results.csv``; see the module."""
    tasks = plan_study(study) if tasks is None else tasks  # a bad study stops here: nothing created
    out = Path(out_dir).resolve()
    _check_dir(out, study, tasks)
    columns = result_columns(study, tasks)
    by_id = {t.task_id: t for t in tasks}
    old = read_table(out / "results.csv")
    fits = [r.get("task_id") in by_id and list(r) == columns for r in old]
    _keep_superseded(out, [r for r, ok in zip(old, fits, strict=True) if not ok])
    kept = [r for r, ok in zip(old, fits, strict=True) if ok]
    kept = list({r["task_id"]: r for r in kept}.values())
    done = {r["task_id"] for r in kept}
    todo = [t for t in tasks if t.task_id not in done]
    timing_rows = read_table(out / "timing.csv", list(TIMING_COLUMNS))
    results = TableWriter(out / "results.csv", columns, kept)
    timing = TableWriter(
        out / "timing.csv", list(TIMING_COLUMNS), [r for r in timing_rows if r["task_id"] in done]
    )
    n_failed = sum(r["failed"] == "true" for r in kept)
    try:
        if todo:
            n_failed += _fly(
                study, todo, out, results, timing, scheduler, workers, progress, cache_dir, len(kept)
            )
    finally:
        results.close()
        timing.close()
        _sort_table(out / "results.csv", columns)
    return StudyOutcome(len(tasks), len(todo), len(kept), n_failed, out)


def _fly(study, todo, out, results, timing, scheduler, workers, progress, cache_dir, n_done) -> int:
    from distributed import as_completed

    client, cluster = make_client(scheduler, workers)
    bar = _bar(len(todo) + n_done, n_done, progress)
    n_failed = 0
    try:
        futures = {
            client.submit(fly_task, t, str(out), cache_dir, key=f"dsam-task-{t.task_id}", pure=False): t
            for t in todo
        }
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # the worker died under it (KilledWorker, ...)
                res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "metrics": {}, "log": ""}
            row = result_row(study, task, res)
            results.write(row)
            if "timing" in res:
                timing.write({"task_id": task.task_id, **{k: _cell(v) for k, v in res["timing"].items()}})
            n_failed += row["failed"] == "true"
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"failed {n_failed}, remaining {bar.total - bar.n}")
    finally:
        if bar is not None:
            bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    return n_failed


def fly_tasks(
    tasks: list[Task],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    cache_dir: str | None = None,
    on_done: Callable[[int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Fly ``tasks`` on the engine (no table) and return each one's result, in their order: in
    this process for one worker and no scheduler, else on Dask. A failed task raises its error
    (``dsam-sim run`` and ``compare`` stop on it, as they did in their own processes).
    ``on_done(index, result)`` is called as each task finishes (a progress display)."""
    done = on_done or (lambda _i, _r: None)
    local = scheduler is None and ((workers or os.cpu_count() or 1) <= 1 or len(tasks) == 1)
    if not local and scheduler is None and importlib.util.find_spec("distributed") is None:
        print(
            "dsam-sim: Dask distributed is not installed (pip install 'dsam_companion[study]'): "
            "flying the jobs one after another in this process",
            file=sys.stderr,
        )
        local = True
    if local:
        results = []
        for i, t in enumerate(tasks):
            results.append(fly_task(t, None, cache_dir))
            done(i, results[-1])
    else:
        from distributed import as_completed

        client, cluster = make_client(scheduler, min(workers or os.cpu_count() or 1, len(tasks)))
        try:
            futures = [client.submit(fly_task, t, None, cache_dir, pure=False) for t in tasks]
            index = {f.key: i for i, f in enumerate(futures)}
            results = [None] * len(tasks)
            for f in as_completed(futures):
                results[index[f.key]] = f.result()
                done(index[f.key], results[index[f.key]])
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    for t, r in zip(tasks, results, strict=True):
        if r["status"] != "ok":
            raise RuntimeError(f"{t.experiment_name} {t.label or ''} {t.scheme}: {r['error']}")
    return results


def _bar(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="study", unit="task", file=sys.stderr, disable=None)


def _sort_table(path: Path, columns: list[str]) -> None:
    rows = read_table(path, columns)
    rows.sort(key=lambda r: int(r["index"]))
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, columns)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


__all__ = [
    "RESULT_HEAD",
    "StudyOutcome",
    "fly_tasks",
    "make_client",
    "read_table",
    "result_columns",
    "run_study",
]
