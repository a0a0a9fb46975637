"""The ``phasedna`` command line (console script ``phasedna = service.cli:main``).

Each subcommand lives in a small module of :mod:`service.commands` that defines
``register(subparsers)``: it adds its parser and sets ``run=<function(args) -> int>`` as default.
:data:`SUBCOMMANDS` lists those modules in the order ``phasedna --help`` shows them; adding a
command is adding its module name here.

>>> build_parser().parse_args(["describe", "mesh.obj"]).command
'describe'
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from service.commands import CliError
from service.store.pgvector_probe import PgvectorUnavailable

#: Modules defining ``register(subparsers)``, one per subcommand.
SUBCOMMANDS: tuple[str, ...] = (
    "service.commands.serve",
    "service.commands.worker",
    "service.commands.migrate",
    "service.commands.describe",
    "service.commands.query",
    "service.commands.index",
    "service.commands.bench",
    "service.commands.calibrate",
)


def build_parser(modules: Sequence[str] = SUBCOMMANDS) -> argparse.ArgumentParser:
    """The top-level parser with one subparser per module in ``modules``."""
    from service.version import package_version

    parser = argparse.ArgumentParser(
        prog="phasedna",
        description="Shape retrieval with spectra of complex line bundle Laplacians.",
    )
    parser.add_argument("--version", action="version", version=f"phasedna {package_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in modules:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 1 failure, 2 usage, 3 a
    query that found nothing)."""
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return int(args.run(args) or 0)
    except CliError as exc:
        print(f"phasedna {args.command}: {exc.what}: {exc}", file=sys.stderr)
        return exc.status
    except PgvectorUnavailable as exc:  # wherever a command opens the pgvector backend
        print(f"phasedna {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
