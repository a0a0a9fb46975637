"""Can a validated mesh be described under a descriptor config? Checked at upload, so that a mesh
the computation must refuse is refused with 422 before a job is queued for it.

The computation solves for ``k + n_components`` eigenpairs (the zero modes of each component are
dropped), and for ``torus_bands + n_components - 1`` on the character torus; an eigensolve needs
more free nodes than eigenpairs. Free nodes are the P1 vertices (P2: vertices and edges), less the
boundary nodes under Dirichlet conditions, which also need a boundary to exist. A tetrahedral
solid (P1 only) has its vertices as nodes, less its boundary vertices under Dirichlet conditions.
They are counted on the mesh the computation uses: refined to the config's minimum resolution
first (:mod:`solver.refine`), so a coarse but valid mesh (a cube of 12 triangles, a single
tetrahedron) is accepted.

:func:`check_computable` is the whole check of a parsed mesh before it is described (the
upload, the search and :func:`service.jobs.compute.compute` all check through it):
:func:`check_describable` and, for a surface, finite area.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from service.ingest.errors import MeshLoadError

if TYPE_CHECKING:
    from service.ingest.parsed import Mesh
    from solver import DescriptorConfig
    from solver.mesh import SurfaceMesh

__all__ = [
    "check_computable",
    "check_describable",
    "free_nodes",
    "refinement_levels_of",
    "required_eigenpairs",
]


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


def free_nodes(mesh: Any, order: int, boundary: str, levels: int = 0) -> int:
    """Free nodes of the discretisation of ``mesh`` with elements of ``order`` (1 or 2), after
    ``levels`` midpoint subdivisions (each: V + E vertices, 2E + 3F edges, 4F faces, and every
    boundary edge in two); a solid's P1 vertices (``levels`` ignored: pass the refined solid)."""
    if _is_solid(mesh):
        fixed = int(mesh.boundary_vertices.size) if boundary == "dirichlet" else 0
        return int(mesh.n_vertices) - fixed
    faces = np.asarray(mesh.faces, dtype=np.int64)
    v, e, f = int(mesh.n_vertices), int(mesh.n_edges), int(mesh.n_faces)
    for _ in range(levels):
        v, e, f = v + e, 2 * e + 3 * f, 4 * f
    n = v + (e if order == 2 else 0)
    if boundary == "dirichlet":
        on = _boundary_nodes(faces, int(mesh.n_vertices), order)
        if levels:  # a boundary loop has as many vertices as edges; P2 adds one node per edge
            b_edges = int(sum(len(loop) for loop in mesh.boundary_loops))
            b_vertices = b_edges * 2**levels
            on = b_vertices * (2 if order == 2 else 1)
        n -= on
    return n


def refinement_levels_of(mesh: SurfaceMesh, config: DescriptorConfig) -> int:
    """Subdivision levels the computation applies to ``mesh`` under ``config``
    (:func:`solver.refine.refinement_levels`)."""
    from solver.refine import refinement_levels

    min_vertices = int(config.refine_min_vertices)
    max_edge = float(config.refine_max_edge)
    if not (min_vertices or max_edge):
        return 0
    v = np.asarray(mesh.vertices)
    diameter = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    longest = float(np.max(mesh.edge_lengths))
    return refinement_levels(
        int(mesh.n_vertices), int(mesh.n_edges), int(mesh.n_faces), longest, diameter,
        min_vertices=min_vertices, max_edge=max_edge,
    )  # fmt: skip


def required_eigenpairs(mesh: Mesh, config: DescriptorConfig) -> int:
    """Eigenpairs the descriptor computation asks of one solve of ``mesh`` under ``config``."""
    n_comp = int(mesh.n_components)
    needed = int(config.k) + n_comp
    if int(config.torus_points) > 0 and not _is_solid(mesh):
        needed = max(needed, int(config.torus_bands) + n_comp - 1)
    return needed


def check_describable(mesh: Mesh, config: DescriptorConfig) -> None:
    """Raise ``too_few_nodes`` (422) unless ``mesh`` can be described under ``config``.

    Examples
    --------
    >>> from solver.mesh import SurfaceMesh
    >>> from service.settings import load_config
    >>> tri = SurfaceMesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> check_describable(tri, load_config(None))  # refined to 2145 vertices: accepted
    >>> unrefined = load_config('{"k": 20}')  # a stored config from before refinement
    >>> check_describable(tri, unrefined)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    service.ingest.errors.MeshLoadError: the mesh has 3 free nodes ...
    """
    from solver.solid import TetMesh

    order, boundary = int(config.order), str(config.boundary)
    solid = isinstance(mesh, TetMesh)
    if isinstance(mesh, TetMesh):
        from solver.solid_descriptors import refine_solid

        order = 1
        refined = refine_solid(mesh, config.refine_min_vertices, config.refine_max_edge)
        n_free = free_nodes(refined, order, boundary)
    else:
        if boundary == "dirichlet" and int(mesh.n_boundaries) == 0:
            raise MeshLoadError(
                "too_few_nodes",
                "the mesh is closed, but this server's descriptor config uses Dirichlet boundary "
                "conditions, which need a boundary; use a surface with a boundary",
            )
        n_free = free_nodes(mesh, order, boundary, refinement_levels_of(mesh, config))
    needed = required_eigenpairs(mesh, config)
    if n_free <= needed:
        elements = "P2 nodes (vertices and edges)" if order == 2 else "vertices"
        fixed = ", less the Dirichlet boundary nodes" if boundary == "dirichlet" else ""
        what = "solid" if solid else "mesh"
        raise MeshLoadError(
            "too_few_nodes",
            f"the {what} has {n_free} free nodes ({elements}{fixed}), but this server's descriptor "
            f"config needs more than {needed} (k={config.k} eigenpairs plus one per each of "
            f"{mesh.n_components} components), also after refining it to the config's minimum "
            f"resolution; use a finer mesh with at least {needed + 1}",
        )


def check_computable(mesh: Mesh, config: DescriptorConfig) -> None:
    """Raise the loader's coded error unless the descriptor computation can describe the parsed
    ``mesh`` under ``config``: a surface whose area overflows (coordinates too large) is
    ``invalid_mesh``, one with too few free nodes for ``config`` ``too_few_nodes``
    (:func:`check_describable`)."""
    from solver.mesh import SurfaceMesh

    if isinstance(mesh, SurfaceMesh):
        area = float(mesh.area)
        if not np.isfinite(area):
            largest = float(np.max(np.abs(mesh.vertices)))
            raise MeshLoadError(
                "invalid_mesh",
                f"the surface area overflows ({area}): coordinates up to {largest:.3g} are too "
                "large to compute with; rescale the mesh",
            )
    check_describable(mesh, config)
