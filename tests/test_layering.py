"""The package's layering, read from the source with ``ast``: which floor may import which, no import cycle
between modules, no private name imported across modules. Every import counts, also those inside functions
and ``TYPE_CHECKING`` blocks: a cycle dodged by a late import is still a cycle to the reader."""

from __future__ import annotations

import ast
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uncertainty", "vision", "sim", "planning", "vispos")
LOWER = {"uncertainty", "vision", "sim", "planning"}
ALLOWED = {
    "uncertainty": set(),
    "vision": {"uncertainty"},
    "sim": {"uncertainty", "vision"},
    "planning": {"uncertainty"},
    "vispos.agents": LOWER,
    "vispos": LOWER,
    "vispos.studies": LOWER | {"vispos", "vispos.agents"},
    "vispos.report": LOWER | {"vispos", "vispos.agents", "vispos.studies"},
    "vispos.cli": LOWER | {"vispos", "vispos.agents", "vispos.studies", "vispos.report"},
}
"""The floors each floor may import (besides itself). ``vispos`` alone is the application's base (``vispos.files``,
``vispos.progress``); its rooms are the agents, the studies, the report and the command line, in that order."""
ROOMS = ("vispos.agents", "vispos.studies", "vispos.report", "vispos.cli")


def floor(module: str) -> str:
    """The floor of a module: a lower-floor package, a room of ``vispos``, or ``vispos``'s base."""
    if module == "vispos.__main__":
        return "vispos.cli"
    for room in ROOMS:
        if module == room or module.startswith(room + "."):
            return room
    return module.split(".")[0]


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
        here = floor(mod)
        for target, _, line in _imports(path):
            dep = floor(target)
            if dep != here and dep not in ALLOWED[here]:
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


def test_the_floor_check_sees_the_rooms() -> None:
    assert floor("vispos.studies.campaign.runner") == "vispos.studies"
    assert floor("vispos.files") == "vispos" and floor("vispos.__main__") == "vispos.cli"
    assert floor("vispos.cli") == "vispos.cli" and floor("vision.overhead.leds") == "vision"
    assert "vispos.report" not in ALLOWED["vispos.studies"] and "vispos.cli" not in ALLOWED["vispos.report"]


def test_the_wheel_lists_every_package() -> None:
    """``pyproject.toml`` names its packages one by one (the data folder is mapped to ``vispos.assets``): a package
    added to the tree but not to the list would be missing from an installed vispos."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["packages"])
    tree = {".".join(f.parent.relative_to(ROOT).parts) for pkg in PACKAGES for f in (ROOT / pkg).rglob("__init__.py")}
    assert listed == tree | {"vispos.assets"}
    assert (ROOT / "assets" / "__init__.py").is_file()
