"""Every experiment flown on the truth and on the estimate, side by side: the rows of the
estimate table in ``docs/results.md``.

    python tools/results_estimate.py                      # every experiment, every case
    python tools/results_estimate.py eight_disturbed hover_disturbed --jobs 2
    python tools/results_estimate.py eight_disturbed --duration 6 --estimate-only

Each run is a task of the study engine (``experiments.study.engine.fly_tasks``, which calls
``experiments.runner.run_experiment``) with ``feedback="truth"`` and ``feedback="estimate"``
(the companion core and its EKF on the SITL's sensors); ``--jobs N`` flies them on N Dask
workers (each builds its NMPC and references once; one: in this process). The metrics
are the plant's truth either way (``experiments/metrics.py``). The three schemes fly the
experiments compared across schemes; an ablation (``ablation_*``) or a sweep (``sweep_*``)
flies its own ``default_scheme``, each sweep case a row. One Markdown row per run is printed
as soon as it is done (EE position RMSE / max in cm; estimate / truth RMSE; rotor saturation in
%; mean normal force where the reference asks for contact), so a partial run is usable.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCHEMES = ("nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi")
OWN_SCHEME_PREFIXES = ("ablation_", "sweep_")
HEAD = (
    "| experiment | scheme | truth RMSE / max | estimate RMSE / max | estimate / truth | sat. truth / est. [%] "
    "| F_n truth / est. [N] |\n| --- | --- | --- | --- | --- | --- | --- |"
)


def _setup() -> None:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from dsam_companion.config.core import ParameterWarning

    warnings.simplefilter("ignore", ParameterWarning)


def jobs_for(names: list[str]) -> list[tuple[str, dict, str, str]]:
    """(experiment file, sweep case, label, scheme) for every run of ``names``."""
    from dsam_companion.config.experiment import load_experiment
    from experiments.runner import case_label, sweep_cases

    out = []
    for name in names:
        exp = load_experiment(name)
        schemes = [exp.default_scheme] if exp.name.startswith(OWN_SCHEME_PREFIXES) else list(SCHEMES)
        for case in sweep_cases(exp):
            label = exp.name + (f" [{case_label(case)}]" if case else "")
            out += [(exp.source, case, label, s) for s in schemes]
    return out


def tasks_for(jobs: list[tuple], duration_s: float | None, estimate_only: bool) -> list:
    """The study engine's tasks of ``jobs``: per job its truth flight (unless ``estimate_only``)
    and its estimate flight, each the first ``duration_s`` seconds (None: the whole experiment)."""
    import dataclasses

    from dsam_companion.config.experiment import load_experiment
    from experiments.study.plan import experiment_task

    feedbacks = ("estimate",) if estimate_only else ("truth", "estimate")
    tasks = []
    for source, case, _, scheme in jobs:
        full_s = load_experiment(source).duration_s
        d = full_s if duration_s is None else min(duration_s, full_s)
        for fb in feedbacks:
            task = experiment_task(source, case, scheme, "", len(tasks), feedback=fb)
            tasks.append(dataclasses.replace(task, duration_s=d, plots=False))  # no record written
    return tasks


def fly_jobs(jobs: list[tuple], duration_s: float | None, estimate_only: bool, n_workers: int, show) -> None:
    """Fly ``jobs`` on the study engine (``experiments.study.engine.fly_tasks``: in this process
    for one worker, else on a Dask LocalCluster whose workers each build an NMPC once) and call
    ``show(job, truth_metrics or None, estimate_metrics)`` per job, in the jobs' order, as soon as
    it and every job before it are done. A failed flight raises its error (after the others)."""
    from experiments.study.engine import fly_tasks

    tasks = tasks_for(jobs, duration_s, estimate_only)
    per_job = len(tasks) // len(jobs) if jobs else 1
    done: dict[int, dict] = {}
    shown = [0]

    def on_done(i: int, result: dict) -> None:
        done[i] = result
        while shown[0] < len(jobs):
            mine = [done.get(per_job * shown[0] + k) for k in range(per_job)]
            if any(r is None or r["status"] != "ok" for r in mine):
                return
            metrics = [r["metrics"] for r in mine]
            show(jobs[shown[0]], None if estimate_only else metrics[0], metrics[-1])
            shown[0] += 1

    if tasks:
        fly_tasks(tasks, workers=n_workers, on_done=on_done)


def _cm(m: dict | None) -> str:
    if m is None:
        return "–"
    if m["diverged"]:
        return f"diverged at {m['sim_time_s']:.2f} s"
    return f"{100 * m['ee_pos_rmse_m']:.2f} / {100 * m['ee_pos_max_m']:.2f}"


def _force(m: dict | None) -> str:
    f = None if m is None or m["diverged"] else m.get("force_normal_mean_n")
    return "–" if f is None or not math.isfinite(f) else f"{f:.2f}"


def row(label: str, scheme: str, truth: dict | None, est: dict) -> str:
    ok = truth is not None and not truth["diverged"] and not est["diverged"]
    ratio = f"{est['ee_pos_rmse_m'] / truth['ee_pos_rmse_m']:.2f}" if ok else "–"
    sat_t = "–" if truth is None else f"{100 * truth['rotor_saturation_fraction']:.1f}"
    sat = f"{sat_t} / {100 * est['rotor_saturation_fraction']:.1f}"
    force = f"{_force(truth)} / {_force(est)}"
    return f"| {label} | {scheme} | {_cm(truth)} | {_cm(est)} | {ratio} | {sat} | {force} |"


def main(argv: list[str] | None = None) -> int:
    _setup()
    from dsam_companion.config.search import available_param_sets

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiments", nargs="*", help="experiment names or files (default: every experiment)")
    ap.add_argument("--duration", type=float, default=None, help="fly only the first S seconds of each")
    ap.add_argument(
        "--estimate-only", action="store_true", help="skip the truth runs (docs/results.md has them)"
    )
    ap.add_argument(
        "--jobs", type=int, default=1, help="parallel workers of the study engine (default 1: this process)"
    )
    args = ap.parse_args(argv)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        ap.error(f"--duration must be a positive number of seconds, got {args.duration}")
    names = args.experiments or list(available_param_sets("experiments"))
    jobs = jobs_for(names)
    print(HEAD, flush=True)

    def show(job: tuple, truth: dict | None, est: dict) -> None:
        print(row(job[2], job[3], truth, est), flush=True)

    try:
        fly_jobs(jobs, args.duration, args.estimate_only, max(args.jobs, 1), show)
    except RuntimeError as exc:  # a flight failed: the rows before it are printed
        print(f"results_estimate: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
