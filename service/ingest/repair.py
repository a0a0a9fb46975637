"""Clean-up after parsing: merge duplicate vertices, drop unreferenced ones, make the orientation
consistent, and validate as a :class:`~solver.mesh.SurfaceMesh` (:func:`build_mesh`, which
repairs nothing else); :func:`repaired_mesh` applies the repairs of
:mod:`service.ingest.topology_repair` to a mesh that fails, and :func:`drop_stray_components`
the one rule on components (:data:`STRAY_AREA_SHARE`)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from service.ingest.errors import MeshLoadError
from solver.checks import repeats_a_vertex
from solver.mesh import MeshError, SurfaceMesh
from solver.orientation import orientation_flips

__all__ = [
    "STRAY_AREA_SHARE",
    "build_mesh",
    "drop_stray_components",
    "merge_vertices",
    "orient_consistently",
    "orientation_mask",
    "repaired_mesh",
]

#: A connected component with less than this share of the total area is a stray part (a speck of
#: scan noise, a marker solid left in the file) and is dropped with a record: its zero mode would
#: take a place at the bottom of every spectrum and its shape says nothing about the object.
STRAY_AREA_SHARE = 0.05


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


def orientation_mask(f: np.ndarray) -> np.ndarray:
    """(m,) bool: the faces to reverse so that every interior edge is traversed once in each
    direction (:func:`solver.orientation.orientation_flips`); none for meshes with non-manifold
    edges or non-orientable components (validation reports them)."""
    none = np.zeros(f.shape[0], dtype=bool)
    if f.shape[0] == 0:
        return none
    tail, head = f.ravel(), f[:, [1, 2, 0]].ravel()
    n = int(f.max()) + 1
    _, counts = np.unique(np.minimum(tail, head) * n + np.maximum(tail, head), return_counts=True)
    if (counts > 2).any():
        return none
    flip = orientation_flips(f)
    return none if flip is None else flip


def orient_consistently(f: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip faces so that every interior edge is traversed once in each direction.

    Per connected component the orientation of the majority of faces is kept
    (:func:`orientation_mask`). Returns ``(faces, n_flipped)``.
    """
    flip = orientation_mask(f)
    if not flip.any():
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
    rep = repeats_a_vertex(f)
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


def repaired_mesh(
    v: np.ndarray, f: np.ndarray, orient: bool
) -> tuple[SurfaceMesh, int, int, dict[str, int]]:
    """Repair (:func:`service.ingest.topology_repair.repair_faces`) and validate ->
    ``(mesh, n_unreferenced, n_flipped, record)``; raises the coded error of what is left."""
    from service.ingest.topology_repair import flip_zero_area, repair_faces

    rv, rf, record = repair_faces(v, f)
    flip = orientation_mask(rf) if orient else np.zeros(rf.shape[0], dtype=bool)
    if flip.any():
        rf = rf.copy()
        rf[flip] = rf[flip][:, ::-1]
    # the faces of an edge flip carry the mark of the face they split: only reversed faces that
    # are left count
    rf, flip, n_zero = flip_zero_area(rv, rf, flip)
    record.update(flipped_faces=int(flip.sum()), zero_area_faces=n_zero)
    record = {k: n for k, n in record.items() if n}
    if rf.shape[0] == 0:
        raise MeshLoadError(
            "degenerate_faces",
            f"every one of the {f.shape[0]} faces is degenerate or cancelled by its duplicate "
            f"({', '.join(f'{n} {k}' for k, n in record.items())}): nothing of the surface is left",
        )
    mesh, n_unref, n_flipped = build_mesh(rv, rf, rf, orient)
    return mesh, n_unref, n_flipped, record


def drop_stray_components(mesh: SurfaceMesh) -> tuple[SurfaceMesh, int]:
    """Drop the components of less than :data:`STRAY_AREA_SHARE` of the area ->
    ``(mesh, n_dropped)``; the mesh itself when there are none."""
    if mesh.n_components < 2:
        return mesh, 0
    comp = mesh.face_component
    area = np.bincount(comp, weights=mesh.face_areas, minlength=mesh.n_components)
    stray = area < STRAY_AREA_SHARE * area.sum()
    if not stray.any():
        return mesh, 0
    keep = ~stray[comp]
    f = mesh.faces[keep]
    used = np.zeros(mesh.n_vertices, dtype=bool)
    used[f.ravel()] = True
    out = SurfaceMesh(mesh.vertices[used], (np.cumsum(used) - 1)[f])
    return out, int(stray.sum())
