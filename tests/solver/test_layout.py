"""The layout of solver/: no import cycles, production code never imports the test shapes,
modules stay small unless they are one concept, functions stay shorter than MAX_FUNCTION_LINES,
and no module imports another's private (``_name``) names.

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
ONE_CONCEPT: dict[str, str] = {}
MAX_LINES = 600
MAX_FUNCTION_LINES = 100


def module_name(path: Path) -> str:
    """Dotted name of a source file below ROOT (``pkg/__init__.py`` is ``pkg``)."""
    parts = ["solver", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def solver_modules() -> dict[str, Path]:
    """Every module of the solver package, by dotted name."""
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def import_source(node: ast.ImportFrom, package: str) -> str:
    """The absolute module a ``from ... import`` statement in ``package`` reads from."""
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The solver modules that ``name`` imports (a package counts as its ``__init__``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            target = import_source(node, package)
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


def long_functions(path: Path, limit: int) -> list[tuple[str, int]]:
    """(qualified name, lines) of every function or method in ``path`` longer than ``limit``
    lines, decorators and docstring included."""
    out = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}"
                if not isinstance(child, ast.ClassDef):
                    first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                    n = (child.end_lineno or child.lineno) - first + 1
                    if n > limit:
                        out.append((name, n))
                visit(child, name + ".")

    visit(ast.parse(path.read_text(encoding="utf-8")), "")
    return out


def private_imports(name: str, path: Path, known: set[str]) -> list[str]:
    """``module._name`` for every private name that ``name`` takes from another solver module:
    ``from m import _x``, or ``m._x`` on a module ``m`` it imported."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    modules: dict[str, str] = {}  # local name -> solver module
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    modules[alias.asname or alias.name.split(".")[0]] = alias.name
        elif isinstance(node, ast.ImportFrom):
            target = import_source(node, package)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in known:
                    modules[alias.asname or alias.name] = sub
                elif target in known and target != name and is_private(alias.name):
                    out.append(f"{target}.{alias.name}")
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
            and modules[node.value.id] != name
            and is_private(node.attr)
        ):
            out.append(f"{modules[node.value.id]}.{node.attr}")
    return sorted(set(out))


def is_private(attr: str) -> bool:
    """``_name`` but not ``__dunder__``."""
    return attr.startswith("_") and not attr.startswith("__")


def test_the_function_and_private_import_finders_see_them(tmp_path: Path) -> None:
    src = tmp_path / "x.py"
    body = "\n".join(f"        y = {i}" for i in range(100))
    src.write_text(
        "from .y import _g, h\nfrom . import z\n\n\nclass C:\n    def long(self):\n"
        f"{body}\n\n\ndef short():\n    return z._k + z.k\n",
        encoding="utf-8",
    )
    assert long_functions(src, 100) == [("C.long", 101)]
    assert long_functions(src, 101) == []
    known = {"solver.x", "solver.y", "solver.z"}
    assert private_imports("solver.x", src, known) == ["solver.y._g", "solver.z._k"]


@pytest.mark.parametrize("name", sorted(solver_modules()))
def test_functions_stay_shorter_than_a_screen(name: str) -> None:
    path = solver_modules()[name]
    assert long_functions(path, MAX_FUNCTION_LINES) == [], (
        f"{path.relative_to(ROOT.parent)}: split these into named steps"
    )


@pytest.mark.parametrize("name", sorted(solver_modules()))
def test_modules_import_no_private_names_of_others(name: str) -> None:
    modules = solver_modules()
    found = private_imports(name, modules[name], set(modules))
    assert found == [], f"{name} imports private names {found}; make them public or move them"
