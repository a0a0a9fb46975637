"""``phasedna calibrate --db URL --collection NAME``: measure a collection's calibrated metric
again from its stored descriptors and freeze it (:mod:`service.store.calibrated_metric`)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.commands import CliError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="recompute and freeze the calibrated metric of a collection",
        description="Measure the scale of every block of the calibrated descriptor kinds over "
        "the collection's stored descriptors (each block divided by its mean pairwise "
        "distance, floored; no label is read), store it with the next version and freeze it. "
        "Neighbour indexes (exact, hnswlib, faiss, pgvector) search the new metric from their "
        "next query on.",
    )
    parser.add_argument("--db", required=True, metavar="URL", help="SQLAlchemy database URL")
    parser.add_argument("--collection", required=True, metavar="NAME", help="collection name")
    parser.add_argument("--json", action="store_true", help="print the calibrations as JSON")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from service.commands.migrate import open_storage
    from service.settings import Settings
    from service.store.storage import StorageError

    try:
        settings = Settings(database_url=args.db, workers=0)
    except ValueError as exc:
        raise CliError(str(exc), status=2) from exc
    storage = open_storage(settings, migrate=True)
    try:
        cals = storage.calibrate(args.collection)
    except StorageError as exc:
        raise CliError(exc.message, status=2) from exc
    finally:
        storage.close()
    if args.json:
        print(json.dumps([c.to_json() for c in cals], indent=2))
        return 0
    for c in cals:
        state = "frozen" if c.frozen else "growing"
        print(f"{c.collection} / {c.kind}: version {c.version}, {c.n_meshes} meshes, {state}")
        for b in c.blocks:
            print(
                f"  {b.name:12s} [{b.start}:{b.stop}] scale {b.scale:.6g} "
                f"(mean distance {b.mean_distance:.6g}, floor {b.floor:.6g})"
            )
    return 0
