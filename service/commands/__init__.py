"""Subcommands of the ``phasedna`` command line, one module each (see :mod:`service.cli`).

A module defines ``register(subparsers: argparse._SubParsersAction) -> None``, which adds its
parser with :func:`add_command` (name, ``run`` function, one-line summary, description);
``run(args) -> int`` returns the exit status and raises :class:`CliError` for failures a user
should read (printed without a traceback). The options several commands share (``--db``) and
their settings (:func:`command_settings`) are made here, so they read and fail alike.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.ingest import Mesh, ParsedMesh
    from service.settings import Settings


class CliError(Exception):
    """A failure reported as ``phasedna COMMAND: <what>: <message>`` with exit ``status``
    (``what`` is ``error`` unless a subclass says otherwise)."""

    what = "error"

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


def add_command(
    subparsers: Any,
    name: str,
    run: Callable[[argparse.Namespace], int],
    summary: str,
    description: str,
) -> argparse.ArgumentParser:
    """The parser of ``phasedna NAME``: ``summary`` is its line in ``phasedna --help``,
    ``description`` the text of ``phasedna NAME --help``; ``run`` is what the command runs."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        name, help=summary, description=description
    )
    parser.set_defaults(run=run)
    return parser


def add_db_option(parser: argparse.ArgumentParser, *, required: bool) -> None:
    """``--db URL``: the database of a command; without ``required``, ``PHASEDNA_DATABASE_URL``
    when it is left out."""
    if required:
        what = "SQLAlchemy database URL, e.g. sqlite:///var/phasedna.db"
    else:
        what = "SQLAlchemy database URL (default PHASEDNA_DATABASE_URL)"
    parser.add_argument("--db", required=required, metavar="URL", help=what)


def command_settings(**overrides: Any) -> Settings:
    """The settings of a command: the ``PHASEDNA_*`` environment with the ``overrides`` that are
    not None on top; a value the settings refuse is a usage error (exit 2) that says why."""
    from service.settings import Settings

    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValueError as exc:
        raise CliError(str(exc), status=2) from exc


def require_existing_sqlite(url: str) -> None:
    """:class:`CliError` when ``url`` is an SQLite file that does not exist (a command that only
    reads must not create an empty database); nothing for other databases."""
    from sqlalchemy.engine import make_url

    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        if not Path(parsed.database).exists():
            raise CliError(
                f"no database at {parsed.database}; index meshes first or pass the right --db URL"
            )


def accepted_formats() -> str:
    """The mesh formats every command reads, for help texts: the surface formats of
    :data:`service.ingest.sniff.FORMATS` and the solid formats of
    :data:`service.ingest.solid.SOLID_FORMATS` (the format is sniffed from the content)."""
    from service.ingest.sniff import FORMATS

    surfaces = [f.upper() for f in FORMATS]
    return (
        f"{', '.join(surfaces[:-1])} or {surfaces[-1]} surfaces, or Medit .mesh, Gmsh .msh "
        "or legacy VTK .vtk tetrahedral solids"
    )


def load_mesh_file(
    path: str,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    repair: str = "on",
) -> ParsedMesh[Mesh]:
    """Read and parse a local mesh file (a surface or a tetrahedral solid, sniffed from the
    content); :class:`CliError` with the loader's code on failure.

    Returns
    -------
    service.ingest.ParsedMesh
        ``kind`` ``"surface"`` or ``"solid"``, the parsed ``mesh``, its ``format`` and
        ``repairs``.
    """
    from service.ingest import parse_upload
    from service.ingest.loader import MeshLoadError

    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror or exc}") from exc
    try:
        return parse_upload(
            data, file.name, max_vertices=max_vertices, max_faces=max_faces, repair=repair
        )
    except MeshLoadError as exc:
        raise CliError(f"{path}: {exc.code}: {exc.message}") from exc


def repairs_line(repairs: dict[str, int]) -> str:
    """The loader's repairs in words (``"none"`` when the mesh is used as stored)."""
    from service.ingest.topology_repair import describe_repairs

    return describe_repairs(repairs) if repairs else "none"


def topology_line(topology: dict[str, Any]) -> str:
    """One-line summary of a topology dict."""
    return (
        f"{topology['n_vertices']} vertices, {topology['n_faces']} faces, "
        f"genus {topology['genus']}, {topology['n_boundaries']} boundaries, "
        f"{topology['n_components']} components, "
        f"Euler characteristic {topology['euler_characteristic']}, "
        f"area {topology['area']:.6g}"
    )
