"""Argument checks shared by the geometry modules: counts, positive numbers, vertex and face arrays."""

from __future__ import annotations

import numpy as np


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
