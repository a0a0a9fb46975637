"""``phasedna bench --db URL --collection NAME``: leave-one-out retrieval benchmark of a labelled
collection, per descriptor kind, with the Princeton Shape Benchmark metrics."""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.commands import CliError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="retrieval benchmark of a labelled collection in a database",
        description="Leave-one-out retrieval over the labelled meshes of a collection for each "
        "descriptor kind (Euclidean distance, as the search uses): nearest neighbour, "
        "first and second tier, E-measure, DCG, mean average precision and "
        "precision-recall curves. Writes report.json, report.md, pr.png and "
        "config.json (the descriptor configuration) into --out.",
    )
    parser.add_argument("--db", required=True, metavar="URL", help="SQLAlchemy database URL")
    parser.add_argument("--collection", required=True, metavar="NAME", help="collection name")
    parser.add_argument(
        "--kinds",
        nargs="+",
        metavar="KIND",
        default=None,
        help="descriptor kinds (default: every kind of the configuration)",
    )
    parser.add_argument(
        "--out", metavar="DIR", default=None, help="report folder (default: bench-<collection>)"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.commands.migrate import open_storage
    from service.commands.query import _require_existing_sqlite
    from service.retrieval.benchmark import BenchmarkError, format_table, run_benchmark
    from service.settings import Settings
    from service.store.storage import StorageError

    try:
        settings = Settings(database_url=args.db, workers=0)
    except ValueError as exc:
        raise CliError(str(exc), status=2) from exc
    _require_existing_sqlite(args.db)
    out = Path(args.out if args.out else f"bench-{args.collection}")
    storage = open_storage(settings)
    try:
        result, paths = run_benchmark(storage, args.collection, args.kinds, out)
    except BenchmarkError as exc:
        raise CliError(str(exc), status=2) from exc
    except StorageError as exc:
        raise CliError(exc.message, status=2) from exc
    except ValueError as exc:  # e.g. --out names a file
        raise CliError(str(exc), status=2) from exc
    finally:
        storage.close()
    assert paths is not None
    data = result.data
    (out / "config.json").write_text(
        json.dumps(
            {"config_hash": storage.config_hash, "config": json.loads(storage.config.to_json())},
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    n_classes = len(set(data.labels))
    print(
        f"collection {data.collection!r}: {data.n_meshes} labelled meshes in {n_classes} "
        f"classes, descriptor config {storage.config_hash[:12]}"
    )
    if data.n_unlabelled or data.n_incomplete:
        print(
            f"left out: {data.n_unlabelled} unlabelled, {data.n_incomplete} without all "
            "requested descriptors"
        )
    print(format_table(result.results))
    print(f"report: {paths.json}, {paths.markdown}, {paths.pr_png}")
    return 0
