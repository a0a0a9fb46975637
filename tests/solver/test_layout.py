"""The layout of solver/: no import cycles, production code never imports the test shapes, and
modules stay small unless they are one concept.

Imports are read from the source with :mod:`ast` (every ``import`` statement, also inside
functions and ``if TYPE_CHECKING`` blocks), so a cycle hidden behind a lazy import counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import solver

ROOT = Path(solver.__file__).resolve().parent
#: Modules above MAX_LINES, each a single concept (one class or one algorithm).
ONE_CONCEPT = {
    "solver.mesh": "SurfaceMesh: one validated, immutable triangle mesh class",
    "solver.descriptors": "the descriptor of one mesh: its configuration, computation and archive",
}
MAX_LINES = 600


def module_name(path: Path) -> str:
    """Dotted name of a source file below ROOT (``pkg/__init__.py`` is ``pkg``)."""
    parts = ["solver", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def solver_modules() -> dict[str, Path]:
    """Every module of the solver package, by dotted name."""
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The solver modules that ``name`` imports (a package counts as its ``__init__``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                out.add(sub if sub in known else target)
    return {m for m in out if m in known and m != name}


def import_graph() -> dict[str, set[str]]:
    """Module -> the solver modules it imports."""
    modules = solver_modules()
    known = set(modules)
    return {name: imported_modules(name, path, known) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None (iterative DFS)."""
    state = dict.fromkeys(graph, 0)  # 0 new, 1 on the stack, 2 done
    for root in sorted(graph):
        if state[root]:
            continue
        stack = [(root, iter(sorted(graph[root])))]
        path = [root]
        state[root] = 1
        while stack:
            node, children = stack[-1]
            child = next(children, None)
            if child is None:
                stack.pop()
                path.pop()
                state[node] = 2
            elif state[child] == 1:
                return path[path.index(child) :] + [child]
            elif state[child] == 0:
                state[child] = 1
                path.append(child)
                stack.append((child, iter(sorted(graph[child]))))
    return None


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    """Modules imported by ``start``, directly or through others."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        for m in graph[todo.pop()]:
            if m not in seen:
                seen.add(m)
                todo.append(m)
    return seen


def test_the_cycle_finder_sees_a_cycle_and_a_lazy_import(tmp_path: Path) -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
    src = tmp_path / "x.py"
    src.write_text("def f():\n    from .y import g\n    from . import z\n", encoding="utf-8")
    known = {"solver.x", "solver.y", "solver.z"}
    assert imported_modules("solver.x", src, known) == {"solver.y", "solver.z"}


def test_solver_has_no_import_cycle() -> None:
    graph = import_graph()
    assert {"solver.eigen.lanczos", "solver.solid.mesh", "solver.shapes"} <= set(graph)
    assert "solver.solid.cohomology" in graph["solver.solid.mesh"]
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_production_code_never_imports_the_test_shapes() -> None:
    graph = import_graph()
    for name in graph:
        if name == "solver.shapes" or name.startswith("solver.shapes."):
            continue
        fixtures = {m for m in reachable(graph, name) if m.split(".")[:2] == ["solver", "shapes"]}
        assert not fixtures, f"{name} imports {sorted(fixtures)}"


@pytest.mark.parametrize("name", sorted(solver_modules()))
def test_modules_stay_small_unless_one_concept(name: str) -> None:
    path = solver_modules()[name]
    n_lines = len(path.read_text(encoding="utf-8").splitlines())
    if name in ONE_CONCEPT:
        return
    assert n_lines <= MAX_LINES, f"{path.relative_to(ROOT.parent)} has {n_lines} lines"
