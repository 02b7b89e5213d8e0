"""A study expanded into its tasks: one flight each (experiment x case x sample x scheme), with
every value it flies fixed before anything is flown, so that the result of a task depends on
the study file alone, never on the worker or the order in which workers take tasks.

Seeds: ``numpy.random.SeedSequence(study.seed).spawn(samples)`` gives one sequence per sample;
its first child draws the sample's random values (in the order of ``[vary]``), its second the
plant's seed. A study without random variations flies each experiment with its own seed (a
study of grids is then the experiment's ``dsam-sim run`` / ``compare``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from dsam_companion.config.core import ParameterError, ParameterWarning, vary
from dsam_companion.config.experiment import ExperimentParams, load_experiment
from dsam_companion.config.study import StudyParams, Variation

from ..metrics import compute_metrics
from ..runner import ParamSets, apply_case, case_label, load_param_sets, sweep_cases

EXPERIMENT_ROOTS = ("trajectory", "scheme")
SET_ROOTS = ("truth", "sitl", "controller")


@dataclass(frozen=True)
class Task:
    """One flight of a study. ``case``: the experiment's keys set for it (its sweep case, the
    grid's and the draws' experiment keys, the feedback, the plant seed); ``overrides``: (root,
    key, apply, value) over the parameter sets; ``values``: every varied value, for the table."""

    index: int
    task_id: str
    experiment: str
    experiment_name: str
    label: str
    sample: int
    scheme: str
    seed: int
    duration_s: float
    case: tuple[tuple[str, Any], ...]
    overrides: tuple[tuple[str, str, str, Any], ...]
    values: tuple[tuple[str, Any], ...]
    log: str = ""  # the flight's directory, default <out>/runs/<task_id>
    plots: bool = False  # the flight's figures too


def experiment_task(
    source: str, case: dict[str, Any], scheme: str, log: str, index: int = 0, *, feedback: str | None = None
) -> Task:
    """A task that flies one case of an experiment file as it is (``dsam-sim run`` / ``compare``):
    its own seed, its record, metrics and figures into ``log``; ``feedback`` ("truth" or
    "estimate") over the file's ``[scheme] state_feedback`` (None: the file's)."""
    if feedback is not None:
        case = {**case, "scheme.state_feedback": feedback}
    exp = apply_case(load_experiment(source), case)
    label = case_label(case)
    return Task(
        index=index,
        task_id=_task_id([str(source), sorted(case.items()), scheme, exp.duration_s]),
        experiment=str(source),
        experiment_name=exp.name,
        label=label,
        sample=0,
        scheme=scheme,
        seed=exp.seed,
        duration_s=exp.duration_s,
        case=tuple(case.items()),
        overrides=(),
        values=tuple(case.items()),
        log=str(log),
        plots=True,
    )


def metric_names() -> tuple[str, ...]:
    """The keys of :func:`experiments.metrics.compute_metrics` (from a one-sample record)."""
    z = np.zeros((1, 3))
    rec = {
        "t_s": np.zeros(1),
        "p_e_world_m": z,
        "p_e_ref_world_m": z,
        "n_e_world": z + [0.0, 0.0, 1.0],
        "n_e_ref_world": z + [0.0, 0.0, 1.0],
        "f_normal_world_n": z,
        "contact_indicator_ref": np.zeros(1),
        "f_n_ref_n": np.zeros(1),
        "rotor_cmd_rad_s": np.ones((1, 4)),
    }
    return tuple(compute_metrics(rec, speed_min_rad_s=0.0, speed_max_rad_s=10.0))


def _split(key: str) -> tuple[str, str, int | None]:
    root, _, rest = key.partition(".")
    index = None
    if rest.endswith("]"):
        rest, _, idx = rest[:-1].partition("[")
        index = int(idx)
    return root, rest, index


def apply_overrides(sets: ParamSets, overrides) -> ParamSets:
    """``sets`` with every (root, key, apply, value) of ``overrides`` set: ``truth`` on the plant's
    vehicle, ``sitl`` on the world, ``controller`` on the tuning. ``scale`` multiplies the set's
    value (every element of an array without ``[i]``). Raises ParameterError (in memory) for a
    value out of range, KeyError for a key that names nothing."""
    groups: dict[str, dict[str, Any]] = {r: {} for r in SET_ROOTS}
    current = {"truth": sets.plant_vehicle, "sitl": sets.sitl, "controller": sets.controller}
    for root, key, apply, value in overrides:
        _, path, index = _split(f"{root}.{key}")
        old = groups[root].get(path, _get(current[root], path))
        if isinstance(old, np.ndarray):
            new = np.array(old, dtype=float)
            target = slice(None) if index is None else index
            new[target] = new[target] * value if apply == "scale" else value
        elif index is not None:
            raise KeyError(f"{root}.{key}: [{index}] on a value that is not an array")
        else:
            new = old * value if apply == "scale" else value
        groups[root][path] = new
    with warnings.catch_warnings():  # the files' own warnings were shown when they were loaded
        warnings.simplefilter("ignore", ParameterWarning)
        out = {r: vary(current[r], **groups[r]) if groups[r] else current[r] for r in SET_ROOTS}
    return ParamSets(sets.vehicle, out["controller"], out["sitl"], out["truth"])


def _get(obj, path: str):
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {f.name for f in dataclasses.fields(obj)}:
            raise KeyError(path)
        obj = getattr(obj, part)
    if dataclasses.is_dataclass(obj):
        raise KeyError(f"{path} is a section, not a value")
    return obj


def _task_id(parts: list[Any]) -> str:
    """A hash of everything a task flies: the Dask key (two studies on one scheduler never share
    a result) and the resume key (a row of a changed study is flown again)."""
    return hashlib.sha256(json.dumps(parts, default=str).encode()).hexdigest()[:16]


def _check_keys(study: StudyParams, exp: ExperimentParams, sets: ParamSets, metrics: tuple) -> None:
    """Every varied key names a parameter (tried at its file value), every metric exists: one
    ParameterError naming the study file and the key before anything is flown."""
    for v in study.vary:
        root, path, index = _split(v.key)
        try:
            if root in EXPERIMENT_ROOTS:
                apply_case(exp, {v.key: v.arg("values")[0] if "values" in dict(v.args) else _probe(exp, v)})
            else:
                apply_overrides(sets, [(root, v.key.partition(".")[2], "scale", 1.0)])
        except (KeyError, TypeError, IndexError) as exc:
            raise ParameterError(
                study.source, f"vary.{v.key}", f"names no parameter of {exp.name} ({exc})"
            ) from None
        except ParameterError as exc:
            raise ParameterError(study.source, f"vary.{v.key}", f"{exc.key}: {exc.rule}") from None
    for m in study.metrics:
        if m not in metrics:
            raise ParameterError(
                study.source, "metrics", f"unknown metric {m!r} (known: {', '.join(metrics)})"
            )


def _probe(exp: ExperimentParams, v: Variation):
    root, path, _ = _split(v.key)
    if root == "trajectory":
        args = dict(exp.trajectory.args)
        name = path.removeprefix("args.")
        if not path.startswith("args.") or name not in args:
            raise KeyError(f"{v.key} (the experiment's trajectory.args are {sorted(args)})")
        return args[name]
    return getattr(exp.scheme, path)


def draws(study: StudyParams) -> list[tuple[dict[str, Any], int]]:
    """Per sample: {key: drawn value} and the plant seed derived from the study's seed."""
    out = []
    for child in np.random.SeedSequence(study.seed).spawn(study.samples):
        draw_ss, plant_ss = child.spawn(2)
        rng = np.random.default_rng(draw_ss)
        values = {v.key: v.draw(rng) for v in study.random}
        out.append((values, int(plant_ss.generate_state(1)[0])))
    return out


def plan_study(study: StudyParams) -> list[Task]:
    """Every task of ``study``, in a fixed order; raises ParameterError for a bad study."""
    metrics = metric_names()
    samples = draws(study)
    grid = study.grid
    grid_points = [
        dict(zip([g.key for g in grid], vals, strict=True))
        for vals in itertools.product(*(g.arg("values") for g in grid))
    ]
    tasks: list[Task] = []
    for path in study.experiment_files():
        exp = load_experiment(path)
        if study.duration_s > exp.duration_s:
            raise ParameterError(
                study.source, "duration_s", f"must be <= {exp.name}'s duration_s ({exp.duration_s:g} s)"
            )
        _check_keys(study, apply_case(exp, sweep_cases(exp)[0]), load_param_sets(exp), metrics)
        for case, point in itertools.product(sweep_cases(exp), grid_points):
            for i, (drawn, plant_seed) in enumerate(samples):
                values = {**point, **drawn}
                seed = plant_seed if study.random else exp.seed
                exp_keys = {
                    vv.key: _probe(exp, vv) * values[vv.key] if vv.apply == "scale" else values[vv.key]
                    for vv in study.vary
                    if vv.key.split(".")[0] in EXPERIMENT_ROOTS
                }
                full_case = {**case, **exp_keys, "scheme.state_feedback": study.feedback, "seed": seed}
                overrides = []
                for vv in study.vary:
                    root = vv.key.split(".")[0]
                    if root in SET_ROOTS:
                        overrides.append((root, vv.key.partition(".")[2], vv.apply, values[vv.key]))
                label = case_label({**case, **point})
                for scheme in study.schemes:
                    ident = [
                        str(path),
                        label,
                        i,
                        scheme,
                        sorted(full_case.items()),
                        overrides,
                        study.duration_s,
                    ]
                    tasks.append(
                        Task(
                            index=len(tasks),
                            task_id=_task_id(ident),
                            experiment=str(path),
                            experiment_name=exp.name,
                            label=label,
                            sample=i,
                            scheme=scheme,
                            seed=seed,
                            duration_s=study.duration_s or exp.duration_s,
                            case=tuple(full_case.items()),
                            overrides=tuple(overrides),
                            values=tuple({**case, **values}.items()),
                        )
                    )
    return tasks


__all__ = ["Task", "apply_overrides", "draws", "experiment_task", "metric_names", "plan_study"]
