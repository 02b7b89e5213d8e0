"""``dsam-sim``: run the thesis's simulation experiments.

    dsam-sim list
    dsam-sim run EXPERIMENT [--controller SCHEME] [--feedback truth|estimate] --out DIR
    dsam-sim compare EXPERIMENT [--feedback truth|estimate] --out DIR [--jobs N]
    dsam-sim compare FLIGHT_DIR FLIGHT_DIR ... --out DIR
    dsam-sim loopback [--out DIR] [--clock lockstep|realtime] [--campaign NAME] ...
    dsam-sim study FILE --out DIR [--scheduler ADDRESS] [--workers N]   (experiments/study/)
    dsam-sim study-report DIR
    dsam-sim tune FILE --out DIR [--trials N]

``run`` writes DIR/record.npz (the flight record), DIR/metrics.json and DIR/figures/*.png; an
experiment with a sweep runs every case (in parallel processes) into DIR/<case>/ and writes
DIR/sweep.md. ``compare`` runs the three schemes and writes DIR/<scheme>/..., DIR/comparison.md
(a Markdown table of the metrics) and overlay figures in DIR/figures/; given flight directories
(a loopback run, a ``dsam-sim run`` output, a ``dsam-companion review``), it puts their metrics
side by side in DIR/comparison.md and overlays their figures. ``loopback`` is the main
job: the SITL and the companion as two processes on loopback (MAVLink over UDP, mocap over
Zenoh) fly the campaign's trajectory and write the logs, metrics and plots into DIR.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

from dsam_companion.config.core import ParameterError
from dsam_companion.config.experiment import SCHEMES, STATE_FEEDBACK, load_experiment
from dsam_companion.config.search import available_param_sets, params_dirs

from .runner import case_label, run_experiment, sweep_cases

EXPERIMENT_HELP = "an experiment's name (dsam-sim list) or its parameter file"
TABLE_KEYS = (
    ("ee_pos_rmse_m", "EE pos RMSE [cm]", 100.0),
    ("ee_pos_max_m", "EE pos max [cm]", 100.0),
    ("ee_att_rmse_rad", "EE dir RMSE [deg]", 180.0 / math.pi),
    ("ee_att_max_rad", "EE dir max [deg]", 180.0 / math.pi),
    ("force_normal_mean_n", "F_n mean [N]", 1.0),
    ("force_normal_rmse_n", "F_n RMSE [N]", 1.0),
    ("force_first_touch_peak_n", "first-touch peak [N]", 1.0),
    ("contact_fraction", "in contact [%]", 100.0),
    ("rotor_saturation_fraction", "rotor sat. [%]", 100.0),
    ("diverged", "diverged", None),
    ("wall_time_s", "wall [s]", 1.0),
)


def _fmt(value, scale) -> str:
    if scale is None:
        return "yes" if value else "no"
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value * scale:.2f}"


def markdown_table(rows: list[tuple[str, dict]], first_col: str) -> str:
    """One row per run. A diverged run's errors were taken over the record up to its
    divergence, so they are not shown: its cells say "diverged", and no table can rank it above
    a run that flew the whole experiment."""
    head = f"| {first_col} | " + " | ".join(t for _, t, _ in TABLE_KEYS) + " |"
    sep = "|" + "---|" * (len(TABLE_KEYS) + 1)
    lines = [head, sep]
    for label, m in rows:
        cells = []
        for k, _, scale in TABLE_KEYS:
            if m.get("diverged") and k not in ("diverged", "wall_time_s"):
                cells.append("diverged")
            else:
                cells.append(_fmt(m.get(k), scale))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def cmd_list(_args) -> int:
    sets = available_param_sets("experiments")
    if not sets:
        where = ", ".join(str(d / "experiments") for d in params_dirs())
        print(f"dsam-sim: no experiments in {where}: the installation is incomplete", file=sys.stderr)
        return 2
    for name, path in sets.items():
        try:
            exp = load_experiment(path)
        except ParameterError as exc:
            print(f"{name:28s} INVALID: {exc}")
            continue
        n = len(sweep_cases(exp))
        extra = f" [{n} cases]" if n > 1 else ""
        print(f"{exp.name:28s} {exp.description}{extra}")
    return 0


def cmd_run(args) -> int:
    if _live_refused(args):
        return 2
    exp = load_experiment(args.experiment)
    if args.live and (args.feedback or exp.scheme.state_feedback) == "estimate":
        print("dsam-sim: --live shows a flight on the true state: add --feedback truth", file=sys.stderr)
        return 2
    out = Path(args.out)
    cases = sweep_cases(exp)
    scheme = args.controller or exp.default_scheme
    if len(cases) == 1 and not cases[0]:
        live = {"live_port": args.live_port, "live_host": args.live_host} if args.live else {}
        res = run_experiment(
            exp, scheme, out_dir=out, progress=not args.quiet, feedback=args.feedback, **live
        )
        print(json.dumps(res.metrics, indent=2, default=str))
        return 0
    if args.live:
        print(f"dsam-sim: --live shows one flight: {exp.name} is a sweep of {len(cases)}", file=sys.stderr)
        return 2
    jobs = [(exp.source, c, scheme, out / (case_label(c) or "case"), False, args.feedback) for c in cases]
    results = _parallel(jobs, args.jobs)
    rows = [(case_label(c), m) for c, m in zip(cases, results, strict=True)]
    (out / "sweep.md").write_text(
        f"# {exp.name} ({scheme})\n\n{exp.description}\n\n" + markdown_table(rows, "case")
    )
    print((out / "sweep.md").read_text())
    return 0


def cmd_compare(args) -> int:
    if all(Path(a).is_dir() for a in args.experiment):  # flights' directories: side by side
        return cmd_compare_flights(args.experiment, args.out)
    if len(args.experiment) != 1:
        print("dsam-sim compare: one experiment, or several existing flight directories", file=sys.stderr)
        return 2
    exp = load_experiment(args.experiment[0])
    out = Path(args.out)
    if exp.sweep:
        print(
            f"{exp.name} is a sweep: use `dsam-sim run {exp.name}` (each case runs its sweep)",
            file=sys.stderr,
        )
        return 2
    jobs = [(exp.source, {}, s, out / s, False, args.feedback) for s in SCHEMES]
    results = _parallel(jobs, args.jobs)
    rows = list(zip(SCHEMES, results, strict=True))
    table = markdown_table(rows, "scheme")
    (out / "comparison.md").write_text(f"# {exp.name}\n\n{exp.description}\n\n{table}")
    from .plots import plot_all
    from .record import load_record

    records = [(s, load_record(out / s / "record.npz")) for s in SCHEMES]
    plot_all(records, out / "figures")
    print(table)
    return 0


def cmd_compare_flights(dirs: list[str], out: str) -> int:
    from .review import ReviewError, compare_flights

    try:
        print(compare_flights(dirs, out, markdown_table))
    except (ReviewError, OSError, KeyError, ValueError) as exc:
        print(f"dsam-sim compare: {exc}", file=sys.stderr)
        return 2
    return 0


def _parallel(jobs: list[tuple], n_jobs: int | None) -> list[dict]:
    """The jobs (source, case, scheme, out, progress[, feedback]) flown on the study engine
    (``experiments.study``): each worker builds its NMPC once; one job or one worker, here.
    Progress (simulated seconds of the finished runs, to 100 %) on stderr as each finishes."""
    from .runner import Progress
    from .study.engine import fly_tasks
    from .study.plan import experiment_task

    tasks = [
        experiment_task(src, case, scheme, out, i, feedback=(more[0] if more else None))
        for i, (src, case, scheme, out, _, *more) in enumerate(jobs)
    ]
    progress = Progress(sum(t.duration_s for t in tasks), f"{len(jobs)} runs", True, min_total=0.0)
    finished = [0.0]

    def on_done(i: int, _result: dict) -> None:
        finished[0] += tasks[i].duration_s
        progress.update(finished[0])

    workers = n_jobs or min(len(jobs), os.cpu_count() or 1)
    results = fly_tasks(tasks, workers=workers, on_done=on_done)
    progress.close(finished[0])
    return [r["metrics"] for r in results]


def _live_refused(args) -> bool:
    """``--live`` that cannot run: one line, before anything is created or flown."""
    from dsam_companion.runtime.cli import live_refusal

    why = live_refusal(args)
    if why is not None:
        print(f"dsam-sim: {why}", file=sys.stderr)
    return why is not None


def _add_feedback(p) -> None:
    """``--feedback truth|estimate``: over the experiment file's ``[scheme] state_feedback``."""
    p.add_argument(
        "--feedback",
        choices=STATE_FEEDBACK,
        default=None,
        help="fly on the plant's true state or on the companion core's EKF on the SITL's sensors "
        "(default: the experiment's [scheme] state_feedback)",
    )


def cmd_loopback(args) -> int:
    from .loopback import run_loopback

    if _live_refused(args):
        return 2
    return run_loopback(
        out_dir=args.out,
        campaign=args.campaign,
        clock=args.clock,
        sitl_params=args.sitl,
        isolated=args.free_ports,
        rt_priority=args.rt_priority,
        pin=args.pin,
        cpu_latency_us=args.cpu_latency_us,
        live=(args.live_host, args.live_port) if args.live else None,
    )


def _add_loopback(sub) -> None:
    from dsam_companion.config.args import output_dir_arg
    from dsam_companion.runtime.cli import CPU_LATENCY_HELP, add_live_args, microseconds_arg

    lb = sub.add_parser(
        "loopback", help="the main job: SITL + companion loopback flight, logs, metrics, plots"
    )
    lb.add_argument(
        "--out", default="runs/loopback", type=output_dir_arg, help="output directory (default %(default)s)"
    )
    lb.add_argument("--campaign", default="sitl_eight", help="campaign name or file (default %(default)s)")
    lb.add_argument("--sitl", default="ground", help="SITL parameter set (default %(default)s)")
    lb.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: the SITL waits for each command (deterministic); realtime: wall clock "
        "(default %(default)s)",
    )
    lb.add_argument(
        "--free-ports", action="store_true", help="put every endpoint on a free port (parallel runs)"
    )
    lb.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the companion's control loop and the SITL's emulator (0: off; "
        "default %(default)s)",
    )
    lb.add_argument(
        "--pin",
        action="store_true",
        help="the companion's control thread alone on the last CPU; the SITL and the NMPC worker on the others",
    )
    lb.add_argument(
        "--cpu-latency-us", type=microseconds_arg, default=None, help="the companion's: " + CPU_LATENCY_HELP
    )
    add_live_args(lb)  # passed to the companion's fly


def _add_live(p) -> None:
    from dsam_companion.runtime.cli import add_live_args

    add_live_args(p)


def main(argv: list[str] | None = None) -> int:
    from dsam_companion.config.args import ArgumentParser, output_dir_arg

    if hasattr(signal, "SIGPIPE"):  # `dsam-sim list | head`: end quietly, as a Unix tool does
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    parser = ArgumentParser(
        prog="dsam-sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="the experiments with a one-line description each")
    p_run = sub.add_parser("run", help="run one experiment (all its sweep cases)")
    p_run.add_argument("experiment", help=EXPERIMENT_HELP)
    p_run.add_argument("--controller", choices=SCHEMES, help="scheme (default: the experiment's)")
    p_run.add_argument("--out", required=True, type=output_dir_arg, help="output directory (created)")
    p_run.add_argument(
        "--jobs", type=int, default=None, help="parallel processes for sweeps (default: the CPUs)"
    )
    p_run.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_live(p_run)
    _add_feedback(p_run)
    p_cmp = sub.add_parser(
        "compare", help="run the three schemes and compare them, or compare flown flights: DIR DIR ..."
    )
    p_cmp.add_argument(
        "experiment", nargs="+", help=EXPERIMENT_HELP + ", or flight directories (metrics.json + record.npz)"
    )
    p_cmp.add_argument("--out", required=True, type=output_dir_arg, help="output directory (created)")
    p_cmp.add_argument(
        "--jobs", type=int, default=None, help="parallel processes (default: the CPUs, at most 3)"
    )
    _add_feedback(p_cmp)
    _add_loopback(sub)
    from .study.cli import add_study_commands

    study_cmds = add_study_commands(sub)
    args = parser.parse_args(argv)
    try:
        cmds = {"list": cmd_list, "run": cmd_run, "compare": cmd_compare, "loopback": cmd_loopback}
        return {**cmds, **study_cmds}[args.cmd](args)
    except ParameterError as exc:
        print(f"dsam-sim: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
