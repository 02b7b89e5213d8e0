"""One task of a study, flown in a worker process (a Dask worker, or the client itself).

A task carries parameters only. The worker builds an NMPC once per solver content (the
controller's vehicle model, horizon, step, NMPC rate and contact-force options: what the
compiled RTI step depends on; weights, contact and arm-model constants are its runtime
parameters, set per task with ``NmpcFF.set_tuning``) and keeps it for every later task of that
content: a sample pays the reset, not the build. The compiled library itself comes from the
codegen cache (``$DSAM_CACHE_DIR``, or the task's ``cache_dir``: a directory every worker can
read, for a cluster), so a worker on a warm cache does not call the compiler either.

The sampled reference is kept the same way, per content of what it depends on
(``runner.reference_spec``: the trajectory, the controller's vehicle model, the flight's length
with the horizon, the contact and arm-model options; not the plant or the SITL world a study
varies): a study whose samples vary the plant builds it once per worker. Its arrays are made
read-only, so a flight cannot change what the next one flies. The last ``REFERENCES_KEPT``
references are kept.

``row["timing"]`` tells, per task, whether it built a solver (``solver_built``) or a reference
(``reference_built``), this worker's counts so far, its CPU time (``cpu_s``, this process's:
a figure a loaded machine changes less than ``wall_s``) and its flight time (``flight_s``,
the metrics' ``wall_time_s``: the scheme's build and the closed loop): ``wall_s - flight_s`` is
the rest of the task (loading, the NMPC, the reference, the metrics, the record).

A task that raises is returned as a row with ``status = "failed"`` and its error: the study
goes on.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from dsam_companion.config.experiment import load_experiment

from ..runner import (
    ParamSets,
    apply_case,
    experiment_reference,
    load_param_sets,
    reference_spec,
    run_experiment,
)
from .plan import Task, apply_overrides

REFERENCES_KEPT = 8
_NMPC: dict[str, Any] = {}
_REFERENCES: dict[str, Any] = {}
_STATS = {"solver_builds": 0, "reference_builds": 0, "tasks": 0}


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not content: {type(v).__name__}")


def content_hash(content: Any) -> str:
    """SHA-256 of ``content`` as JSON (floats exactly, by repr; numpy values as plain ones)."""
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=_plain).encode()).hexdigest()


def solver_key(sets: ParamSets, force_in_dynamics: bool, force_in_cost: bool) -> str:
    """Content hash of what a built NMPC depends on (not its runtime parameters)."""
    c = sets.controller
    content = {
        "vehicle": sets.vehicle.to_mapping(),
        "horizon_steps": c.nmpc.horizon_steps,
        "step_s": c.nmpc.step_s,
        "nmpc_rate_hz": c.rates.nmpc_rate_hz,
        "force": [bool(force_in_dynamics), bool(force_in_cost)],
    }
    return content_hash(content)


def reference_key(exp, sets: ParamSets, duration_s: float) -> str:
    """Content hash of what the reference of ``exp`` flown ``duration_s`` depends on."""
    return content_hash(reference_spec(exp, sets, duration_s))


def cached_reference(exp, sets: ParamSets, duration_s: float):
    """This process's reference for ``exp``, ``sets`` and ``duration_s`` (built on first use;
    its arrays read-only)."""
    key = reference_key(exp, sets, duration_s)
    table = _REFERENCES.pop(key, None)
    if table is None:
        table = experiment_reference(exp, sets, duration_s)
        for value in vars(table).values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        _STATS["reference_builds"] += 1
        while len(_REFERENCES) >= REFERENCES_KEPT:
            _REFERENCES.pop(next(iter(_REFERENCES)))
    _REFERENCES[key] = table  # the most recently used last
    return table


def cached_nmpc(sets: ParamSets, force_in_dynamics: bool, force_in_cost: bool):
    """This process's NMPC for ``sets`` (built on first use), reset and tuned to ``sets.controller``."""
    from dsam_companion.control.nmpc import NmpcFF

    key = solver_key(sets, force_in_dynamics, force_in_cost)
    nmpc = _NMPC.get(key)
    if nmpc is None:
        nmpc = NmpcFF(
            sets.vehicle,
            sets.controller,
            force_in_dynamics=force_in_dynamics,
            force_in_cost=force_in_cost,
            deadline_s=math.inf,  # as run_closed_loop builds it: results never depend on load
        )
        _NMPC[key] = nmpc
        _STATS["solver_builds"] += 1
    nmpc.reset()
    nmpc.set_tuning(sets.controller)
    return nmpc


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def fly_task(task: Task, out_dir: str | None, cache_dir: str | None = None) -> dict[str, Any]:
    """Fly ``task``; returns {"task_id", "status", "error", "metrics", "log", "timing"}. Its record
    and metrics.json go to ``out_dir/runs/<task_id>/`` (``log``, relative to ``out_dir``), or to
    the task's own ``log`` directory; none without either."""
    if cache_dir and os.environ.get("DSAM_CACHE_DIR") != cache_dir:
        os.environ["DSAM_CACHE_DIR"] = cache_dir
    t0, cpu0 = time.perf_counter(), time.process_time()
    builds0, refs0 = _STATS["solver_builds"], _STATS["reference_builds"]
    log = task.log or f"runs/{task.task_id}"
    row: dict[str, Any] = {"task_id": task.task_id, "status": "ok", "error": "", "metrics": {}, "log": log}
    try:
        exp = apply_case(load_experiment(task.experiment), dict(task.case))
        sets = apply_overrides(load_param_sets(exp), task.overrides)
        nmpc = cached_nmpc(sets, exp.scheme.force_in_dynamics, exp.scheme.force_in_cost)
        reference = cached_reference(exp, sets, task.duration_s)
        res = run_experiment(
            exp,
            task.scheme,
            out_dir=Path(task.log) if task.log else (None if out_dir is None else Path(out_dir) / log),
            plots=task.plots,
            duration_s=task.duration_s,
            sets=sets,
            nmpc=nmpc,
            reference=reference,
        )
        row["metrics"] = res.metrics
    except Exception as exc:  # recorded in the table; the study goes on
        last = traceback.extract_tb(exc.__traceback__)[-1:]
        where = f" ({Path(last[0].filename).name}:{last[0].lineno})" if last else ""
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}{where}", log="")
    _STATS["tasks"] += 1
    row["timing"] = {
        "worker": worker_name(),
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - cpu0,  # this process's CPU time: less sensitive to the load
        "solver_built": _STATS["solver_builds"] - builds0,
        "worker_solver_builds": _STATS["solver_builds"],
        "worker_tasks": _STATS["tasks"],
        "reference_built": _STATS["reference_builds"] - refs0,
        "worker_reference_builds": _STATS["reference_builds"],
        "flight_s": float(row["metrics"].get("wall_time_s", float("nan"))),
    }
    return row


__all__ = ["cached_nmpc", "cached_reference", "content_hash", "fly_task", "reference_key", "solver_key"]
