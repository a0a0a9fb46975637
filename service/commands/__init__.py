"""Subcommands of the ``phasedna`` command line, one module each (see :mod:`service.cli`).

A module defines ``register(subparsers: argparse._SubParsersAction) -> None``, which adds its
parser and ``set_defaults(run=function)``; ``function(args) -> int`` returns the exit status and
raises :class:`CliError` for failures a user should read (printed without a traceback).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class CliError(Exception):
    """A failure reported as ``phasedna COMMAND: error: <message>`` with exit ``status``."""

    def __init__(self, message: str, status: int = 1) -> None:
        super().__init__(message)
        self.status = status


def load_mesh_file(
    path: str, *, max_vertices: int | None = None, max_faces: int | None = None
) -> Any:
    """Read and parse a local mesh file, a surface or a tetrahedral solid, as an upload is parsed;
    :class:`CliError` with the loader's code on failure.

    Returns
    -------
    service.ingest.Loaded
        ``kind`` (surface or solid), ``mesh`` and ``format``.
    """
    from service.ingest import parse_upload
    from service.ingest.loader import MeshLoadError

    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror or exc}") from exc
    try:
        return parse_upload(data, file.name, max_vertices=max_vertices, max_faces=max_faces)
    except MeshLoadError as exc:
        raise CliError(f"{path}: {exc.code}: {exc.message}") from exc


def topology_line(topology: dict[str, Any]) -> str:
    """One-line summary of a topology dict."""
    return (
        f"{topology['n_vertices']} vertices, {topology['n_faces']} faces, "
        f"genus {topology['genus']}, {topology['n_boundaries']} boundaries, "
        f"{topology['n_components']} components, "
        f"Euler characteristic {topology['euler_characteristic']}, "
        f"area {topology['area']:.6g}"
    )
