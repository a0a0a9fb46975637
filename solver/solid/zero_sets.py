"""Zero surfaces of real sections of a flat bundle on a solid, by marching tetrahedra."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..discretize import check_phases
from ..level_sets import CYCLE_SIZES, CYCLES, LOCAL_EDGES, cycle_triangles
from ..orientation import orientation_flips
from ..tolerances import tol
from .cohomology import check_cocycles
from .mesh import TetMesh


def _orient_triangles(tri: np.ndarray) -> np.ndarray:
    """Flip triangles so that every edge shared by two of them is traversed in opposite
    directions, where the surface allows it (per component, keeping the majority's orientation);
    returns the input unchanged if it is non-orientable."""
    flip = orientation_flips(tri)
    if flip is None or not flip.any():
        return tri
    out = tri.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def zero_surface(
    mesh: TetMesh,
    values: Any,
    cocycles: Any = None,
    phases: Any = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a real section of the bundle, by marching tetrahedra.

    With every phase a multiple of pi the bundle is real: a section jumps by
    ``(-1)^(sum_k (beta_k / pi) w_k)`` along each edge. Inside each tetrahedron the values are
    brought to one local gauge (relative to its first oriented vertex), the P1 function's zero set
    there is a triangle or a quad (split along its shorter diagonal), and crossings on shared
    edges are welded; a common sign flip does not move a crossing, so the pieces fit. For the first
    eigenfunction with phase pi on a generator this is a smooth representative of the generator
    class in H_2(M, dM) (paper §4.6). Triangles are oriented consistently where the surface is
    orientable (normal from negative to positive values for the trivial bundle).

    Parameters
    ----------
    mesh : TetMesh
    values : (n,) float or complex
        Vertex values (a complex array must be real up to ``tol.real_section`` of its largest modulus, as the
        eigenvectors of a real pencil rotated by :func:`solver.spectrum.rotate_to_reference`).
        Exact zeros count as positive. With Dirichlet eigenfunctions the boundary itself is zero
        and is not part of the result.
    cocycles : (c, E) int, optional
        Default ``mesh.cocycles`` when phases are given.
    phases : (c,) float
        Multiples of pi.

    Returns
    -------
    vertices : (k, d) float64
        One point on every crossed edge.
    triangles : (f, 3) int64
    """
    if not isinstance(mesh, TetMesh):
        raise ValueError(f"mesh must be a solver.solid.TetMesh, got {type(mesh).__name__}")
    x = _real_values(mesh, values)
    y, te = _gauged_corner_values(mesh, x, _edge_parity(mesh, cocycles, phases))
    code = (y < 0) @ np.array([1, 2, 4, 8])
    size = CYCLE_SIZES[code]
    act = np.flatnonzero(size > 0)
    if act.size == 0:
        return np.zeros((0, mesh.dim)), np.zeros((0, 3), dtype=np.int64)
    corner, pts = _welded_crossings(mesh, y, te, code, act)
    return pts, _orient_triangles(cycle_triangles(corner, size[act], pts))


def _real_values(mesh: TetMesh, values: Any) -> np.ndarray:
    """The section's vertex values as real (n,) float64, or ValueError (wrong shape, complex
    beyond ``tol.real_section`` of the largest modulus, not finite)."""
    x = np.asarray(values)
    if x.shape != (mesh.n_vertices,):
        raise ValueError(
            f"values must have shape ({mesh.n_vertices},) (one per vertex), got {x.shape}"
        )
    if np.iscomplexobj(x):
        scale = np.abs(x).max()
        if np.abs(x.imag).max() > tol.real_section * scale:
            raise ValueError(
                "values are complex; a zero surface needs a real section (phases "
                "multiples of pi, eigenvectors rotated to be real)"
            )
        x = x.real
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values contain {int((~np.isfinite(x)).sum())} NaN or inf entries")
    return x


def _edge_parity(mesh: TetMesh, cocycles: Any, phases: Any) -> np.ndarray:
    """(E,) 0/1: whether the real bundle flips the sign along each edge,
    ``sum_k (beta_k / pi) w_k mod 2``; ValueError for phases that are not multiples of pi."""
    b = np.asarray(phases, dtype=np.float64).ravel()
    if cocycles is None:
        w = (
            np.asarray(mesh.cocycles, dtype=np.int64)
            if b.size
            else np.zeros((0, mesh.n_edges), dtype=np.int64)
        )
    else:
        w = check_cocycles(mesh, cocycles)
    b = check_phases(b, w.shape[0])
    q = b / np.pi
    if np.any(np.abs(q - np.round(q)) > tol.pi_multiple):
        raise ValueError(
            f"zero_surface needs phases that are multiples of pi (a real bundle), got {b.tolist()}"
        )
    if not w.shape[0]:
        return np.zeros(mesh.n_edges, dtype=np.int64)
    return (np.round(q).astype(np.int64) @ w) % 2


def _gauged_corner_values(
    mesh: TetMesh, x: np.ndarray, parity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Corner values (m, 4) of every oriented tet in the gauge of its first vertex, and the
    global ids (m, 6) of its local edges (:data:`solver.level_sets.LOCAL_EDGES`)."""
    ot = mesh.oriented_tets
    m = ot.shape[0]
    te = mesh.edge_index(
        np.column_stack([ot[:, LOCAL_EDGES[:, 0]].ravel(), ot[:, LOCAL_EDGES[:, 1]].ravel()])
    ).reshape(m, 6)
    sign = np.ones((m, 4))
    sign[:, 1:] = 1.0 - 2.0 * parity[te[:, :3]]  # edges 01, 02, 03 from the local root
    return x[ot] * sign, te


def _welded_crossings(
    mesh: TetMesh, y: np.ndarray, te: np.ndarray, code: np.ndarray, act: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per active tet (``act``, sign codes ``code``) the welded crossing id of each corner of its
    zero cycle (-1 past the cycle's end), and the crossing point of every crossed edge (linear
    interpolation in the first tet that crosses it)."""
    ot = mesh.oriented_tets
    cyc = CYCLES[code[act]]
    valid = cyc >= 0
    ge = np.where(valid, np.take_along_axis(te[act], np.maximum(cyc, 0), axis=1), -1)
    _, first, vid = np.unique(ge[valid], return_index=True, return_inverse=True)
    corner = -np.ones(ge.shape, dtype=np.int64)
    corner[valid] = vid.ravel()
    # crossing point of each welded edge, from the first tet that crosses it
    rows = np.nonzero(valid)[0][first]
    locj = cyc[valid][first]
    tt = act[rows]
    pa, pb = LOCAL_EDGES[locj, 0], LOCAL_EDGES[locj, 1]
    ya, yb = y[tt, pa], y[tt, pb]
    t = ya / (ya - yb)
    xa, xb = mesh.vertices[ot[tt, pa]], mesh.vertices[ot[tt, pb]]
    return corner, xa + t[:, None] * (xb - xa)
