"""The layout of service/: no import cycle among its modules (lazy imports count), the store
never imports the queue, modules stay small unless they are one concept, one module per format
and step in ingest/, and only the solver's orientation repair."""

from __future__ import annotations

from pathlib import Path

import pytest

import service
from tests.solver.test_layout import (
    MAX_FUNCTION_LINES,
    MAX_LINES,
    find_cycle,
    imported_modules,
    long_functions,
    private_imports,
    reachable,
    solver_modules,
)

ROOT = Path(service.__file__).resolve().parent
#: The modules the loader was split into, and the decimation beside batch indexing.
INGEST = ("sniff", "text", "obj", "ply", "stl", "off", "repair", "write", "errors", "raw", "loader")
OWNED = [ROOT / "ingest" / f"{m}.py" for m in INGEST] + [
    ROOT / "batch" / f"{m}.py" for m in ("decimate", "edge_collapse", "progress")
]


def service_modules() -> dict[str, Path]:
    """Every module of the service package, by dotted name."""
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = ["service", *p.relative_to(ROOT).with_suffix("").parts]
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


#: Modules above MAX_LINES, each a single concept.
ONE_CONCEPT: dict[str, str] = {}

#: What the store may import besides itself: the leaf modules of service/ (settings, limits,
#: error codes, version).
STORE_MAY_IMPORT = (
    "service.settings",
    "service.error_codes",
    "service.limits",
    "service.version",
)


def service_graph() -> dict[str, set[str]]:
    """Module -> the service modules it imports."""
    modules = service_modules()
    known = set(modules)
    return {name: imported_modules(name, path, known) for name, path in modules.items()}


def test_service_has_no_import_cycle() -> None:
    graph = service_graph()
    assert "service.retrieval.approximate" in graph["service.retrieval.backends"]
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_the_store_never_imports_the_queue_or_the_api() -> None:
    graph = service_graph()
    for name in graph:
        if name.startswith("service.store"):
            up = {
                m for m in reachable(graph, name) if m.startswith(("service.jobs", "service.api"))
            }
            assert not up, f"{name} imports {sorted(up)}"


def test_store_imports_nothing_above_it() -> None:
    graph = service_graph()
    for name in graph:
        if name.startswith("service.store"):
            up = {
                m
                for m in reachable(graph, name)
                if not m.startswith("service.store") and m not in STORE_MAY_IMPORT
            }
            assert not up, f"{name} imports {sorted(up)}"
    # the allowed modules are leaves: through them the store reaches nothing else
    for name in STORE_MAY_IMPORT:
        assert reachable(graph, name) <= set(STORE_MAY_IMPORT), name
    # the neighbour index is retrieval's: made for a store, never by it
    assert "service.store.storage" in graph["service.retrieval.backends"]


@pytest.mark.parametrize("name", sorted(service_modules()))
def test_service_modules_stay_small_unless_one_concept(name: str) -> None:
    path = service_modules()[name]
    n_lines = len(path.read_text(encoding="utf-8").splitlines())
    if name in ONE_CONCEPT:
        return
    assert n_lines <= MAX_LINES, f"{path.relative_to(ROOT.parent)} has {n_lines} lines"


def test_service_has_no_import_cycle_through_ingest_or_batch() -> None:
    modules = service_modules()
    known = set(modules)
    graph = {name: imported_modules(name, path, known) for name, path in modules.items()}
    # the loader's split is a chain: formats below the loader, nothing back up
    assert {"service.ingest.obj", "service.ingest.repair"} <= graph["service.ingest.loader"]
    ours = [n for n in graph if n.startswith(("service.ingest", "service.batch"))]
    back = [n for n in ours if n in reachable(graph, n)]
    assert back == [], f"import cycles through {back}"


@pytest.mark.parametrize("path", OWNED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_the_split_modules_stay_small(path: Path) -> None:
    n_lines = len(path.read_text(encoding="utf-8").splitlines())
    assert n_lines <= MAX_LINES, f"{path.relative_to(ROOT.parent)} has {n_lines} lines"


def test_ingest_orients_with_the_solvers_repair_only() -> None:
    sources = {p: p.read_text(encoding="utf-8") for p in (ROOT / "ingest").glob("*.py")}
    users = [p.name for p, s in sources.items() if "orientation_flips" in s]
    assert users == ["repair.py"]
    # no second doubled-face-graph labelling: merge_vertices' clusters are the one use
    repair = sources[ROOT / "ingest" / "repair.py"]
    assert repair.count("connected_components(") == 1
    assert "connected_components" not in sources[ROOT / "ingest" / "loader.py"]


def frozen_migration(name: str) -> bool:
    """Alembic revisions are history: written once, never edited, so not held to the layout."""
    return name.startswith("service.store.alembic.")


@pytest.mark.parametrize("name", sorted(n for n in service_modules() if not frozen_migration(n)))
def test_service_functions_stay_shorter_than_a_screen(name: str) -> None:
    path = service_modules()[name]
    assert long_functions(path, MAX_FUNCTION_LINES) == [], (
        f"{path.relative_to(ROOT.parent)}: split these into named steps"
    )


@pytest.mark.parametrize("name", sorted(service_modules()))
def test_service_modules_import_no_private_names_of_others(name: str) -> None:
    """Neither another service module's ``_name`` nor a solver module's."""
    modules = service_modules()
    known = set(modules) | set(solver_modules())
    found = private_imports(name, modules[name], known)
    assert found == [], f"{name} imports private names {found}; make them public or move them"
