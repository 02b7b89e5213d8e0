"""The plant must stay independent of the controller's model: sitl/ may use dsam_companion.config
and .io, never .model, .estimation or .control (checked on the imports of every module)."""

from __future__ import annotations

import ast
from pathlib import Path

import sitl

FORBIDDEN = ("dsam_companion.model", "dsam_companion.estimation", "dsam_companion.control")


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def test_sitl_never_imports_the_model_estimation_or_control():
    files = sorted(Path(sitl.__file__).parent.glob("*.py"))
    assert len(files) >= 8
    for f in files:
        mods = imported_modules(f)
        bad = [m for m in mods if any(m == x or m.startswith(x + ".") for x in FORBIDDEN)]
        assert bad == [], f"{f.name} imports {bad}"
        assert not any(m in ("dsam_companion",) for m in mods), f"{f.name} imports the whole package"


def test_importing_the_plant_loads_none_of_them():
    import subprocess
    import sys

    code = (
        "import sys, sitl.plant, sitl.run, sitl.stabiliser\n"
        "bad = [m for m in sys.modules if m.startswith(" + repr(FORBIDDEN) + ")]\n"
        "print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
