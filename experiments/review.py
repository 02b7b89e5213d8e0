"""Any flight, afterwards: ``dsam-companion review LOGDIR`` writes the flight record, the metrics
and the figures of a flight from its logs, as ``dsam-sim loopback`` does at the end of its
flight (the loopback calls :func:`evaluate_flight` too: one home).

    dsam-companion review LOGDIR [--campaign NAME] [--truth SITL_LOGDIR] [--out DIR]

LOGDIR is a loopback run directory (``companion/`` and ``sitl/``) or one companion run
(``dsam-companion fly --log-dir``: ``flight.tlog``, ``structured/``). ``--truth``: the log
directory of the ``dsam-sitl --log-dir`` that flew beside it. The output (default
``LOGDIR/review``; the flight's own files are never overwritten):

- ``record.npz``: the flight record (:mod:`experiments.record`'s channels plus ``state``);
- ``metrics.json``: :mod:`experiments.metrics` over the trajectory phase. With the SITL's
  ground truth (``"source": "truth"``) the true EE pose, forces and rotor speeds, exactly as the
  loopback computes them; a vehicle flight has no truth: then the companion's *estimate* of the
  EE pose against its reference (``"source": "estimate"``), rotor speeds as the FC reported
  them, and no contact-force metrics (null). Also the tick latency from the tick log
  (``log_latency_*_ms``); ``wall_time_s`` is null (the flight's wall time is not in its logs);
- ``figures/*.png``: the figures of :mod:`experiments.plots`.

The campaign gives the vehicle (EE kinematics, rotor bounds): ``--campaign``, by default the
loopback's own ``LOGDIR/params/campaign.toml`` (``--free-ports``).

Needs the plotting extra (``pip install 'dsam_companion[sim]'``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

TICK = Path("structured") / "tick.dslog"
TRUTH = Path("structured") / "truth.dslog"
MISSING_EXTRA = "dsam-companion review needs the plotting extra: pip install 'dsam_companion[sim]'"


class ReviewError(ValueError):
    """A log directory that cannot be reviewed (the text says which and why)."""


def find_logs(log_dir: Path, truth_dir: Path | None = None) -> tuple[Path, Path | None]:
    """``(companion run directory, SITL run directory or None)`` of LOGDIR."""
    d = Path(log_dir)
    if not d.is_dir():
        raise ReviewError(f"{d}: not a directory")
    if (d / "companion" / TICK).is_file():
        comp = d / "companion"
        if truth_dir is None and (d / "sitl" / TRUTH).is_file():
            truth_dir = d / "sitl"
    elif (d / TICK).is_file():
        comp = d
    else:
        raise ReviewError(f"{d}: no companion log here ({TICK} or companion/{TICK})")
    if truth_dir is not None and not (Path(truth_dir) / TRUTH).is_file():
        raise ReviewError(f"{truth_dir}: no SITL ground truth here ({TRUTH})")
    return comp, (Path(truth_dir) if truth_dir is not None else None)


def _no_estimate_codes() -> list[float]:
    """State codes before the estimator has converged (the estimate is not yet a pose)."""
    from dsam_companion.runtime.statemachine import State
    from dsam_companion.runtime.telemetry import STATE_CODE

    return [float(STATE_CODE[s]) for s in (State.BOOT, State.SENSORS_ALIVE)]


def flight_record(model, tick: np.ndarray, truth: np.ndarray | None) -> dict[str, np.ndarray]:
    """The flight record on the companion's ticks: the SITL's truth interpolated at each tick's
        FC time, or (``truth`` None) the companion's estimate; references and commands from the
        tick log. Quaternions [w, x, y, z]. Without truth, the ticks before the estimator converged
    (BOOT, SENSORS_ALIVE) have no pose: NaN."""
    t = tick["t_fc_s"]
    if truth is not None:
        tt = truth["t_s"]

        def interp(name, width):
            return np.column_stack([np.interp(t, tt, truth[name][:, i]) for i in range(width)])

        q = interp("q", 9)
        forces = {
            "f_normal_world_n": interp("contact_normal_force_world_n", 3),
            "f_friction_world_n": interp("contact_friction_force_world_n", 3),
            "f_disturbance_world_n": interp("disturbance_force_world_n", 3),
        }
        rotor_speed = interp("rotor_speed_rad_s", 4)
    else:
        q = np.column_stack([tick["p_b_est_world_m"], tick["q_IB_est_wxyz"], tick["eta_est_rad"]])
        q[np.isin(tick["state"], _no_estimate_codes())] = np.nan  # not converged yet: no estimate
        unknown = np.full((len(t), 3), np.nan)
        forces = dict.fromkeys(("f_normal_world_n", "f_friction_world_n", "f_disturbance_world_n"), unknown)
        rotor_speed = tick["rotor_speed_rad_s"]
    q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    p_e = np.full((len(t), 3), np.nan)
    n_e = np.full((len(t), 3), np.nan)
    for k in np.flatnonzero(np.all(np.isfinite(q), axis=1)):
        p, R = model.ee_pose(q[k])
        p_e[k], n_e[k] = p, R[:, 0]
    return {
        "t_s": t,
        "p_b_world_m": q[:, 0:3],
        "q_IB_wxyz": q[:, 3:7],
        "eta_rad": q[:, 7:9],
        "p_e_world_m": p_e,
        "n_e_world": n_e,
        "p_e_ref_world_m": tick["p_e_ref_world_m"],
        "n_e_ref_world": tick["n_e_ref_world"],
        "f_n_ref_n": tick["f_n_ref_n"],
        "contact_indicator_ref": tick["contact_indicator_ref"],
        **forces,
        "rotor_cmd_rad_s": tick["rotor_cmd_rad_s"],
        "rotor_speed_rad_s": rotor_speed,
        "joint_cmd_rad": tick["joint_cmd_rad"],
        "nmpc_ok": tick["nmpc_ok"],
        "f_ext_est_world_n": tick["f_ext_est_world_n"],
        "state": tick["state"],
    }


def evaluate_flight(
    out: Path, camp, companion_dir: Path, truth_dir: Path | None, *, extra: dict, wall_s: float
) -> dict:
    """Record, metrics and figures of one flight into ``out`` (``record.npz``, ``metrics.json``,
    ``figures/``) from the companion's logs and, when given, the SITL's truth; ``extra`` joins
    the metrics (e.g. the companion's own timing). Returns the metrics as written."""
    from dsam_companion.config.vehicle import load_vehicle
    from dsam_companion.io.log import read_structured_log
    from dsam_companion.model import DSAMModel
    from dsam_companion.runtime.companion import STATE_CODE
    from dsam_companion.runtime.statemachine import State

    from .metrics import compute_metrics, jsonable
    from .plots import metric_window, plot_all

    vehicle = load_vehicle(camp.vehicle)
    tick = read_structured_log(companion_dir)["tick"]
    truth = read_structured_log(truth_dir)["truth"] if truth_dir is not None else None
    record = flight_record(DSAMModel(vehicle), tick, truth)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "record.npz", **record)
    traj = tick["state"] == float(STATE_CODE[State.TRAJECTORY])
    if not np.any(traj):
        raise ValueError("the flight has no trajectory phase")
    sel = {k: v[traj] for k, v in record.items()}
    m = compute_metrics(
        sel,
        speed_min_rad_s=vehicle.rotors.speed_min_rad_s,
        speed_max_rad_s=vehicle.rotors.speed_max_rad_s,
        wall_time_s=wall_s,
    )
    t = record["t_s"]
    m = {"campaign": camp.name, "scheme": camp.scheme, "source": "truth" if truth is not None else "estimate",
         **m, **extra}  # fmt: skip
    m["sim_time_s"] = float(t[-1] - t[0])
    m = jsonable(m)
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    plot_all(
        [(camp.scheme if truth is not None else f"{camp.scheme} (estimate)", record)],
        out / "figures",
        speed_max_rad_s=vehicle.rotors.speed_max_rad_s,
        speed_min_rad_s=vehicle.rotors.speed_min_rad_s,
        metric_window_s=metric_window(record),
    )
    return m


def log_latency(companion_dir: Path) -> dict:
    """Tick latency from the companion's tick log (every tick armed and in flight; on the ground
    the ticks at `logging.idle_tick_rate_hz`)."""
    from dsam_companion.io.log import read_structured_log

    lat = read_structured_log(companion_dir)["tick"]["latency_s"]
    lat = lat[np.isfinite(lat)]
    if not lat.size:
        return {"log_ticks": 0}
    return {
        "log_ticks": int(lat.size),
        "log_latency_median_ms": float(np.median(lat) * 1e3),
        "log_latency_p99_ms": float(np.quantile(lat, 0.99) * 1e3),
        "log_latency_max_ms": float(lat.max() * 1e3),
    }


def review(
    log_dir: str | Path, *, campaign: str | None = None, truth_dir=None, out=None
) -> tuple[Path, dict]:
    """Review one flight (see the module doc); returns the output directory and the metrics."""
    from dsam_companion.config.campaign import load_campaign

    log_dir = Path(log_dir)
    comp, truth = find_logs(log_dir, Path(truth_dir) if truth_dir is not None else None)
    if campaign is None:
        own = log_dir / "params" / "campaign.toml"
        if not own.is_file():
            raise ReviewError(
                f"{log_dir}: which campaign flew it? give --campaign NAME (no params/campaign.toml)"
            )
        campaign = str(own)
    camp = load_campaign(campaign)
    out_dir = Path(out) if out is not None else log_dir / "review"
    metrics = evaluate_flight(out_dir, camp, comp, truth, extra=log_latency(comp), wall_s=float("nan"))
    return out_dir, metrics


def cmd_review(args) -> int:
    from dsam_companion.config.core import ParameterError
    from dsam_companion.io.log import LogError

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(MISSING_EXTRA, file=sys.stderr)
        return 2
    try:
        out, m = review(args.log_dir, campaign=args.campaign, truth_dir=args.truth, out=args.out)
    except (ReviewError, ParameterError, LogError, KeyError, ValueError, OSError) as exc:
        print(f"dsam-companion review: {_one_line(exc)}", file=sys.stderr)
        return 2
    print(json.dumps(m, indent=2))
    print(f"dsam-companion review: record, metrics ({m['source']}) and figures in {out}")
    return 0


def _one_line(exc: Exception) -> str:
    text = str(exc) if not isinstance(exc, KeyError) else f"the log has no {exc} channel or field"
    return " ".join(text.split())


def flight_results(d: Path) -> Path:
    """The directory holding a flight's ``metrics.json`` and ``record.npz``: ``d`` itself (a
    loopback run, a ``dsam-sim run`` output, a review) or ``d/review``."""
    for c in (d, d / "review"):
        if (c / "metrics.json").is_file() and (c / "record.npz").is_file():
            return c
    raise ReviewError(f"{d}: no metrics.json and record.npz here nor in review/ (dsam-companion review {d})")


def compare_flights(dirs: list[str | Path], out: str | Path, table) -> str:
    """``dsam-sim compare DIR DIR ...``: each flight's metrics side by side in
    ``out/comparison.md`` (one row per flight, with where its metrics come from) and the figures
    overlaid in ``out/figures/`` (each flight on its own time axis; the shading and phases are
    the first flight's). ``table(rows, first column)``: the Markdown table of ``[(label,
    metrics)]`` (``dsam-sim``'s, as for its other comparisons). Returns the Markdown."""
    from .plots import plot_all
    from .record import load_record

    found = [flight_results(Path(d)) for d in dirs]  # every directory checked before writing
    labels = _labels([Path(d) for d in dirs])
    rows, records = [], []
    for label, d in zip(labels, found, strict=True):
        m = json.loads((d / "metrics.json").read_text())
        rows.append((label, m))
        records.append((label, load_record(d / "record.npz")))
    lines = [f"- {label}: `{d}`, {m.get('campaign') or m.get('experiment', '?')}, {m.get('scheme', '?')}, "
             f"metrics from the {m.get('source', 'truth')}" for (label, m), d in zip(rows, found, strict=True)]  # fmt: skip
    text = "# Flights compared\n\n" + "\n".join(lines) + "\n\n" + table(rows, "flight")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.md").write_text(text)
    plot_all(records, out / "figures")
    return text


def _labels(dirs: list[Path]) -> list[str]:
    """Short unique labels: the directory names, with their parents where names repeat."""
    labels = [d.resolve().name for d in dirs]
    if len(set(labels)) < len(labels):
        labels = [f"{d.resolve().parent.name}/{d.resolve().name}" for d in dirs]
    if len(set(labels)) < len(labels):
        labels = [f"{i + 1}: {lab}" for i, lab in enumerate(labels)]
    return labels


def register(sub) -> None:
    """Add ``review`` to ``dsam-companion``'s subcommands (the ``dsam_companion.commands``
    entry point: the flight package's CLI finds it without importing this package)."""
    p = sub.add_parser("review", help="record, metrics and figures of a flight from its logs")
    p.add_argument(
        "log_dir", metavar="LOGDIR", help="a loopback run directory or a companion run (fly --log-dir)"
    )
    p.add_argument(
        "--campaign", default=None, help="the campaign flown (default: LOGDIR/params/campaign.toml)"
    )
    p.add_argument(
        "--truth",
        default=None,
        metavar="SITL_LOGDIR",
        help="the dsam-sitl --log-dir beside it (default: LOGDIR/sitl when present, else none)",
    )
    p.add_argument("--out", default=None, help="output directory (default LOGDIR/review)")
    p.set_defaults(run=cmd_review)


__all__ = [
    "ReviewError",
    "compare_flights",
    "evaluate_flight",
    "find_logs",
    "flight_record",
    "register",
    "review",
]
