"""The house's size rules, read with ``ast``: no module of the flight package over 600 lines,
no function anywhere (flight package, sitl, experiments, tools) over 80 lines -- except
generated code, and unrolled numeric code that says so in the first line of its docstring."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _files(pkg: str):
    return [p for p in sorted((ROOT / pkg).rglob("*.py")) if "generated" not in p.parts]


def long_functions(path: Path, limit: int = MAX_FUNCTION_LINES, root: Path = ROOT) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            doc = (ast.get_docstring(node) or "").strip().splitlines()
            if n > limit and not (doc and "unrolled" in doc[0].lower()):
                out.append(f"{path.relative_to(root)}:{node.lineno} {node.name} ({n} lines)")
    return out


def test_no_flight_module_over_600_lines():
    big = [
        f"{p.relative_to(ROOT)} ({n})"
        for p in _files("dsam_companion")
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    ]
    assert not big, big


def test_no_function_over_80_lines():
    long = [
        f
        for pkg in ("dsam_companion", "sitl", "experiments", "tools")
        for p in _files(pkg)
        for f in long_functions(p)
    ]
    assert not long, "\n".join(long)


def test_the_rule_sees_a_long_function_and_the_unrolled_mark(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    f = tmp_path / "m.py"
    f.write_text(f'def a():\n{body}\n\n\ndef b():\n    """Unrolled on purpose."""\n{body}\n')
    found = long_functions(f, root=tmp_path)
    assert len(found) == 1 and " a " in found[0]
