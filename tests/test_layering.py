"""The import graph of the package: no circle, and layers that point one way.

formulations -> result -> diagnostics -> solvers (backends, registry) -> drivers (solve, compare, robust
solving, chunked and Dask runs; the experiments; st_opt.testing) -> CLI. Every import counts, including the ones inside
functions (a lazy import is still a dependency). Solvers reach one another through the registry by name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "st_opt"


def _modules():
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _graph():
    mods = _modules()
    graph = {m: set() for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom):
                base = package.split(".")
                if node.level:
                    base = base[:len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [f"{target}.{a.name}" for a in node.names] + [target]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                while name and name not in mods and "." in name:
                    name = name.rsplit(".", 1)[0]
                if name in mods and name != mod:
                    graph[mod].add(name)
                    break
    return graph


def _cycle(graph):
    """A cycle of the graph as a list of modules, or None."""
    state, stack = {}, []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        state[v] = 2
        stack.pop()
        return None
    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_the_import_graph_has_no_circle():
    graph = _graph()
    assert len(graph) > 40                                   # the walk found the package
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_can_fail():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


LOWER = {
    "st_opt.formulations": ("st_opt.result", "st_opt.diagnostics", "st_opt.solvers", "st_opt.drivers", "st_opt.cli",
                            "st_opt.experiments", "st_opt.testing"),
    "st_opt.result": ("st_opt.diagnostics", "st_opt.solvers", "st_opt.drivers", "st_opt.cli", "st_opt.experiments",
                      "st_opt.testing"),
    "st_opt.diagnostics": ("st_opt.solvers", "st_opt.drivers", "st_opt.cli", "st_opt.experiments", "st_opt.testing"),
    "st_opt.solvers": ("st_opt.drivers", "st_opt.cli", "st_opt.experiments", "st_opt.robust", "st_opt.testing"),
    "st_opt.drivers": ("st_opt.cli", "st_opt.testing"),
    "st_opt.experiments": ("st_opt.cli", "st_opt.testing"),
    "st_opt.testing": ("st_opt.cli", "st_opt.experiments"),
}


@pytest.mark.parametrize("layer", sorted(LOWER))
def test_layers_point_one_way(layer):
    graph = _graph()
    for mod, deps in graph.items():
        if mod == layer or mod.startswith(layer + "."):
            for dep in deps:
                assert not any(dep == f or dep.startswith(f + ".") for f in LOWER[layer]), (mod, dep)


def test_solvers_reach_each_other_through_the_registry():
    graph = _graph()
    shared = {"st_opt.solvers", "st_opt.solvers.base", "st_opt.solvers._shared"}
    for mod, deps in graph.items():
        if mod.startswith("st_opt.solvers.") and mod not in shared:
            siblings = {d for d in deps if d.startswith("st_opt.solvers") and d not in shared}
            assert not siblings, (mod, siblings)
