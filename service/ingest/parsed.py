"""The parsed mesh: what every reader hands on, from the format parsers to the compute function.

Two types, one on each side of validation: a format parser returns a
:class:`~service.ingest.raw.RawMesh` (coordinates and triangles as read, indices not yet
checked, nothing merged or repaired); everything after the checks and repairs —
:func:`service.ingest.loader.parse_mesh`, :func:`service.ingest.parse_upload`, the upload
and search endpoints, batch decimation (:func:`service.jobs.compute.prepare`) and
:func:`service.jobs.compute.compute` — passes one :class:`ParsedMesh`.

>>> from solver.mesh import SurfaceMesh
>>> import numpy as np
>>> tri = ParsedMesh(SurfaceMesh(np.eye(3), np.array([[0, 1, 2]])), "surface", "obj", {})
>>> upload_topology(tri)["repairs"], mesh_topology(tri)["n_faces"]
({}, 1)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, Literal, TypeAlias, TypeVar

if TYPE_CHECKING:
    from solver.mesh import SurfaceMesh
    from solver.solid import TetMesh

__all__ = [
    "Mesh",
    "MeshKind",
    "ParsedMesh",
    "ReadCounts",
    "mesh_kind",
    "mesh_topology",
    "upload_topology",
]

#: What a parsed mesh is: a triangle surface or a tetrahedral solid.
MeshKind: TypeAlias = Literal["surface", "solid"]

#: A validated mesh the solver describes.
Mesh: TypeAlias = "SurfaceMesh | TetMesh"

M = TypeVar("M", bound="SurfaceMesh | TetMesh", covariant=True)


@dataclass(frozen=True)
class ReadCounts:
    """What a surface file held and what the loader changed to validate it.

    Attributes
    ----------
    n_input_vertices, n_input_faces : int
        Vertex and face (polygon / facet) records in the file.
    n_merged_vertices : int
        Vertices removed by merging duplicates (0 when the file's own connectivity was kept
        because merging would have made the mesh invalid; for STL: corners merged into vertices).
    n_removed_unreferenced : int
        Vertices removed because no face used them.
    n_flipped_faces : int
        Faces reversed to make the orientation consistent.
    """

    n_input_vertices: int
    n_input_faces: int
    n_merged_vertices: int
    n_removed_unreferenced: int
    n_flipped_faces: int = 0


@dataclass(frozen=True)
class ParsedMesh(Generic[M]):
    """A validated mesh and what its reading found.

    Attributes
    ----------
    mesh : SurfaceMesh or TetMesh
        The validated mesh (``kind`` says which).
    kind : {"surface", "solid"}
    format : str
        The file format read (:data:`service.ingest.sniff.FORMATS`, or ``"medit"``, ``"gmsh"``,
        ``"vtk"`` for a solid); ``""`` for a mesh handed over already built.
    repairs : dict of str to int, or None
        Every change made to the file's mesh, by name
        (:data:`service.ingest.topology_repair.REPAIR_NAMES`) -> how many; empty when the mesh is
        used as stored; None when the mesh was not read from a file here.
    counts : ReadCounts or None
        The records of a surface file and the loader's clean-up (None: a solid, or not read here).
    data : bytes or None
        The bytes to store when they differ from the input (a decimated surface, binary PLY).
    decimated_from : int or None
        The face count before decimation.
    """

    mesh: M
    kind: MeshKind
    format: str
    repairs: dict[str, int] | None = None
    counts: ReadCounts | None = None
    data: bytes | None = None
    decimated_from: int | None = None


def mesh_kind(mesh: SurfaceMesh | TetMesh) -> MeshKind:
    """``"solid"`` for a ``TetMesh``, else ``"surface"``."""
    from solver.solid import TetMesh

    return "solid" if isinstance(mesh, TetMesh) else "surface"


def mesh_topology(parsed: ParsedMesh[Any]) -> dict[str, Any]:
    """Topology and size of the parsed mesh (:data:`service.ingest.topology.TOPOLOGY_KEYS`; for a
    solid see :func:`service.ingest.solid.solid_topology`), without the loader's repairs."""
    if parsed.kind == "solid":
        from service.ingest.solid import solid_topology

        return solid_topology(parsed.mesh)
    from service.ingest.topology import topology_dict

    return topology_dict(parsed.mesh)


def upload_topology(parsed: ParsedMesh[Any]) -> dict[str, Any]:
    """The topology stored with the mesh record: :func:`mesh_topology` with the loader's
    ``repairs`` when they are known."""
    out = mesh_topology(parsed)
    if parsed.repairs is not None:
        out["repairs"] = dict(parsed.repairs)
    return out
