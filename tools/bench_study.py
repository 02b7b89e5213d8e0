"""Throughput of the study engine: the same study on LocalClusters of 1, 2, ... workers, back to
back, in samples per minute, with the solver builds per worker and a check that every worker
count wrote the same result table.

    .venv/bin/python tools/bench_study.py [--study hover_wind] [--samples 200] [--workers 1,2]

Each worker count flies the study's first ``--samples`` samples into a fresh directory (no
resume). ``samples/min`` counts the whole ``run_study`` call (cluster start, solver builds,
every flight): what a user waits for. ``steady`` leaves out each worker's first task (its
build); ``fixed`` is the median of those tasks' fixed cost (the task's wall time less its
closed loop's, ``timing.csv`` ``wall_s - flight_s``: loading the parameter sets, the NMPC's
reset, the reference, the metrics and the record; the scheme's build is inside the closed loop);
``builds/worker`` is the most NMPC / reference builds any worker made (1 / 1 when they are
built once per worker, not per sample); ``CPU`` the median CPU time of a steady task (its
worker process's: the figure a loaded machine changes least, to compare code changes). The
2-core target: 2 workers >= 1.8 x the samples/min of 1. The load average is printed beside
each figure: other processes on the machine lower both. Exit 1 when the tables differ, or when
the speed-up of the second worker count over the first is below ``--min-speedup`` (default: 0,
report only).
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.study import load_study
from experiments.study.engine import run_study
from experiments.study.plan import plan_study


def _timing(out: Path) -> list[dict[str, str]]:
    with (out / "timing.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def bench(study, n_workers: int, out: Path) -> dict:
    tasks = plan_study(study)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = run_study(study, out, workers=n_workers, progress=False, tasks=tasks)
    wall = time.perf_counter() - t0
    timing = _timing(out)
    samples = len(tasks) / len(study.schemes)
    per_worker: dict[str, list[dict[str, str]]] = {}
    for t in timing:
        per_worker.setdefault(t["worker"], []).append(t)
    later = [t for ts in per_worker.values() for t in ts if int(t["worker_tasks"]) > 1]
    steady = [float(t["wall_s"]) for t in later]
    fixed = [float(t["wall_s"]) - float(t["flight_s"]) for t in later]
    cpu = [float(t["cpu_s"]) for t in later]
    return {
        "workers": n_workers,
        "samples": samples,
        "failed": res.n_failed,
        "wall_s": wall,
        "samples_per_min": 60.0 * samples / wall,
        "steady_task_s": statistics.median(steady) if steady else float("nan"),
        "fixed_task_s": statistics.median(fixed) if fixed else float("nan"),
        "cpu_task_s": statistics.median(cpu) if cpu else float("nan"),
        "builds_per_worker": (
            f"{max(int(t['worker_solver_builds']) for t in timing)} / "
            f"{max(int(t['worker_reference_builds']) for t in timing)}"
        ),
        "load": (load, os.getloadavg()[0]),
        "table": (out / "results.csv").read_bytes(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", default="hover_wind", help="study name or file (default %(default)s)")
    ap.add_argument(
        "--samples", type=int, default=200, help="samples flown per worker count (default %(default)s)"
    )
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default %(default)s)")
    ap.add_argument(
        "--min-speedup", type=float, default=0.0, help="exit 1 below this speed-up (default: report only)"
    )
    ap.add_argument("--out", default=None, help="keep the outputs here (default: a temporary directory)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", ParameterWarning)
    study = load_study(args.study)
    if args.samples < study.samples:
        import dataclasses

        src = study.source
        study = dataclasses.replace(study, samples=args.samples)
        study._set_provenance(src, {})
    counts = [int(n) for n in args.workers.split(",")]
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_study_"))
    print(f"study {study.name}: {study.samples} samples x {len(study.schemes)} scheme(s); outputs in {root}")
    print(
        f"{'workers':>7} {'samples/min':>11} {'wall [s]':>9} {'steady task [s]':>15} {'fixed [s]':>9} {'CPU [s]':>7} "
        f"{'builds/worker':>13} {'failed':>6}  load 1-min (start, end)"
    )
    results = []
    for n in counts:
        r = bench(study, n, root / f"workers_{n}")
        results.append(r)
        print(
            f"{n:>7} {r['samples_per_min']:>11.2f} {r['wall_s']:>9.1f} {r['steady_task_s']:>15.2f} "
            f"{r['fixed_task_s']:>9.2f} {r['cpu_task_s']:>7.2f} "
            f"{r['builds_per_worker']:>13} {r['failed']:>6}  {r['load'][0]:.2f}, {r['load'][1]:.2f}"
        )
    same = all(r["table"] == results[0]["table"] for r in results)
    print(f"result tables identical across {counts}: {'yes' if same else 'NO'}")
    ok = same
    if len(results) > 1:
        speedup = results[1]["samples_per_min"] / results[0]["samples_per_min"]
        print(f"speed-up {counts[1]} vs {counts[0]} workers: {speedup:.2f}x (target on 2 cores: >= 1.8x)")
        ok = ok and speedup >= args.min_speedup
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
