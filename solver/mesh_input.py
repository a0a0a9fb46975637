""":class:`MeshError` and the checks of a mesh's raw input, shared by triangle surfaces
(:class:`solver.mesh.SurfaceMesh`) and tetrahedral solids (:class:`solver.solid.TetMesh`):
coordinate and cell arrays (shape, dtype, finite values), index ranges, cells that repeat a vertex,
unreferenced vertices and duplicate cells. Each message names the problem, the offending index or
value, and the fix."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .checks import repeats_a_vertex

__all__ = ["MESH_ERROR_CODES", "SOLID", "SURFACE", "CellNames", "MeshError"]

#: The values :attr:`MeshError.code` can take.
MESH_ERROR_CODES = ("empty_mesh", "invalid_mesh", "non_manifold", "degenerate_faces")


class MeshError(ValueError):
    """A mesh that :class:`~solver.mesh.SurfaceMesh` (or a solid) cannot accept.

    Parameters
    ----------
    message : str
        Human-readable description naming the problem, the offending index/value and the fix.
    code : str
        One of :data:`MESH_ERROR_CODES` (see :mod:`solver.mesh`).
    """

    def __init__(self, message: str, code: str = "invalid_mesh") -> None:
        if code not in MESH_ERROR_CODES:
            raise ValueError(f"unknown MeshError code {code!r}; expected one of {MESH_ERROR_CODES}")
        super().__init__(message)
        self.code = code

    @property
    def message(self) -> str:
        """The error message (same as ``str(err)``)."""
        return str(self.args[0])


@dataclass(frozen=True)
class CellNames:
    """How the messages name a kind of mesh and its cells."""

    #: the mesh ("mesh", "solid")
    mesh: str
    #: one cell in an index ("face 3", "tet 3") and the argument's name ("faces", "tets")
    cell: str
    argument: str
    #: a cell in words, singular and plural ("face", "faces"; "tetrahedron", "tetrahedra")
    noun: str
    nouns: str
    #: the simplest mesh's cell ("triangle", "tetrahedron")
    simplest: str
    corners: int
    min_dim: int
    #: advice after the expected cell array shape
    shape_hint: str = ""


SURFACE = CellNames(
    "mesh", "face", "faces", "face", "faces", "triangle", 3, 2,
    " (triangles only; triangulate polygons first)",
)  # fmt: skip
SOLID = CellNames("solid", "tet", "tets", "tetrahedron", "tetrahedra", "tetrahedron", 4, 3)


def coerce_arrays(vertices: Any, cells: Any, names: CellNames) -> tuple[np.ndarray, np.ndarray]:
    """Copies of the input as float64 (n, d) coordinates and int64 (m, corners) vertex indices,
    or :class:`MeshError`: empty input, a wrong shape or dtype, non-integer indices, non-finite
    coordinates."""
    try:
        v = np.array(vertices, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise MeshError(
            f"vertices must be a numeric (n, d) array of coordinates: {exc}", "invalid_mesh"
        ) from None
    cr = np.asarray(cells)
    if v.size == 0:
        raise MeshError(
            f"the {names.mesh} has no vertices; provide at least one {names.simplest}", "empty_mesh"
        )
    if cr.size == 0:
        raise MeshError(
            f"the {names.mesh} has no {names.nouns}; provide at least one {names.simplest}",
            "empty_mesh",
        )
    if v.ndim != 2 or v.shape[1] < names.min_dim:
        raise MeshError(
            f"vertices must have shape (n, d) with d >= {names.min_dim}, got shape {v.shape}",
            "invalid_mesh",
        )
    if cr.ndim != 2 or cr.shape[1] != names.corners:
        raise MeshError(
            f"{names.argument} must have shape (m, {names.corners}){names.shape_hint}, "
            f"got shape {cr.shape}",
            "invalid_mesh",
        )
    c = _integer_indices(cr, names)
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise MeshError(
            f"vertex {i} has a non-finite coordinate {v[i].tolist()} (NaN or inf); "
            f"{int((~finite).sum())} vertices are affected; fix or remove them",
            "invalid_mesh",
        )
    return v, c


def _integer_indices(cr: np.ndarray, names: CellNames) -> np.ndarray:
    """The cell array as int64 (integers, or floats with integer values), or MeshError."""
    if cr.dtype.kind in "iu":
        if cr.dtype.kind == "u" and int(cr.max()) > np.iinfo(np.int64).max:
            raise MeshError(f"{names.cell} index {int(cr.max())} is too large", "invalid_mesh")
        return cr.astype(np.int64, copy=True)
    if cr.dtype.kind == "f":
        bad = ~np.isfinite(cr) | (cr != np.round(cr))
        if np.any(bad):
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            raise MeshError(
                f"{names.cell} {i} has non-integer vertex indices {cr[i].tolist()}; "
                f"{names.cell} indices must be integers",
                "invalid_mesh",
            )
        return cr.astype(np.int64)
    raise MeshError(
        f"{names.argument} must be an integer array of vertex indices, got dtype {cr.dtype}",
        "invalid_mesh",
    )


def check_cells(cells: np.ndarray, n_vertices: int, names: CellNames) -> None:
    """:class:`MeshError` for an index out of range, a cell that repeats a vertex, a vertex no
    cell references, or two cells on the same vertices (in this order)."""
    c, n = cells, n_vertices
    bad = (c < 0) | (c >= n)
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        val = int(c[i, j])
        why = "a negative index" if val < 0 else f"the {names.mesh} has {n} vertices"
        raise MeshError(
            f"{names.cell} {i} references vertex {val}, but {why} (valid indices are 0..{n - 1})",
            "invalid_mesh",
        )
    rep = repeats_a_vertex(c)
    if rep.any():
        i = int(np.flatnonzero(rep)[0])
        raise MeshError(
            f"{names.cell} {i} repeats a vertex ({c[i].tolist()}); it is degenerate: remove it "
            f"({int(rep.sum())} such {names.nouns})",
            "degenerate_faces",
        )
    used = np.zeros(n, dtype=bool)
    used[c.ravel()] = True
    if not used.all():
        i = int(np.flatnonzero(~used)[0])
        raise MeshError(
            f"vertex {i} is not referenced by any {names.noun} ({int((~used).sum())} unreferenced "
            "vertices); remove unreferenced vertices first",
            "invalid_mesh",
        )
    _check_no_duplicates(c, names)


def _check_no_duplicates(c: np.ndarray, names: CellNames) -> None:
    """MeshError naming the first cell that uses the same vertices as an earlier one."""
    cs = np.sort(c, axis=1)
    _, first, inv, cnt = np.unique(
        cs, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    inv = inv.ravel()
    dup = (cnt[inv] > 1) & (np.arange(c.shape[0]) != first[inv])
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise MeshError(
            f"{names.argument} {int(first[inv[i]])} and {i} are duplicates (both use vertices "
            f"{cs[i].tolist()}); remove duplicate {names.nouns}",
            "non_manifold",
        )
