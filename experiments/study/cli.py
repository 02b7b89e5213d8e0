"""The ``dsam-sim`` subcommands of the study engine: ``study``, ``study-report``, ``tune``.

dsam-sim study FILE --out DIR [--samples N] [--scheduler ADDRESS] [--workers N] [--cache-dir DIR]
dsam-sim study-report DIR
dsam-sim tune FILE --out DIR --trials N [--scheduler ADDRESS] [--workers N]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys


def positive_int_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {n}")
    return n


def _cluster_args(p) -> None:
    p.add_argument(
        "--scheduler",
        default=None,
        help="a Dask scheduler address (tcp://HOST:8786); default: a LocalCluster",
    )
    p.add_argument(
        "--workers",
        type=positive_int_arg,
        default=None,
        help="LocalCluster worker processes (default: the CPUs)",
    )
    p.add_argument(
        "--cache-dir",
        default=None,
        help="compiled-solver cache every worker can read (default: each worker's $DSAM_CACHE_DIR)",
    )


def add_study_commands(sub) -> dict:
    """Register the subcommands on ``sub``; returns {name: function}."""
    from dsam_companion.config.args import output_dir_arg

    p = sub.add_parser("study", help="fly a study (a campaign of varied flights) on Dask; resumable")
    p.add_argument("study", help="study name (params/studies/) or file")
    p.add_argument("--out", required=True, type=output_dir_arg, help="output directory (created; resumed)")
    _cluster_args(p)
    p.add_argument(
        "--samples",
        type=positive_int_arg,
        default=None,
        help="fly the first N samples of the file's draws (the same draws: sample i does not depend on N; "
        "a later run with more grows the table); default: the file's samples",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true", help="do not write the summary at the end")
    r = sub.add_parser("study-report", help="a study's summary (Markdown) and figures")
    r.add_argument("dir", help="the study's output directory")
    r.add_argument("--no-plots", action="store_true", help="the summary only")
    t = sub.add_parser("tune", help="search NMPC / INDI weights over a study's samples (Optuna on Dask)")
    t.add_argument("study", help="study name or file; its controller.* [vary] entries are the search space")
    t.add_argument("--out", required=True, type=output_dir_arg, help="output directory (created)")
    t.add_argument("--trials", type=positive_int_arg, default=20, help="Optuna trials (default %(default)s)")
    t.add_argument(
        "--parallel-trials",
        type=positive_int_arg,
        default=1,
        help="trials flown at the same time (default %(default)s)",
    )
    _cluster_args(t)
    return {"study": cmd_study, "study-report": cmd_study_report, "tune": cmd_tune}


def cmd_study(args) -> int:
    from dsam_companion.config.study import load_study

    from .engine import run_study

    study = load_study(args.study)
    if args.samples is not None:
        study = dataclasses.replace(study, samples=args.samples)
    res = run_study(
        study, args.out, scheduler=args.scheduler, workers=args.workers, progress=not args.quiet,
        cache_dir=args.cache_dir,
    )  # fmt: skip
    print(
        f"{study.name}: {res.n_tasks} tasks, {res.n_flown} flown now, {res.n_skipped} already done, "
        f"{res.n_failed} failed; table {res.out_dir / 'results.csv'}"
    )
    if not args.no_report:
        from .report import write_report

        print(f"summary {write_report(res.out_dir)}")
    return 0


def cmd_study_report(args) -> int:
    from .report import write_report

    try:
        path = write_report(args.dir, plots=not args.no_plots)
    except FileNotFoundError as exc:
        print(f"dsam-sim study-report: {exc}", file=sys.stderr)
        return 2
    print(path.read_text())
    return 0


def cmd_tune(args) -> int:
    from dsam_companion.config.study import load_study

    from .tune import tune

    res = tune(
        load_study(args.study), args.out, trials=args.trials, parallel=args.parallel_trials,
        scheduler=args.scheduler, workers=args.workers, cache_dir=args.cache_dir,
    )  # fmt: skip
    print(f"best trial {res.best_trial}: objective {res.best_value:.6g}; controller {res.controller_file}")
    return 0
