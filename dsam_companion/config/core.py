"""Loading, layering and validation of parameter files: the one home for all of it.

Every parameter set of the project (vehicle, controller, SITL world, link, experiment) is a
frozen dataclass derived from :class:`ParamsBase`. Its fields carry a :func:`spec` that says
what the value must be (kind, shape, range, unit). The same checks run whether the object is
built from a TOML file by :func:`load_params` or varied in memory with
``dataclasses.replace`` — so a bad value is caught in one place, with one message.

A bad value raises :class:`ParameterError`, which names the file, the dotted key and the rule
that was broken. Values that are usable but physically suspicious emit a
:class:`ParameterWarning` instead.

Layering: a TOML file may contain a top-level ``extends = "other.toml"`` (a path relative to the
file itself). The base is loaded first (recursively) and the file's own tables are merged over
it key by key; an error names the file in which the offending key was set.

Assumptions: a file may contain an ``[assumptions]`` table mapping dotted keys to a one-line
reason; it records values the thesis does not give. Every named key must exist and every
reason must be a non-empty string; the table is kept on the object as ``assumptions``.
"""

from __future__ import annotations

import contextvars
import dataclasses
import math
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np

IN_MEMORY = "<in-memory>"
_current_file: contextvars.ContextVar[str] = contextvars.ContextVar("dsam_param_file", default=IN_MEMORY)


class ParameterError(ValueError):
    """A parameter file (or an in-memory parameter set) breaks a rule.

    Attributes: ``file`` (path or ``<in-memory>``), ``key`` (dotted), ``rule`` (what is required).
    """

    def __init__(self, file: str | Path, key: str, rule: str):
        self.file = str(file)
        self.key = key
        self.rule = rule
        super().__init__(f"{self.file}: '{key}': {rule}")


class ParameterWarning(UserWarning):
    """A value that is usable but physically suspicious (for example an inertia tensor that no
    rigid body can have). Attributes like :class:`ParameterError`."""

    def __init__(self, file: str | Path, key: str, message: str):
        self.file = str(file)
        self.key = key
        self.message = message
        super().__init__(f"{self.file}: '{key}': {message}")


def param_error(key: str, rule: str) -> ParameterError:
    """An error for ``key`` in the file being loaded now (or ``<in-memory>``)."""
    return ParameterError(_current_file.get(), key, rule)


def param_warning(key: str, message: str) -> None:
    warnings.warn(ParameterWarning(_current_file.get(), key, message), stacklevel=3)


# --------------------------------------------------------------------------------------------
# Field specifications
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Frequency:
    """A frequency whose unit is part of its value: ``{ value = 60.0, unit = "rad/s" }``.

    The simulation tables give filter cut-offs in rad/s, the vehicle tables in Hz; nothing is
    converted silently: ask for :attr:`hz` or :attr:`rad_s` explicitly.
    """

    value: float
    unit: str  # "Hz" or "rad/s"

    UNITS: ClassVar[tuple[str, ...]] = ("Hz", "rad/s")

    @property
    def hz(self) -> float:
        return self.value if self.unit == "Hz" else self.value / (2.0 * math.pi)

    @property
    def rad_s(self) -> float:
        return self.value if self.unit == "rad/s" else self.value * 2.0 * math.pi

    def __str__(self) -> str:
        return f"{self.value:g} {self.unit}"


@dataclass(frozen=True)
class Spec:
    kind: str  # float | int | bool | str | array | frequency | str_list | table
    shape: tuple[int, ...] | None = None
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[Any, ...] | None = None
    unit: str = ""
    doc: str = ""
    # the kind of parameter set a "str" value names ("vehicle", "link", ...): a name, or a path;
    # a relative path is relative to the file that set it (load_params anchors it there)
    ref: str = ""

    def describe_range(self) -> str:
        parts = []
        if self.gt is not None:
            parts.append(f"> {self.gt:g}")
        if self.ge is not None:
            parts.append(f">= {self.ge:g}")
        if self.lt is not None:
            parts.append(f"< {self.lt:g}")
        if self.le is not None:
            parts.append(f"<= {self.le:g}")
        return " and ".join(parts)

    def _check_range(self, arr: np.ndarray, key: str) -> None:
        ok = np.ones(arr.shape, dtype=bool)
        if self.gt is not None:
            ok &= arr > self.gt
        if self.ge is not None:
            ok &= arr >= self.ge
        if self.lt is not None:
            ok &= arr < self.lt
        if self.le is not None:
            ok &= arr <= self.le
        if not np.all(ok):
            what = "value" if arr.ndim == 0 else "every element"
            raise param_error(key, f"{what} must be {self.describe_range()}{self._unit()} (got {_fmt(arr)})")

    def _unit(self) -> str:
        return f" {self.unit}" if self.unit else ""

    def coerce(self, value: Any, key: str) -> Any:
        """Check ``value`` against this spec and return it in canonical form."""
        method = getattr(self, f"_coerce_{self.kind}", None)
        if method is None:
            raise AssertionError(f"unknown spec kind {self.kind}")
        return method(value, key)

    def _coerce_bool(self, value: Any, key: str) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            raise param_error(key, f"must be a boolean (true/false), got {type(value).__name__}")
        return bool(value)

    def _coerce_str(self, value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise param_error(key, f"must be a string, got {type(value).__name__}")
        if self.choices is not None and value not in self.choices:
            raise param_error(key, f"must be one of {list(self.choices)}, got {value!r}")
        return value

    def _coerce_table(self, value: Any, key: str) -> dict:
        # a free-form table of scalars / arrays / strings (e.g. keyword arguments); the owning
        # section's check() validates its keys against what consumes them
        if not isinstance(value, Mapping):
            raise param_error(key, "must be a table")
        out = {}
        for name, item in value.items():
            if isinstance(item, Mapping):
                raise param_error(f"{key}.{name}", "nested tables are not allowed here")
            if isinstance(item, float) and not math.isfinite(item):
                raise param_error(f"{key}.{name}", f"must be finite, got {item}")
            if (
                isinstance(item, list)
                and item
                and (all(isinstance(x, str) for x in item) or all(isinstance(x, bool) for x in item))
            ):
                item = tuple(item)
            elif isinstance(item, list):
                arr = _as_float_array(item, f"{key}.{name}") if item else np.zeros(0)
                if not np.all(np.isfinite(arr)):
                    raise param_error(f"{key}.{name}", "every element must be finite")
                item = tuple(arr.tolist())
            out[name] = item
        return dict(out)

    def _coerce_str_list(self, value: Any, key: str) -> tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise param_error(key, "must be a list of strings")
        return tuple(value)

    def _coerce_int(self, value: Any, key: str) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise param_error(key, f"must be an integer, got {type(value).__name__}")
        self._check_range(np.asarray(value), key)
        if self.choices is not None and int(value) not in self.choices:
            raise param_error(key, f"must be one of {list(self.choices)}, got {value}")
        return int(value)

    def _coerce_float(self, value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise param_error(key, f"must be a number{self._unit()}, got {type(value).__name__}")
        v = float(value)
        if not math.isfinite(v):
            raise param_error(key, f"must be finite, got {v}")
        self._check_range(np.asarray(v), key)
        if self.choices is not None and v not in self.choices:
            raise param_error(key, f"must be one of {list(self.choices)}, got {v:g}")
        return v

    def _coerce_array(self, value: Any, key: str) -> np.ndarray:
        arr = _as_float_array(value, key)
        if self.shape is not None and arr.shape != self.shape:
            raise param_error(key, f"must have shape {_shape(self.shape)}, got {_shape(arr.shape)}")
        if not np.all(np.isfinite(arr)):
            raise param_error(key, "every element must be finite")
        self._check_range(arr, key)
        if self.choices is not None and not np.all(np.isin(arr, self.choices)):
            raise param_error(key, f"every element must be one of {list(self.choices)}")
        arr = arr.copy()
        arr.setflags(write=False)
        return arr

    def _coerce_frequency(self, value: Any, key: str) -> Frequency:
        if isinstance(value, Frequency):
            val, unit = value.value, value.unit
        elif isinstance(value, Mapping) and set(value) == {"value", "unit"}:
            val, unit = value["value"], value["unit"]
        else:
            raise param_error(
                key,
                'must be a frequency with its unit, e.g. { value = 60.0, unit = "rad/s" } or unit = "Hz"',
            )
        if unit not in Frequency.UNITS:
            raise param_error(key, f"unit must be one of {list(Frequency.UNITS)}, got {unit!r}")
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
            raise param_error(key, f"value must be a finite number > 0, got {val!r}")
        return Frequency(float(val), unit)


def spec(kind: str, **kw: Any) -> Any:
    """A dataclass field carrying a :class:`Spec` (no default: every key is required)."""
    return field(metadata={"spec": Spec(kind, **kw)})


def section() -> Any:
    """A dataclass field holding a nested parameter section (a :class:`ParamsBase`)."""
    return field(metadata={"section": True})


def _shape(s: tuple[int, ...]) -> str:
    return "scalar" if s == () else "(" + ", ".join(str(n) for n in s) + ")"


def _fmt(arr: np.ndarray) -> str:
    return (
        np.array2string(np.asarray(arr), precision=6, separator=", ") if np.ndim(arr) else f"{float(arr):g}"
    )


def _as_float_array(value: Any, key: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        if value.dtype == bool or not np.issubdtype(value.dtype, np.number):
            raise param_error(key, "must be an array of numbers")
        return value.astype(float)
    if not isinstance(value, (list, tuple)):
        raise param_error(key, f"must be an array of numbers, got {type(value).__name__}")

    def walk(v: Any) -> None:
        if isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise param_error(key, f"must be an array of numbers, found {type(v).__name__} {v!r}")

    walk(value)
    try:
        return np.array(value, dtype=float)
    except ValueError:
        raise param_error(key, "must be a rectangular array (rows of equal length)") from None


# --------------------------------------------------------------------------------------------
# Parameter base class
# --------------------------------------------------------------------------------------------
T = TypeVar("T", bound="ParamsBase")


@dataclass(frozen=True)
class ParamsBase:
    """Base of every parameter section. Subclasses are frozen dataclasses whose fields are
    :func:`spec` or :func:`section` fields; ``_section`` is the dotted prefix of the section in
    its file (used in messages). Override :meth:`check` for rules that involve several fields.
    """

    _section: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            if "spec" in f.metadata:
                object.__setattr__(
                    self, f.name, f.metadata["spec"].coerce(getattr(self, f.name), self.key(f.name))
                )
            elif "section" in f.metadata:
                if not isinstance(getattr(self, f.name), ParamsBase):
                    raise param_error(self.key(f.name), "must be a table")
        self.check()

    @classmethod
    def key(cls, name: str) -> str:
        return f"{cls._section}.{name}" if cls._section else name

    def check(self) -> None:
        """Rules across fields; raise :func:`param_error` / call :func:`param_warning`."""

    # -- provenance (set by load_params on the top-level object; in-memory variants have none) --
    @property
    def source(self) -> str:
        """The file this set was loaded from (the last of its ``extends`` chain)."""
        return getattr(self, "_source", IN_MEMORY)

    @property
    def assumptions(self) -> dict[str, str]:
        """The ``[assumptions]`` of the file chain: dotted key -> reason."""
        return dict(getattr(self, "_assumptions", {}))

    def _set_provenance(self, source: str, assumptions: dict[str, str]) -> None:
        object.__setattr__(self, "_source", source)
        object.__setattr__(self, "_assumptions", assumptions)

    # -- construction from a plain mapping (parsed TOML) --------------------------------------
    @classmethod
    def from_mapping(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
        if not isinstance(data, Mapping):
            raise param_error(prefix or "<top>", "must be a table")
        known = {f.name: f for f in fields(cls) if f.init}
        for k in data:
            if k not in known:
                raise param_error(_join(prefix, k), f"unknown key (allowed here: {', '.join(sorted(known))})")
        kwargs: dict[str, Any] = {}
        for name, f in known.items():
            if name not in data:
                what = "table" if "section" in f.metadata else "key"
                raise param_error(_join(prefix, name), f"missing {what} (required)")
            if "section" in f.metadata:
                sub_cls = _field_type(cls, f)
                kwargs[name] = sub_cls.from_mapping(data[name], _join(prefix, name))
            else:
                kwargs[name] = data[name]
        return cls(**kwargs)

    def to_mapping(self) -> dict[str, Any]:
        """A plain nested dict (lists for arrays) that :meth:`from_mapping` accepts again."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if not f.init:
                continue
            v = getattr(self, f.name)
            if isinstance(v, ParamsBase):
                out[f.name] = v.to_mapping()
            elif isinstance(v, np.ndarray):
                out[f.name] = v.tolist()
            elif isinstance(v, Frequency):
                out[f.name] = {"value": v.value, "unit": v.unit}
            elif isinstance(v, tuple):
                out[f.name] = list(v)
            else:
                out[f.name] = v
        return out


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _field_type(cls: type, f: dataclasses.Field) -> type[ParamsBase]:
    import typing

    hints = typing.get_type_hints(cls)
    t = hints[f.name]
    if not (isinstance(t, type) and issubclass(t, ParamsBase)):
        raise AssertionError(
            f"section field {cls.__name__}.{f.name} must be annotated with a ParamsBase type"
        )
    return t


def vary(params: T, **dotted: Any) -> T:
    """``dataclasses.replace`` through nested sections: ``vary(v, **{"arm.mass_kg": 0.25})``.

    The result is validated exactly like a loaded file.
    """
    groups: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    for k, val in dotted.items():
        head, _, rest = k.partition(".")
        if rest:
            groups.setdefault(head, {})[rest] = val
        else:
            direct[head] = val
    for head, sub in groups.items():
        direct[head] = vary(getattr(params, head), **sub)
    return dataclasses.replace(params, **direct)


# --------------------------------------------------------------------------------------------
# TOML loading with layering
# --------------------------------------------------------------------------------------------
@dataclass
class LoadedToml:
    data: dict[str, Any]
    sources: dict[str, Path]  # dotted key -> file in which it was last set
    assumptions: dict[str, str]
    chain: list[Path]  # base first


def _flatten_keys(d: Mapping[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        key = _join(prefix, k)
        out.append(key)
        if isinstance(v, Mapping) and not _is_leaf_table(v):
            out.extend(_flatten_keys(v, key))
    return out


def _is_leaf_table(v: Mapping[str, Any]) -> bool:
    # Inline tables that are values (frequencies) are leaves.
    return set(v) == {"value", "unit"}


def _merge(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for k, v in src.items():
        if isinstance(v, Mapping) and not _is_leaf_table(v) and isinstance(dst.get(k), dict):
            _merge(dst[k], v)
        else:
            dst[k] = dict(v) if isinstance(v, Mapping) else v


def read_toml_layered(path: str | Path, _seen: tuple[Path, ...] = ()) -> LoadedToml:
    """Read a TOML file and its ``extends`` chain; returns merged data and where each key came from."""
    path = Path(path).resolve()
    if path in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, path))
        raise ParameterError(path, "extends", f"circular extends chain: {chain}")
    if not path.is_file():
        where = _seen[-1] if _seen else path
        raise ParameterError(where, "extends" if _seen else "<file>", f"file not found: {path}")
    try:
        with path.open("rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(path, "<syntax>", f"not valid TOML: {exc}") from None
    base = raw.pop("extends", None)
    assumptions_raw = raw.pop("assumptions", {})
    if not isinstance(assumptions_raw, Mapping):
        raise ParameterError(path, "assumptions", "must be a table of 'dotted.key' = \"reason\"")
    if base is not None:
        if not isinstance(base, str):
            raise ParameterError(path, "extends", "must be a path (string) relative to this file")
        loaded = read_toml_layered(path.parent / base, (*_seen, path))
        data, sources, assumptions, chain = loaded.data, loaded.sources, loaded.assumptions, loaded.chain
    else:
        data, sources, assumptions, chain = {}, {}, {}, []
    _merge(data, raw)
    for key in _flatten_keys(raw):
        sources[key] = path
    for key, reason in assumptions_raw.items():
        if not isinstance(reason, str) or not reason.strip():
            raise ParameterError(path, f"assumptions.{key}", "the reason must be a non-empty string")
        assumptions[key] = reason
        sources.setdefault(f"assumptions.{key}", path)
    return LoadedToml(data, sources, assumptions, [*chain, path])


def _source_for(key: str, loaded: LoadedToml) -> Path:
    probe = key
    while probe:
        if probe in loaded.sources:
            return loaded.sources[probe]
        probe = probe.rpartition(".")[0]
    return loaded.chain[-1]


def _is_path(value: str) -> bool:
    return value.endswith(".toml") or "/" in value


def _anchor_refs(cls: type, data: Any, loaded: LoadedToml, prefix: str = "") -> None:
    """Every relative path among the values that name parameter sets (``spec(..., ref=...)``)
    made absolute against the directory of the file that set it, in place."""
    if not isinstance(data, dict):
        return
    for f in fields(cls):
        if f.name not in data:
            continue
        key = _join(prefix, f.name)
        if "section" in f.metadata:
            _anchor_refs(_field_type(cls, f), data[f.name], loaded, key)
            continue
        sp = f.metadata.get("spec")
        value = data[f.name]
        if sp is not None and sp.ref and isinstance(value, str) and _is_path(value):
            p = Path(value).expanduser()
            if not p.is_absolute():
                data[f.name] = str(_source_for(key, loaded).parent / p)


def load_params(cls: type[T], path: str | Path) -> T:
    """Load, layer and validate ``path`` into ``cls``. Raises :class:`ParameterError`. A value
    naming another parameter set by a relative path is relative to the file that set it."""
    loaded = read_toml_layered(path)
    _anchor_refs(cls, loaded.data, loaded)
    top = loaded.chain[-1]
    token = _current_file.set(str(top))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ParameterWarning)
            obj = cls.from_mapping(loaded.data)
        all_keys = set(_flatten_keys(loaded.data))
        for key in loaded.assumptions:
            if key not in all_keys:
                raise ParameterError(
                    _source_for(f"assumptions.{key}", loaded),
                    f"assumptions.{key}",
                    "names a key that does not exist",
                )
    except ParameterError as exc:
        if exc.file == str(top) and exc.key not in ("<top>",):
            src = _source_for(exc.key, loaded)
            raise ParameterError(src, exc.key, exc.rule) from None
        raise
    finally:
        _current_file.reset(token)
    for w in caught:
        if isinstance(w.message, ParameterWarning):
            m = w.message
            warnings.warn(ParameterWarning(_source_for(m.key, loaded), m.key, m.message), stacklevel=2)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    obj._set_provenance(str(top), dict(loaded.assumptions))
    return obj
