"""Decimation for batch indexing: reduce a surface to a face budget without changing its topology.

The quadric simplifier of ``fast-simplification`` runs first; its result is kept only when it is
a valid :class:`~solver.mesh.SurfaceMesh` (manifold, consistently oriented, no degenerate faces)
with the genus, boundary loops and components of the input and at most the asked faces
(:func:`accept`). Otherwise the own topology-preserving edge collapse
(:func:`service.batch.edge_collapse.collapse_edges`) decides, and a target it cannot reach is the
error ``decimation_changes_topology``. Both are deterministic, so the same mesh always decimates
to the same bytes.
"""

from __future__ import annotations

import numpy as np

from service.batch.edge_collapse import collapse_edges
from service.ingest.errors import MeshLoadError
from solver.mesh import MeshError, SurfaceMesh

__all__ = [
    "AGGRESSIVENESS",
    "accept",
    "decimate",
    "quadric_decimate",
    "quadric_simplify",
    "topology",
]


def topology(mesh: SurfaceMesh) -> tuple[int, int, int]:
    """``(genus, n_boundaries, n_components)`` of ``mesh``: what decimation must keep."""
    return mesh.genus, mesh.n_boundaries, mesh.n_components


def _describe(topo: tuple[int, int, int]) -> str:
    return f"genus {topo[0]}, {topo[1]} boundary loops, {topo[2]} components"


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop the vertices no face uses, renumbering the faces."""
    used = np.zeros(vertices.shape[0], dtype=bool)
    used[faces.ravel()] = True
    return vertices[used], (np.cumsum(used) - 1)[faces]


def accept(
    vertices: np.ndarray, faces: np.ndarray, topo: tuple[int, int, int], max_faces: int
) -> SurfaceMesh | None:
    """The decimated mesh when it keeps the topology ``topo`` within ``max_faces``, else None.

    Kept: at most ``max_faces`` faces, a valid :class:`~solver.mesh.SurfaceMesh` (which refuses
    non-manifold edges and vertices, inconsistent orientation and degenerate faces) and the same
    genus, boundary loops and components.

    >>> from solver import shapes
    >>> v, f = shapes.sphere(1)
    >>> accept(v, f, (0, 0, 1), len(f)) is not None, accept(v, f, (1, 0, 1), len(f))
    (True, None)
    """
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or not 0 < f.shape[0] <= max_faces:
        return None
    if f.min() < 0 or f.max() >= v.shape[0]:
        return None
    try:
        out = SurfaceMesh(*_compact(v, f))
    except MeshError:
        return None
    return out if topology(out) == topo else None


#: Aggressiveness of the quadric simplifier, tried in turn until a result keeps the topology: the
#: library's default first; on some meshes it folds two faces onto each other and a gentler
#: schedule of collapses does not (a few tenths of a second each).
AGGRESSIVENESS = (7.0, 5.0, 3.0)


def quadric_simplify(
    mesh: SurfaceMesh, max_faces: int, aggressiveness: float = AGGRESSIVENESS[0]
) -> tuple[np.ndarray, np.ndarray] | None:
    """``fast-simplification``'s quadric decimation of ``mesh`` to ``max_faces`` triangles.

    Open boundaries are kept where they are (no edge touching a boundary vertex collapses), so
    a mesh with long boundaries may stay above the target; :func:`accept` checks the result.
    None for vertices outside R^3, which the library does not take.
    """
    if mesh.vertices.shape[1] != 3:
        return None
    import fast_simplification

    v, f = fast_simplification.simplify(
        np.array(mesh.vertices, dtype=np.float64),  # writable copies: the library needs them
        np.array(mesh.faces, dtype=np.int32),
        target_count=int(max_faces),
        agg=float(aggressiveness),
        preserve_border=mesh.n_boundaries > 0,
    )
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def quadric_decimate(mesh: SurfaceMesh, max_faces: int) -> SurfaceMesh | None:
    """The first quadric result over :data:`AGGRESSIVENESS` that :func:`accept` keeps, or None."""
    topo = topology(mesh)
    for aggressiveness in AGGRESSIVENESS:
        fast = quadric_simplify(mesh, max_faces, aggressiveness)
        if fast is None:
            return None
        out = accept(*fast, topo, max_faces)
        if out is not None:
            return out
    return None


def decimate(mesh: SurfaceMesh, max_faces: int) -> SurfaceMesh:
    """Reduce a mesh to at most ``max_faces`` triangles without changing its topology.

    The quadric simplifier (:func:`quadric_decimate`) first; when each of its results changes
    the topology, breaks the mesh or misses the target, the own edge collapse
    (:func:`~service.batch.edge_collapse.collapse_edges`). The result is checked again.

    Parameters
    ----------
    mesh : SurfaceMesh
        Input mesh (returned unchanged if it already has at most ``max_faces`` faces).
    max_faces : int
        Target face count, >= 1.

    Returns
    -------
    SurfaceMesh
        With ``n_faces <= max_faces`` and the same genus, n_boundaries and n_components.

    Raises
    ------
    MeshLoadError
        Code ``decimation_changes_topology`` when the target cannot be reached without changing
        the topology (or folding faces), e.g. a torus asked for fewer faces than it can have.
    """
    if int(max_faces) < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    if mesh.n_faces <= max_faces:
        return mesh
    fast = quadric_decimate(mesh, max_faces)
    if fast is not None:
        return fast
    topo = topology(mesh)
    v, f = collapse_edges(mesh.vertices, mesh.faces, max_faces)
    what = _describe(topo)
    if f.shape[0] > max_faces:
        raise MeshLoadError(
            "decimation_changes_topology",
            f"the mesh ({mesh.n_faces} faces; {what}) cannot be reduced to {max_faces} faces "
            f"without changing its topology or folding faces; the smallest reached is "
            f"{f.shape[0]} faces: raise max_faces",
        )
    try:
        out = SurfaceMesh(v, f)
    except MeshError as exc:
        raise MeshLoadError(
            "decimation_changes_topology", f"decimation produced an invalid mesh ({exc})"
        ) from None
    if topology(out) != topo:
        raise MeshLoadError(
            "decimation_changes_topology",
            f"decimating to {max_faces} faces would change the topology from {what} to "
            f"{_describe(topology(out))}",
        )
    return out
