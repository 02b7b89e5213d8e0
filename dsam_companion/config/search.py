"""Where named parameter sets come from: the shipped sets (package data), a site directory
and ``$DSAM_PARAMS_DIR``, the first match winning (:func:`resolve_param_file`)."""

from __future__ import annotations

from pathlib import Path

from .core import ParameterError

SITE_PARAMS_DIR = Path("/etc/dsam-companion")  # a lab's own sets on the vehicle, over the shipped ones


def params_dir() -> Path:
    """The parameter sets shipped with the package (``dsam_companion/params/``, package data
    read through :mod:`importlib.resources`)."""
    from importlib.resources import files

    return Path(str(files("dsam_companion") / "params"))


def params_dirs() -> list[Path]:
    """Where a named parameter set is looked up, the first match winning: every directory of
    ``$DSAM_PARAMS_DIR`` (``os.pathsep``-separated), the site directory ``/etc/dsam-companion``
    (when it exists), then the shipped sets. Each holds ``<kind>/<name>.toml``."""
    import os

    env = os.environ.get("DSAM_PARAMS_DIR", "")
    dirs = [Path(d) for d in env.split(os.pathsep) if d]
    if SITE_PARAMS_DIR.is_dir():
        dirs.append(SITE_PARAMS_DIR)
    dirs.append(params_dir())
    return dirs


def available_param_sets(kind: str) -> dict[str, Path]:
    """{name: file} of every ``kind`` set on the search path (:func:`params_dirs`), the first
    directory's winning. Empty when no directory has one: callers report that, see
    :func:`resolve_param_file`."""
    found: dict[str, Path] = {}
    for d in params_dirs():
        for f in sorted((d / kind).glob("*.toml")):
            found.setdefault(f.stem, f)
    return found


def resolve_param_file(kind: str, name_or_path: str | Path) -> Path:
    """``resolve_param_file("vehicle", "sim_nominal")`` -> the first ``vehicle/sim_nominal.toml``
    on the search path (:func:`params_dirs`); an existing path, or a name ending in ``.toml``,
    is a path and returned as it is."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    sets = available_param_sets(kind)
    if name_or_path in sets:
        return sets[str(name_or_path)]
    where = ", ".join(str(d / kind) for d in params_dirs())
    if not sets:
        raise ParameterError(
            Path(kind) / f"{name_or_path}.toml",
            "<file>",
            f"no {kind} parameter sets at all in {where}: the installation is incomplete, or "
            "DSAM_PARAMS_DIR names the wrong directory",
        )
    raise ParameterError(
        Path(kind) / f"{name_or_path}.toml",
        "<file>",
        f"no {kind} parameter set named {name_or_path!r} in {where}; available: {sorted(sets)}",
    )
