"""The layout rules of the io layer: small modules and functions, and a config layer that never
reaches up into io (config -> model -> reference/estimation/control -> io -> runtime)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dsam_companion
from dsam_companion.config import link as link_config
from dsam_companion.io.dialect.generated import dsam

PACKAGE = Path(dsam_companion.__file__).resolve().parent
IO = PACKAGE / "io"
CONFIG = PACKAGE / "config"
GENERATED = IO / "dialect" / "generated"  # mavgen's output, not written by hand
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _io_modules() -> list[Path]:
    return sorted(p for p in IO.rglob("*.py") if GENERATED not in p.parents)


def _imported_modules(path: Path, package: str) -> set[str]:
    """The absolute names of the modules (and of the names imported from them) that ``path``,
    a module of ``package``, imports."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{alias.name}" for alias in node.names)
    return out


def _imports_io(path: Path, package: str) -> list[str]:
    return sorted(
        m
        for m in _imported_modules(path, package)
        if m == "dsam_companion.io" or m.startswith("dsam_companion.io.")
    )


def test_the_io_modules_are_found() -> None:
    names = {p.relative_to(IO).as_posix() for p in _io_modules()}
    assert {"log/__init__.py", "mavlink/__init__.py", "mavlink/codec.py", "mocap.py"} <= names


@pytest.mark.parametrize("path", _io_modules(), ids=lambda p: p.relative_to(IO).as_posix())
def test_io_module_is_under_the_line_limit(path: Path) -> None:
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n < MAX_MODULE_LINES, f"{path.relative_to(PACKAGE)} has {n} lines (limit {MAX_MODULE_LINES})"


@pytest.mark.parametrize("path", _io_modules(), ids=lambda p: p.relative_to(IO).as_posix())
def test_io_functions_are_under_the_line_limit(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    long = [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(tree)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, f"{path.relative_to(PACKAGE)}: functions over {MAX_FUNCTION_LINES} lines: {long}"


@pytest.mark.parametrize("path", sorted(CONFIG.glob("*.py")), ids=lambda p: p.name)
def test_config_imports_nothing_from_io(path: Path) -> None:
    assert _imports_io(path, "dsam_companion.config") == []


@pytest.mark.parametrize(
    "source",
    [
        "from ..io.dialect.generated import dsam\n",
        "from .. import io\n",
        "import dsam_companion.io.mavlink\n",
        "def f():\n    from dsam_companion.io import log\n",
    ],
)
def test_the_import_check_sees_every_spelling(tmp_path: Path, source: str) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text(source)
    assert _imports_io(bad, "dsam_companion.config")
    ok = tmp_path / "ok.py"
    ok.write_text("from .core import spec\nimport numpy as np\nfrom ..model import state\n")
    assert _imports_io(ok, "dsam_companion.config") == []


@pytest.mark.parametrize(
    ("names", "prefix"),
    [(link_config.MAV_TYPE_NAMES, "MAV_TYPE_"), (link_config.MAV_AUTOPILOT_NAMES, "MAV_AUTOPILOT_")],
)
def test_config_heartbeat_enum_names_match_the_dialect(names: frozenset[str], prefix: str) -> None:
    """config/link.py writes out the dialect's MAV_TYPE / MAV_AUTOPILOT names (it may not import
    io); a regenerated dialect that adds or removes one fails here."""
    in_dialect = {n for n in dir(dsam) if n.startswith(prefix) and isinstance(getattr(dsam, n), int)}
    assert set(names) == in_dialect
