"""Subcommands of the ``phasedna`` command line, one module each (see :mod:`service.cli`).

A module defines ``register(subparsers: argparse._SubParsersAction) -> None``, which adds its
parser and ``set_defaults(run=function)``; ``function(args) -> int`` returns the exit status and
raises :class:`CliError` for failures a user should read (printed without a traceback).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from service.ingest import Mesh, ParsedMesh


class CliError(Exception):
    """A failure reported as ``phasedna COMMAND: <what>: <message>`` with exit ``status``
    (``what`` is ``error`` unless a subclass says otherwise)."""

    what = "error"

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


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
