"""Can a validated mesh be described under a descriptor config? Checked at upload, so that a mesh
the computation must refuse is refused with 422 before a job is queued for it.

The computation solves for ``k + n_components`` eigenpairs (the zero modes of each component are
dropped), and for ``torus_bands + n_components - 1`` on the character torus; an eigensolve needs
more free nodes than eigenpairs. Free nodes are the P1 vertices (P2: vertices and edges), less the
boundary nodes under Dirichlet conditions, which also need a boundary to exist. A tetrahedral
solid (P1 only) has its vertices as nodes, less its boundary vertices under Dirichlet conditions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.ingest.errors import MeshLoadError

__all__ = ["check_describable", "free_nodes", "required_eigenpairs"]


def _boundary_nodes(faces: np.ndarray, n_vertices: int, order: int) -> int:
    """Number of boundary nodes: vertices on boundary edges (P2: and the boundary edges)."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = edges[:, 0] * np.int64(n_vertices) + edges[:, 1]
    unique, counts = np.unique(key, return_counts=True)
    boundary = unique[counts == 1]
    n_vertices_on = np.unique(np.concatenate([boundary // n_vertices, boundary % n_vertices])).size
    return int(n_vertices_on + (boundary.size if order == 2 else 0))


def _is_solid(mesh: Any) -> bool:
    from solver.solid import TetMesh

    return isinstance(mesh, TetMesh)


def free_nodes(mesh: Any, order: int, boundary: str) -> int:
    """Free nodes of the discretisation of ``mesh`` with elements of ``order`` (1 or 2); a
    solid's P1 vertices."""
    if _is_solid(mesh):
        fixed = int(mesh.boundary_vertices.size) if boundary == "dirichlet" else 0
        return int(mesh.n_vertices) - fixed
    faces = np.asarray(mesh.faces, dtype=np.int64)
    n = int(mesh.n_vertices) + (int(mesh.n_edges) if order == 2 else 0)
    if boundary == "dirichlet":
        n -= _boundary_nodes(faces, int(mesh.n_vertices), order)
    return n


def required_eigenpairs(mesh: Any, config: Any) -> int:
    """Eigenpairs the descriptor computation asks of one solve of ``mesh`` under ``config``."""
    n_comp = int(mesh.n_components)
    needed = int(config.k) + n_comp
    if int(getattr(config, "torus_points", 0)) > 0 and not _is_solid(mesh):
        needed = max(needed, int(config.torus_bands) + n_comp - 1)
    return needed


def check_describable(mesh: Any, config: Any) -> None:
    """Raise ``too_few_nodes`` (422) unless ``mesh`` can be described under ``config``.

    Examples
    --------
    >>> from solver.mesh import SurfaceMesh
    >>> from service.jobs.compute import load_config
    >>> tri = SurfaceMesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> check_describable(tri, load_config(None))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    service.ingest.errors.MeshLoadError: the mesh has 3 free nodes ...
    """
    order, boundary = int(config.order), str(config.boundary)
    solid = _is_solid(mesh)
    if solid:
        order = 1
    elif boundary == "dirichlet" and int(mesh.n_boundaries) == 0:
        raise MeshLoadError(
            "too_few_nodes",
            "the mesh is closed, but this server's descriptor config uses Dirichlet boundary "
            "conditions, which need a boundary; upload a surface with a boundary",
        )
    n_free = free_nodes(mesh, order, boundary)
    needed = required_eigenpairs(mesh, config)
    if n_free <= needed:
        elements = "P2 nodes (vertices and edges)" if order == 2 else "vertices"
        fixed = ", less the Dirichlet boundary nodes" if boundary == "dirichlet" else ""
        what = "solid" if solid else "mesh"
        raise MeshLoadError(
            "too_few_nodes",
            f"the {what} has {n_free} free nodes ({elements}{fixed}), but this server's descriptor "
            f"config needs more than {needed} (k={config.k} eigenpairs plus one per each of "
            f"{mesh.n_components} components); upload a finer mesh with at least {needed + 1}",
        )
