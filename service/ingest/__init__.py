"""Uploads in, validated meshes out: triangle surfaces through :mod:`service.ingest.loader`, tetrahedral
solids through :mod:`service.ingest.solid`.

:func:`parse_upload` sniffs the bytes: a Medit ``.mesh``, Gmsh ``.msh`` or legacy VTK file is a
solid, everything else goes to :func:`service.ingest.loader.parse_mesh` unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Loaded", "mesh_topology", "parse_upload", "sniff_solid", "upload_topology"]


@dataclass(frozen=True)
class Loaded:
    """A parsed upload: ``kind`` is ``"surface"`` (``mesh`` a ``SurfaceMesh``) or ``"solid"``
    (``mesh`` a ``solver.solid.TetMesh``); ``format`` names the file format; ``repairs`` what the
    loader changed in the file's mesh (name -> count, empty when used as stored)."""

    kind: str
    mesh: Any
    format: str
    repairs: dict[str, int] = field(default_factory=dict)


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
) -> Loaded:
    """Parse an upload into a validated surface or solid (errors are ``MeshLoadError``);
    ``repair`` as :func:`service.ingest.loader.parse_mesh` takes it (surfaces only)."""
    from service.ingest.solid import parse_solid, sniff

    fmt = sniff(bytes(data))
    if fmt is not None:
        return Loaded(
            "solid",
            parse_solid(bytes(data), fmt, filename, max_vertices=max_vertices, max_cells=max_faces),
            fmt,
        )
    from service.ingest.loader import parse_mesh

    loaded = parse_mesh(
        data, filename, max_vertices=max_vertices, max_faces=max_faces, repair=repair
    )
    return Loaded("surface", loaded.mesh, loaded.format, dict(loaded.repairs))


def mesh_topology(loaded: Loaded) -> dict[str, Any]:
    """Topology and size of the parsed mesh (for a solid: see
    :func:`service.ingest.solid.solid_topology`)."""
    if loaded.kind == "solid":
        from service.ingest.solid import solid_topology

        return solid_topology(loaded.mesh)
    from service.ingest.topology import topology_dict

    return topology_dict(loaded.mesh)


def upload_topology(loaded: Loaded) -> dict[str, Any]:
    """The topology stored with the mesh record: :func:`mesh_topology` with the loader's
    ``repairs``."""
    return {**mesh_topology(loaded), "repairs": dict(loaded.repairs)}
