"""``phasedna calibrate --db URL --collection NAME``: measure a collection's calibrated metric
again from its stored descriptors and freeze it (:mod:`service.store.calibrated_metric`)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from service.commands import CliError, add_command, add_db_option, command_settings


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "calibrate",
        run,
        "recompute and freeze the calibrated metric of a collection",
        "Measure the scale of every block of the calibrated descriptor kinds over "
        "the collection's stored descriptors (each block divided by its mean pairwise "
        "distance, floored; no label is read), store it with the next version and freeze it. "
        "Neighbour indexes (exact, hnswlib, faiss, pgvector) search the new metric from their "
        "next query on.",
    )
    add_db_option(parser, required=True)
    parser.add_argument("--collection", required=True, metavar="NAME", help="collection name")
    parser.add_argument("--json", action="store_true", help="print the calibrations as JSON")


def run(args: argparse.Namespace) -> int:
    from service.commands.migrate import open_storage
    from service.store.storage import StorageError

    storage = open_storage(command_settings(database_url=args.db, workers=0), migrate=True)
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
