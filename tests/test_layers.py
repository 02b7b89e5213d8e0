"""The layers of the README's "Layers" table, read from every import of every module with
``ast`` (imports inside functions too): no package imports one it may not, and no module
imports itself back through others (0 cycles).

The table is :data:`ALLOWED` here and the README's; a test below checks that the two agree.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dsam_companion", "sitl", "experiments", "tools", "tests")
FLIGHT = (
    "config",
    "sched",
    "codegen",
    "model",
    "reference",
    "estimation",
    "control",
    "io",
    "runtime",
)

# unit -> the units it may import (besides itself). A unit is a subpackage or top-level module
# of the flight package (dsam_companion.<name>), or one of sitl, experiments, tools, tests.
ALLOWED: dict[str, set[str]] = {
    "config": set(),
    "sched": set(),
    "codegen": {"sched"},
    "model": {"config", "codegen"},
    "reference": {"config", "codegen", "model"},
    "estimation": {"config", "codegen", "model"},
    "control": {"config", "codegen", "model", "reference", "estimation"},
    "io": {"config", "sched"},
    "runtime": {"config", "sched", "codegen", "model", "reference", "estimation", "control", "io"},
    "sitl": {"config", "sched", "io"},
    "experiments": set(FLIGHT) | {"sitl"},
    "tools": set(FLIGHT) | {"sitl", "experiments"},
    "tests": set(FLIGHT) | {"sitl", "experiments", "tools"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            if "generated" not in p.parts:  # the mavgen output imports only pymavlink
                out[_module_name(p)] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The longest known module that ``name`` is or lies in (None: not ours)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _runtime_nodes(tree: ast.AST):
    """Every node, except the bodies of ``if TYPE_CHECKING:`` (imports for annotations only,
    never executed: no arrow at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
                continue
            todo.append(child)


def imports_of(mod: str, path: Path) -> set[str]:
    """Every module of ours that ``mod`` imports, anywhere in its body (at run time)."""
    is_pkg = path.name == "__init__.py"
    package = mod if is_pkg else mod.rpartition(".")[0]
    found: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            # ``from pkg import sub`` imports the module pkg.sub when there is one
            targets = [f"{stem}.{a.name}" for a in node.names] + [stem]
        else:
            continue
        for t in targets:
            r = _resolve(t)
            if r is not None and r != mod:
                found.add(r)
    return found


GRAPH = {m: imports_of(m, p) for m, p in MODULES.items()}


def unit_of(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "dsam_companion":
        return parts[1] if len(parts) > 1 else "dsam_companion"
    return parts[0]


def test_every_unit_is_in_the_table():
    units = {unit_of(m) for m in MODULES} - {"dsam_companion"}
    assert units <= set(ALLOWED), sorted(units - set(ALLOWED))


def test_no_import_against_the_layers():
    bad = []
    for mod, targets in sorted(GRAPH.items()):
        u = unit_of(mod)
        for t in sorted(targets):
            v = unit_of(t)
            if v != u and v != "dsam_companion" and v not in ALLOWED.get(u, set()):
                bad.append(f"{mod} imports {t} ({u} -> {v})")
    assert not bad, "imports against the layer table:\n" + "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on, stack, out = set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_no_import_cycles():
    # a package's __init__ re-exporting its modules is not a cycle of the design: the edge
    # from a module up to its own package's __init__ is left out
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in GRAPH.items()}
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_type_checking_imports_are_not_arrows(tmp_path):
    tree = ast.parse(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a\nelse:\n    import b\n"
    )
    names = {a.name for n in _runtime_nodes(tree) if isinstance(n, ast.Import) for a in n.names}
    assert names == {"b"}


def test_the_cycle_finder_finds_one():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_flight_package_needs_no_simulator_and_no_plots():
    bad = []
    for mod, path in MODULES.items():
        if unit_of(mod) in FLIGHT or mod == "dsam_companion":
            text = path.read_text()
            if re.search(r"^\s*(import|from)\s+matplotlib", text, re.M):
                bad.append(mod)
    assert not bad, f"the flight package imports matplotlib: {bad}"


def test_the_readme_carries_the_same_table():
    text = (ROOT / "README.md").read_text()
    m = re.search(r"## Layers\n(.*?)\n## ", text, re.S)
    assert m, "README has no '## Layers' section"
    rows = {}
    for line in m.group(1).splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and cells[0] in ALLOWED:
            rows[cells[0]] = {c.strip("` ") for c in cells[1].split(",") if c.strip("` —-")}
    assert set(rows) == set(ALLOWED), sorted(set(ALLOWED) ^ set(rows))
    for unit, allowed in ALLOWED.items():
        assert rows[unit] == allowed or (
            rows[unit] == {"everything above"} and allowed >= set(FLIGHT) - {unit}
        ), (unit, sorted(rows[unit]), sorted(allowed))


@pytest.mark.parametrize("unit", sorted(ALLOWED))
def test_the_table_points_down(unit):
    # the table itself has no cycle: an arrow may only point down
    seen, todo = set(), list(ALLOWED[unit])
    while todo:
        u = todo.pop()
        if u in seen:
            continue
        assert u != unit, f"{unit} can reach itself through the table"
        seen.add(u)
        todo.extend(ALLOWED.get(u, ()))
