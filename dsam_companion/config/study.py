"""Study parameter set (``params/studies/*.toml``): a campaign of simulated flights that flies
one or more experiments with several schemes over varied parameters, for ``dsam-sim study``.

A study names its experiments, the schemes, the number of random samples and the seed, the
state feedback, the metrics to collect, and a ``[vary]`` table with one sub-table per varied
parameter::

    [vary."truth.base.mass_kg"]        # the plant's true base mass (the controller keeps its model)
    distribution = "uniform"           # uniform | normal | lognormal | choice | grid
    low = 0.85
    high = 1.15
    apply = "scale"                    # scale: the draw multiplies the file's value; set: replaces it

Keys start with the parameter set they change: ``truth.`` (the plant's vehicle: the file the
experiment names, before the SITL's ``[mismatch]`` factors), ``sitl.`` (the SITL world:
``sitl.disturbances.wind_force_world_n[0]``), ``controller.`` (the tuning: NMPC weights, INDI
gains), ``trajectory.args.`` and ``scheme.`` (the experiment's own keys, as in its ``[sweep]``).
An array key without ``[i]`` takes a scalar draw in every element. Each distribution needs its
own keys: uniform ``low < high``; normal ``mean``, ``std > 0``; lognormal ``median > 0``,
``sigma > 0`` (median * exp(sigma * z)); choice and grid a non-empty list ``values``. Random
keys are drawn once per sample (the same draw for every scheme and grid point: schemes are
compared on the same vehicles); grid keys, with the experiments' own sweeps, multiply the
samples. Whether a key names an existing parameter is checked when the study is planned, before
anything is flown (``experiments.study``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .controller import SCHEME_NAMES
from .core import ParamsBase, load_params, param_error, spec
from .experiment import SchemeOptions
from .search import resolve_param_file

DISTRIBUTIONS = ("uniform", "normal", "lognormal", "choice", "grid")
APPLY_MODES = ("set", "scale")
KEY_ROOTS = ("truth", "sitl", "controller", "trajectory", "scheme")
_KEY = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)+(\[\d+\])?$")
_NEEDS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "lognormal": ("median", "sigma"),
    "choice": ("values",),
    "grid": ("values",),
}


def feedback_choices() -> tuple[str, ...]:
    """The state feedback values an experiment's ``[scheme] state_feedback`` accepts."""
    sp = {f.name: f for f in fields(SchemeOptions)}["state_feedback"].metadata["spec"]
    return tuple(sp.choices)


@dataclass(frozen=True)
class Variation:
    """One varied parameter: its dotted ``key`` (with an optional ``[index]``), the distribution
    and its arguments, and whether a draw replaces (``set``) or multiplies (``scale``) the value
    of the file."""

    key: str
    distribution: str
    apply: str
    args: tuple[tuple[str, Any], ...]

    @property
    def is_grid(self) -> bool:
        return self.distribution == "grid"

    def arg(self, name: str) -> Any:
        return dict(self.args)[name]

    def draw(self, rng) -> Any:
        """One value from ``rng`` (a ``numpy.random.Generator``); grids are not drawn."""
        d = self.distribution
        if d == "uniform":
            return float(rng.uniform(self.arg("low"), self.arg("high")))
        if d == "normal":
            return float(rng.normal(self.arg("mean"), self.arg("std")))
        if d == "lognormal":
            return float(self.arg("median") * math.exp(self.arg("sigma") * rng.standard_normal()))
        if d == "choice":
            values = self.arg("values")
            return values[int(rng.integers(len(values)))]
        raise ValueError(f"{self.key}: a grid is not drawn")


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise param_error(key, f"must be a finite number, got {value!r}")
    return float(value)


def _parse_values(value: Any, key: str, apply: str) -> tuple:
    if not isinstance(value, list) or not value:
        raise param_error(key, "must be a non-empty list")
    for v in value:
        if isinstance(v, (Mapping, list)):
            raise param_error(key, f"values must be numbers, strings or booleans, got {v!r}")
        if apply == "scale":
            _number(v, key)
    return tuple(value)


def parse_variation(key: str, table: Any) -> Variation:
    """``[vary."<key>"]`` checked: the key's form, the distribution, its arguments."""
    where = f"vary.{key}"
    if not isinstance(table, Mapping):
        raise param_error(where, "must be a table (distribution = ..., apply = ..., and its arguments)")
    if not _KEY.match(key) or key.split(".")[0] not in KEY_ROOTS:
        raise param_error(
            where, f"the key must be a dotted parameter name starting with one of {list(KEY_ROOTS)}"
        )
    dist = table.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise param_error(f"{where}.distribution", f"must be one of {list(DISTRIBUTIONS)}, got {dist!r}")
    apply = table.get("apply")
    if apply not in APPLY_MODES:
        raise param_error(f"{where}.apply", f"must be one of {list(APPLY_MODES)}, got {apply!r}")
    needs = _NEEDS[dist]
    allowed = {"distribution", "apply", *needs}
    for k in table:
        if k not in allowed:
            raise param_error(
                f"{where}.{k}", f"unknown key for {dist} (allowed: {', '.join(sorted(allowed))})"
            )
    for k in needs:
        if k not in table:
            raise param_error(f"{where}.{k}", f"missing key (required by {dist})")
    if dist in ("choice", "grid"):
        args = {"values": _parse_values(table["values"], f"{where}.values", apply)}
    else:
        args = {k: _number(table[k], f"{where}.{k}") for k in needs}
    if dist == "uniform" and not args["low"] < args["high"]:
        raise param_error(f"{where}.high", f"must be > low ({args['low']:g}), got {args['high']:g}")
    for positive in ("std", "median", "sigma"):
        if positive in args and not args[positive] > 0.0:
            raise param_error(f"{where}.{positive}", f"must be > 0, got {args[positive]:g}")
    return Variation(key, dist, apply, tuple(args.items()))


@dataclass(frozen=True)
class StudyParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str", doc="one line, shown in the study's summary")
    experiments: tuple[str, ...] = spec(
        "str_list", doc="experiment names, or paths relative to this file; each flown with every scheme"
    )
    schemes: tuple[str, ...] = spec("str_list", doc=f"schemes to fly, of {list(SCHEME_NAMES)}")
    samples: int = spec("int", ge=1, le=1_000_000, doc="random draws of the [vary] distributions")
    seed: int = spec("int", ge=0, doc="numpy SeedSequence entropy: draws and plant seeds derive from it")
    duration_s: float = spec(
        "float", ge=0.0, le=600.0, unit="s", doc="flown prefix of each experiment; 0: the experiment's own"
    )
    feedback: str = spec("str", doc="the experiments' [scheme] state_feedback")
    metrics: tuple[str, ...] = spec("str_list", doc="metrics.json keys collected into the result table")
    vary: tuple = ()  # Variation per [vary."<key>"], parsed by from_mapping

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], prefix: str = "") -> StudyParams:
        if not isinstance(data, Mapping):
            raise param_error("<top>", "must be a table")
        data = dict(data)
        raw = data.get("vary")
        if raw is None:
            raise param_error("vary", "missing table (required; an empty [vary] flies the files as they are)")
        if not isinstance(raw, Mapping):
            raise param_error("vary", 'must be a table of [vary."<dotted key>"] tables')
        data["vary"] = tuple(parse_variation(k, v) for k, v in raw.items())
        return super().from_mapping(data, prefix)

    def check(self) -> None:
        if not self.experiments:
            raise param_error("experiments", "must name at least one experiment")
        if not self.schemes:
            raise param_error("schemes", "must name at least one scheme")
        for s in self.schemes:
            if s not in SCHEME_NAMES:
                raise param_error("schemes", f"every scheme must be one of {list(SCHEME_NAMES)}, got {s!r}")
        if len(set(self.schemes)) != len(self.schemes):
            raise param_error("schemes", "must not repeat a scheme")
        choices = feedback_choices()
        if self.feedback not in choices:
            raise param_error("feedback", f"must be one of {list(choices)}, got {self.feedback!r}")
        if not self.metrics:
            raise param_error("metrics", "must name at least one metric")
        if not all(isinstance(v, Variation) for v in self.vary):
            raise param_error("vary", "must hold Variation entries")

    @property
    def grid(self) -> tuple[Variation, ...]:
        return tuple(v for v in self.vary if v.is_grid)

    @property
    def random(self) -> tuple[Variation, ...]:
        return tuple(v for v in self.vary if not v.is_grid)

    def experiment_files(self) -> list[Path]:
        """The experiment files: names on the search path, paths relative to this file."""
        base = Path(self.source).parent
        out = []
        for e in self.experiments:
            p = Path(e).expanduser()
            if (e.endswith(".toml") or "/" in e) and not p.is_absolute():
                p = base / p
            out.append(resolve_param_file("experiments", p if p.suffix == ".toml" else e))
        return out


def load_study(name_or_path: str | Path) -> StudyParams:
    """Load ``params/studies/<name>.toml`` (or a path)."""
    return load_params(StudyParams, resolve_param_file("studies", name_or_path))
