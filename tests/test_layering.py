"""The package's layering, read from the source with ``ast``: which floor may import which, no import cycle
between modules, no private name imported across modules. Every import counts, also those inside functions
and ``TYPE_CHECKING`` blocks: a cycle dodged by a late import is still a cycle to the reader."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uncertainty", "vision", "sim", "planning", "agents", "experiments")
ALLOWED = {
    "uncertainty": set(),
    "vision": {"uncertainty"},
    "sim": {"uncertainty", "vision"},
    "planning": {"uncertainty"},
    "agents": {"uncertainty", "vision", "sim", "planning"},
    "experiments": {"uncertainty", "vision", "sim", "planning", "agents"},
}
"""The project packages each floor may import (besides itself)."""


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            mods[".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = f
    return mods


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module, imported names, line) of every absolute import of a project package in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            out.extend((a.name, [], node.lineno) for a in node.names)
    return [i for i in out if i[0].split(".")[0] in PACKAGES]


def _graph() -> dict[str, set[str]]:
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = defaultdict(set)
    for mod, path in mods.items():
        for target, names, _ in _imports(path):
            for cand in (target, *(f"{target}.{n}" for n in names)):
                dep = resolve(cand)
                # a package's own __init__ is not a dependency of its submodules
                if dep and dep != mod and not (mod.startswith(dep + ".") and mods[dep].name == "__init__.py"):
                    graph[mod].add(dep)
    return graph


def test_each_floor_imports_only_the_floors_below() -> None:
    wrong = []
    for mod, path in _modules().items():
        pkg = mod.split(".")[0]
        for target, _, line in _imports(path):
            dep = target.split(".")[0]
            if dep != pkg and dep not in ALLOWED[pkg]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    assert not wrong, "\n".join(wrong)


def _cycles(graph: dict[str, set[str]], nodes: list[str]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return cycles


def test_no_import_cycle() -> None:
    graph = _graph()
    assert sum(len(v) for v in graph.values()) > 300  # the graph is read, not empty
    cycles = _cycles(graph, list(_modules()))
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_check_finds_cycles() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e2"}, "e2": set()}
    assert _cycles(graph, list(graph)) == [["a", "b", "c"]]


def test_no_private_name_imported_across_modules() -> None:
    wrong = [
        f"{path.relative_to(ROOT)}:{line} takes {target}.{name}"
        for path in _modules().values()
        for target, names, line in _imports(path)
        for name in names
        if name.startswith("_")
    ]
    assert not wrong, "\n".join(wrong)
