"""Uploads in, validated meshes out: triangle surfaces through :mod:`service.ingest.loader`, tetrahedral
solids through :mod:`service.ingest.solid`, both as one :class:`~service.ingest.parsed.ParsedMesh`.

:func:`parse_upload` sniffs the bytes: a Medit ``.mesh``, Gmsh ``.msh`` or legacy VTK file is a
solid, everything else goes to :func:`service.ingest.loader.parse_mesh` unchanged.
:func:`~service.ingest.feasibility.check_computable` says whether the descriptor configuration
can describe a parsed mesh (the upload, the search and the compute function all check there).
"""

from __future__ import annotations

from service.ingest.feasibility import check_computable
from service.ingest.parsed import (
    Mesh,
    MeshKind,
    ParsedMesh,
    mesh_kind,
    mesh_topology,
    upload_topology,
)

__all__ = [
    "Mesh",
    "MeshKind",
    "ParsedMesh",
    "check_computable",
    "mesh_kind",
    "mesh_topology",
    "parse_upload",
    "sniff_solid",
    "upload_topology",
]


def sniff_solid(data: bytes) -> str | None:
    """``"medit"``, ``"gmsh"`` or ``"vtk"`` when the bytes start like that format, else None."""
    from service.ingest.solid import sniff

    return sniff(data)


def parse_upload(
    data: bytes,
    filename: str | None = None,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    repair: str = "on",
) -> ParsedMesh[Mesh]:
    """Parse an upload into a validated surface or solid (errors are ``MeshLoadError``);
    ``repair`` as :func:`service.ingest.loader.parse_mesh` takes it (surfaces only)."""
    from service.ingest.solid import parse_solid, sniff

    fmt = sniff(bytes(data))
    if fmt is not None:
        solid = parse_solid(
            bytes(data), fmt, filename, max_vertices=max_vertices, max_cells=max_faces
        )
        return ParsedMesh(solid, "solid", fmt, {})
    from service.ingest.loader import parse_mesh

    return parse_mesh(data, filename, max_vertices=max_vertices, max_faces=max_faces, repair=repair)
