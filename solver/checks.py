"""Argument checks shared by the geometry modules: counts, positive numbers, vertex and face
arrays, and the one rule for a degenerate face."""

from __future__ import annotations

import numpy as np

from .tolerances import tol


def check_count(name: str, value: int, minimum: int) -> int:
    """``value`` as an int, or ValueError when it is not an integer >= ``minimum``."""
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive_int(name: str, value: object) -> int:
    """``value`` as an int, or ValueError when it is not an integer (bool excluded) >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    out = int(value)
    if out < 1:
        raise ValueError(f"{name} must be at least 1, got {out}")
    return out


def check_positive(name: str, value: float) -> float:
    """``value`` as a float, or ValueError when it is not positive and finite."""
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def as_vertices(vertices: np.ndarray) -> np.ndarray:
    """Vertex coordinates as a float64 (n, d) array, or ValueError."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] < 1:
        raise ValueError(f"vertices must be an (n, d) array, got shape {v.shape}")
    return v


def as_faces(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Triangles as an int64 (m, 3) array indexing ``n_vertices`` vertices, or ValueError."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an (m, 3) integer array, got shape {f.shape} ({f.dtype})")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(
            f"faces reference vertex {int(f.max() if f.max() >= n_vertices else f.min())}, "
            f"but there are {n_vertices} vertices"
        )
    return f


# ---------------------------------------------------------------------------- degenerate faces
def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) triangle areas in any ambient dimension from the bivector of two edge vectors.

    ``|a ^ b|^2 = sum_{i<j} (a_i b_j - a_j b_i)^2`` keeps full accuracy for slivers, unlike
    Heron-type formulas, which lose the area of a needle in the rounding of its side lengths.
    """
    p = vertices[faces[:, 0]]
    a = vertices[faces[:, 1]] - p
    b = vertices[faces[:, 2]] - p
    d = vertices.shape[1]
    s = np.zeros(faces.shape[0])
    for i in range(d):
        for j in range(i + 1, d):
            w = a[:, i] * b[:, j] - a[:, j] * b[:, i]
            s += w * w
    return 0.5 * np.sqrt(s)


def repeats_a_vertex(cells: np.ndarray) -> np.ndarray:
    """(m,) bool: the cells (triangles, tetrahedra: (m, k) vertex ids) that use one vertex twice,
    degenerate whatever the geometry."""
    c = np.sort(cells, axis=1)
    return (np.diff(c, axis=1) == 0).any(axis=1)


def degenerate_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """The area at or below which a face of the mesh is degenerate: ``tol.area_rel`` times the
    squared mean length of the faces' sides (on a closed mesh the mean edge length)."""
    if faces.shape[0] == 0:
        return 0.0
    p = vertices[faces]
    sides = p[:, [1, 2, 0]] - p
    mean_side = float(np.sqrt(np.sum(sides**2, axis=2)).mean())
    return tol.area_rel * mean_side**2


def degenerate_faces(
    vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray | None = None
) -> np.ndarray:
    """(m,) bool: the faces of zero area, whose area is not above :func:`degenerate_area` (a NaN
    area counts as degenerate). The one rule of the mesh validation, the assembly and the
    loader's repair; ``areas``: the face areas if already computed (:func:`triangle_areas`)."""
    if faces.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    a = triangle_areas(vertices, faces) if areas is None else areas
    return ~(a > degenerate_area(vertices, faces))
