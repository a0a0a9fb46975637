"""``phasedna query MESH --db URL [-k N] [--kind KIND] [--collection NAME]``: nearest
neighbours straight from a database (no server).

The database is opened read-only (SQLite ``mode=ro``, a PostgreSQL ``READ ONLY`` transaction)
and never migrated: a read-only file or folder is fine, and a database behind the code's schema
is refused with a message naming ``phasedna migrate``. The collection is checked before the
query mesh is computed: one without meshes of the kind asked for is "nothing found" at once.

Exit status: 0 when neighbours were found, 3 (:data:`EXIT_NOTHING_FOUND`) when the collection
has no mesh with a descriptor of that kind (the message lists the collections that exist, with
their counts), 1 on a failure (unreadable file, bad mesh, database), 2 on a usage error.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from service.commands import (
    CliError,
    accepted_formats,
    add_command,
    add_db_option,
    command_settings,
    load_mesh_file,
    require_existing_sqlite,
)

if TYPE_CHECKING:
    from service.store.storage import Storage

#: Exit status of a query that found nothing: no mesh of the collection has the kind asked for.
EXIT_NOTHING_FOUND = 3


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "query",
        run,
        "nearest stored meshes of a mesh file, read from a database",
        "Compute the descriptor of MESH and rank the meshes of a collection in the "
        "database by descriptor distance. Exit status 0: neighbours found; 3: nothing found "
        "(the collection has no mesh of that kind; the collections that exist are listed); "
        "1: failure; 2: usage error.",
    )
    parser.add_argument("mesh", metavar="MESH", help=f"query mesh file: {accepted_formats()}")
    add_db_option(parser, required=True)
    parser.add_argument("-k", type=int, default=10, help="number of neighbours (default 10)")
    parser.add_argument(
        "--kind",
        default=None,
        type=_kind,
        metavar="KIND",
        help="descriptor kind (default: the service's default kind; an unknown kind is "
        "answered with the list of kinds)",
    )
    parser.add_argument(
        "--collection",
        default=None,
        metavar="NAME",
        help="collection searched (default 'default')",
    )
    parser.add_argument("--json", action="store_true", help="print the neighbours as JSON")


def _kind(value: str) -> str:
    """``--kind``: a :class:`DescriptorKind` value, else a usage error naming the choices. The
    API schemas (pydantic) are imported only when the option is parsed, so that the command
    line starts fast."""
    from service.api.schemas import DescriptorKind

    names = [k.value for k in DescriptorKind]
    if value not in names:
        raise argparse.ArgumentTypeError(
            f"invalid choice: {value!r} (choose from {', '.join(names)})"
        )
    return value


def describe_in_child(path: str, mesh: Any, config: Any, settings: Any) -> Any:
    """:func:`service.jobs.compute.compute` of a parsed mesh in a supervised child process (one
    BLAS thread, the job memory limit, the one timeout policy), as the workers compute;
    :class:`CliError` with the failure's code (:func:`service.jobs.outcome.classify`)."""
    from service.jobs.child import COMPUTE_MODULES, ChildProcess
    from service.jobs.outcome import (
        CHILD_FAILURES,
        ComputeError,
        classify,
        compute_timeout,
        compute_with,
    )

    child = ChildProcess(
        start_method="spawn",
        memory_mb=settings.job_memory_mb or None,
        name="phasedna-query",
        preload=COMPUTE_MODULES,
    )
    args = (settings.compute_module, mesh, config.to_json(), path)
    try:
        result = child.call(compute_with, *args, timeout=compute_timeout(settings))
    except CHILD_FAILURES as exc:
        result = classify(exc)
    finally:
        child.close()
    if isinstance(result, ComputeError):
        raise CliError(f"{path}: {result.code}: {result.message}")
    return result


def nothing_found(storage: Storage, collection: str, kind: str) -> str:
    """Why a search of ``collection`` finds nothing, and where to look instead: the
    collections of the database with their mesh counts."""
    found = storage.collections()
    sizes = dict(found)
    if not found:
        return (
            "the database holds no meshes yet; index some first "
            "(phasedna index FOLDER --db URL --collection NAME)"
        )
    listing = ", ".join(f"{name} ({n} mesh{'es' if n != 1 else ''})" for name, n in found)
    if collection not in sizes:
        head = f"no collection {collection!r} in the database"
    else:
        n = sizes[collection]
        head = (
            f"collection {collection!r} has {n} mesh{'es' if n != 1 else ''} but none with a "
            f"{kind} descriptor yet (their computation is queued, running or failed)"
        )
    return f"{head}; collections: {listing}; choose one with --collection NAME"


class NothingFound(CliError):
    """A query that found nothing (exit :data:`EXIT_NOTHING_FOUND`)."""

    what = "nothing found"

    def __init__(self, message: str) -> None:
        super().__init__(message, status=EXIT_NOTHING_FOUND)


def query_file(path: str, db: str, k: int, kind: str, collection: str) -> list[dict[str, Any]]:
    """Nearest meshes of the file at ``path`` in ``collection`` of the database ``db``;
    :class:`NothingFound` when the collection has no mesh with a ``kind`` descriptor (checked
    before the query mesh is computed)."""
    from service.api.deps import config_kinds
    from service.commands.migrate import open_storage
    from service.settings import load_config
    from service.store.storage import StorageError, check_collection

    if k < 1:
        raise CliError(f"-k {k} must be at least 1", status=2)
    try:
        check_collection(collection)
    except StorageError as exc:
        raise CliError(f"--collection: {exc.message}", status=2) from exc
    settings = command_settings(database_url=db, workers=0)
    require_existing_sqlite(db)
    config = load_config(settings)
    available = [x.value for x in config_kinds(config)]
    if kind not in available:
        raise CliError(
            f"kind {kind!r} is not computed by the configured descriptor config; "
            f"use one of: {', '.join(available)}",
            status=2,
        )
    loaded = load_mesh_file(
        path,
        max_vertices=settings.max_vertices,
        max_faces=settings.max_faces,
        repair=settings.repair,
    )
    storage = open_storage(settings, read_only=True)  # before computing: a stale schema fails fast
    try:
        if storage.count_descriptors(collection, kind) == 0:
            raise NothingFound(nothing_found(storage, collection, kind))
        vector = describe_in_child(path, loaded.mesh, config, settings).vectors[kind]
        found = storage.search(vector, k, kind, collection)
        if not found:  # the last ones were deleted while the query was computed
            raise NothingFound(nothing_found(storage, collection, kind))
    except StorageError as exc:
        raise CliError(f"{exc.code}: {exc.message}") from exc
    finally:
        storage.close()
    return [
        {"rank": i + 1, "id": n.id, "name": n.name, "label": n.label, "distance": float(n.distance)}
        for i, n in enumerate(found)
    ]


def run(args: argparse.Namespace) -> int:
    from service.api.schemas import DEFAULT_COLLECTION, DEFAULT_KIND

    args.kind = args.kind or DEFAULT_KIND.value
    args.collection = args.collection or DEFAULT_COLLECTION
    rows = query_file(args.mesh, args.db, args.k, args.kind, args.collection)
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"{'rank':>4}  {'distance':>12}  {'id':<32}  name  [label]")
    for row in rows:
        label = f"  [{row['label']}]" if row["label"] else ""
        print(
            f"{row['rank']:>4}  {row['distance']:12.6g}  {row['id']:<32}  "
            f"{row['name'] or '-'}{label}"
        )
    return 0
