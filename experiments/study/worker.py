"""One task of a study, flown in a worker process (a Dask worker, or the client itself).

A task carries parameters only. The worker builds an NMPC once per solver content (the
controller's vehicle model, horizon, step, NMPC rate and contact-force options: what the
compiled RTI step depends on; weights, contact and arm-model constants are its runtime
parameters, set per task with ``NmpcFF.set_tuning``) and keeps it for every later task of that
content: a sample pays the reset, not the build. The compiled library itself comes from the
codegen cache (``$DSAM_CACHE_DIR``, or the task's ``cache_dir``: a directory every worker can
read, for a cluster), so a worker on a warm cache does not call the compiler either.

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

from dsam_companion.config.experiment import load_experiment

from ..runner import ParamSets, apply_case, load_param_sets, run_experiment
from .plan import Task, apply_overrides

_NMPC: dict[str, Any] = {}
_STATS = {"solver_builds": 0, "tasks": 0}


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
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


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
    t0 = time.perf_counter()
    builds0 = _STATS["solver_builds"]
    log = task.log or f"runs/{task.task_id}"
    row: dict[str, Any] = {"task_id": task.task_id, "status": "ok", "error": "", "metrics": {}, "log": log}
    try:
        exp = apply_case(load_experiment(task.experiment), dict(task.case))
        sets = apply_overrides(load_param_sets(exp), task.overrides)
        nmpc = cached_nmpc(sets, exp.scheme.force_in_dynamics, exp.scheme.force_in_cost)
        res = run_experiment(
            exp,
            task.scheme,
            out_dir=Path(task.log) if task.log else (None if out_dir is None else Path(out_dir) / log),
            plots=task.plots,
            duration_s=task.duration_s,
            sets=sets,
            nmpc=nmpc,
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
        "solver_built": _STATS["solver_builds"] - builds0,
        "worker_solver_builds": _STATS["solver_builds"],
        "worker_tasks": _STATS["tasks"],
    }
    return row


__all__ = ["cached_nmpc", "fly_task", "solver_key"]
