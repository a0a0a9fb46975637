"""What every format parser returns: coordinates and triangles as read, before clean-up."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RawMesh"]


@dataclass(frozen=True)
class RawMesh:
    """A parsed file before merging, orientation and validation.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        Triangulated; indices not yet range-checked.
    n_input_vertices, n_input_faces : int
        Vertex and face (polygon / facet) records in the file.
    """

    vertices: np.ndarray
    faces: np.ndarray
    n_input_vertices: int
    n_input_faces: int
