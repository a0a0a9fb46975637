"""Clean-up after parsing: merge duplicate vertices, drop unreferenced ones, refuse faces that use
a vertex twice, make the orientation consistent, and validate as a
:class:`~solver.mesh.SurfaceMesh`. Degenerate faces are refused, never patched."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from service.ingest.errors import MeshLoadError
from solver.mesh import MeshError, SurfaceMesh
from solver.orientation import orientation_flips

__all__ = ["build_mesh", "merge_vertices", "orient_consistently"]


def merge_vertices(v: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (transitively); keeps first-appearance order.

    Returns ``(merged (k, 3), inverse (n,))`` with ``merged[inverse] ~= v``.
    """
    _, first, inv = np.unique(v + 0.0, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    inv, reps = rank[inv], first[order]
    if tol > 0 and reps.size > 1:
        pairs = cKDTree(v[reps]).query_pairs(tol, output_type="ndarray")
        if pairs.size:
            k = reps.size
            g = sp.coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), (k, k))
            n_comp, lab = connected_components(g, directed=False)
            lead = np.full(n_comp, k, dtype=np.int64)
            np.minimum.at(lead, lab, np.arange(k))
            order2 = np.argsort(lead)
            rank2 = np.empty_like(order2)
            rank2[order2] = np.arange(n_comp)
            inv, reps = rank2[lab][inv], reps[lead[order2]]
    return v[reps], inv


def orient_consistently(f: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip faces so that every interior edge is traversed once in each direction.

    Per connected component the orientation of the majority of faces is kept
    (:func:`solver.orientation.orientation_flips`). Meshes with non-manifold edges or
    non-orientable components are returned unchanged (validation reports them). Returns
    ``(faces, n_flipped)``.
    """
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    n = int(f.max()) + 1
    _, counts = np.unique(np.minimum(tail, head) * n + np.maximum(tail, head), return_counts=True)
    if (counts > 2).any():
        return f, 0
    flip = orientation_flips(f)
    if flip is None or not flip.any():
        return f, 0
    out = f.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int(flip.sum())


def build_mesh(
    v: np.ndarray, f: np.ndarray, file_faces: np.ndarray, orient: bool
) -> tuple[SurfaceMesh, int, int]:
    """Drop unreferenced vertices, orient, validate -> (mesh, n_unreferenced, n_flipped)."""
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    n_unref = int((~used).sum())
    if n_unref:
        v, f = v[used], (np.cumsum(used) - 1)[f]
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    if rep.any():
        i = int(np.flatnonzero(rep)[0])
        raise MeshLoadError(
            "degenerate_faces",
            f"{int(rep.sum())} faces use the same vertex twice (first: triangle {i}, vertices "
            f"{file_faces[i].tolist()} in the file); remove degenerate faces",
        )
    n_flipped = 0
    if orient:
        f, n_flipped = orient_consistently(f)
    try:
        return SurfaceMesh(v, f), n_unref, n_flipped
    except MeshError as exc:
        raise MeshLoadError(getattr(exc, "code", "invalid_mesh"), str(exc)) from None
