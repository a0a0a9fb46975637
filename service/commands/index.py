"""``phasedna index PATH --db URL``: compute and store the descriptors of many mesh files.

Exit status: 0 when every file is indexed (or already was), 1 when any file failed (the others are
stored; the summary lists each failure with its code and reason), 2 on a usage error, 130 / 143
when interrupted by SIGINT / SIGTERM (finished meshes are kept; run the command again to go on).
"""

from __future__ import annotations

import argparse
import signal
import sys
from types import FrameType
from typing import Any

from service.batch.discover import MESH_SUFFIXES
from service.commands import (
    CliError,
    accepted_formats,
    add_command,
    add_db_option,
    command_settings,
)

EXIT_FAILED = 1
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


class _Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl-C so the batch stops the same way."""


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "index",
        run,
        "index a folder or CSV manifest of meshes into a database",
        "Compute the descriptors of every mesh file under PATH (recursively: "
        f"{', '.join(MESH_SUFFIXES)}; {accepted_formats()}) or listed in a CSV manifest "
        "(path,label[,name]) and store them in the database. Resumable: meshes already indexed with the current "
        "descriptor configuration (PHASEDNA_DESCRIPTOR_CONFIG or the default) are "
        "skipped by content hash. Failing files are reported and the batch goes on.",
    )
    parser.add_argument("path", metavar="PATH", help="folder of meshes or CSV manifest")
    add_db_option(parser, required=True)
    parser.add_argument(
        "--collection",
        default="default",
        metavar="NAME",
        help="collection to index into (default 'default')",
    )
    parser.add_argument(
        "--labels",
        metavar="dirname|none|CSV",
        default=None,
        help="class labels of a folder's files: the parent folder name "
        "(dirname, the default), none, or a CSV of path,label rows; a "
        "manifest carries its own labels",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        default=None,
        help="local worker processes (default: number of CPUs; 0: compute in this process)",
    )
    parser.add_argument(
        "--dask",
        metavar="ADDRESS",
        default=None,
        help="run the computations on an existing Dask cluster, e.g. "
        "tcp://scheduler:8786 (the results are written here)",
    )
    parser.add_argument(
        "--max-faces",
        type=int,
        metavar="N",
        default=None,
        help="decimate meshes with more faces to at most N, keeping their "
        "topology (refused, and reported as failed, if impossible)",
    )


_received: list[int] = []


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    _received.append(signum)
    raise _Terminated


def run(args: argparse.Namespace) -> int:
    from service.batch.indexing import IndexingError, Progress, discover, index_collection
    from service.commands.migrate import check_neighbor_backend

    settings = command_settings(database_url=args.db, workers=0)
    if args.workers is not None and args.dask is not None:
        raise CliError("give either --workers or --dask, not both", status=2)
    try:
        total = len(discover(args.path, args.labels))
    except IndexingError as exc:
        raise CliError(str(exc), status=2) from exc
    check_neighbor_backend(settings)  # a pgvector that cannot run is refused before the header
    print(
        f"indexing {total} mesh files from {args.path} into collection {args.collection!r}",
        file=sys.stderr,
    )
    _received.clear()
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        summary = index_collection(
            args.path,
            settings,
            collection=args.collection,
            labels=args.labels,
            workers=args.workers,
            dask=args.dask,
            max_faces=args.max_faces,
            progress=Progress(total),
        )
    except IndexingError as exc:
        raise CliError(str(exc), status=2) from exc
    except KeyboardInterrupt:  # arrived outside the batch loop (start-up)
        summary = None
    finally:
        signal.signal(signal.SIGTERM, previous)
    interrupted_status = EXIT_SIGTERM if _received else EXIT_SIGINT
    if summary is None:
        print("interrupted before indexing started", file=sys.stderr)
        return interrupted_status
    if summary.backend:
        print(f"computed with {summary.backend}")
    for line in summary.lines():
        print(line)
    sys.stdout.flush()
    if summary.interrupted:
        return interrupted_status
    return EXIT_FAILED if summary.failed else 0
