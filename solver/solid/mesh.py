"""Tetrahedral solids that carry their integer cohomology: :class:`TetMesh`."""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .cohomology import cocycle_basis
from .complex import TetComplex, readonly


class TetMesh(TetComplex):
    """A validated tetrahedral solid in R^d (d >= 3): a compact orientable 3-manifold with boundary.

    Parameters
    ----------
    vertices : array_like, shape (n, d)
        Coordinates, d >= 3 (volumes in units cubed). Only inner products of edge vectors are
        used, so the metric is that of straight tetrahedra in R^d.
    tets : array_like, shape (m, 4)
        Vertex indices; each tetrahedron may have either orientation. Every vertex must be used.

    Raises
    ------
    MeshError
        Empty or malformed input, out-of-range or repeated vertices, unreferenced vertices,
        zero-volume or duplicate tetrahedra, a triangle shared by three or more tetrahedra, a vertex
        whose star is not a ball (interior) or half-ball (boundary), or a non-orientable solid.

    Notes
    -----
    ``edges`` are the unique sorted vertex pairs, ``faces`` the unique sorted vertex triples, both
    lexicographic. ``tet_edges[t, j]`` is the edge of local pair ``LOCAL_EDGES[j]`` of
    ``tets[t]``, ``tet_faces[t, k]`` the face opposite local vertex k of ``tets[t]``.
    ``face_edges[f] = [ab, bc, ac]`` for ``faces[f] = (a, b, c)``, so a 1-cochain w is closed on f
    iff ``w[ab] + w[bc] - w[ac] == 0``. ``face_tets[f]`` holds its one or two tetrahedra (-1 for
    the second of a boundary face).

    Examples
    --------
    >>> from solver.solid import box
    >>> v, t = box((1.0, 1.0, 1.0), (2, 2, 2))
    >>> m = TetMesh(v, t)
    >>> m.n_tets, round(m.volume, 12), m.betti_numbers, m.boundary_surface.genus
    (48, 1.0, (1, 0, 0, 0), 0)
    """

    @cached_property
    def cocycles(self) -> np.ndarray:
        """(b1, E) int8 integer basis of H^1(M; Z), see :func:`cocycle_basis` (cached)."""
        return readonly(cocycle_basis(self))

    @property
    def b1(self) -> int:
        """rank H_1(M) = rank H^1(M) = rank H_2(M, dM) (Lefschetz duality)."""
        return int(self.cocycles.shape[0])

    @cached_property
    def betti_numbers(self) -> tuple[int, int, int, int]:
        """(b0, b1, b2, b3): b3 counts closed components, b2 follows from
        chi = b0 - b1 + b2 - b3."""
        closed = np.ones(self._n_components, dtype=bool)
        closed[self._tet_component[self._face_tets[self._boundary_faces, 0]]] = False
        b3 = int(closed.sum())
        b2 = self.euler_characteristic - self.b0 + self.b1 + b3
        return (self.b0, self.b1, int(b2), b3)

    def topology(self) -> dict[str, int | float]:
        """Summary dict: n_vertices, n_tets, n_components, b0, b1, b2, b3,
        euler_characteristic, volume."""
        b0, b1, b2, b3 = self.betti_numbers
        return {
            "n_vertices": self.n_vertices,
            "n_tets": self.n_tets,
            "n_components": self.n_components,
            "b0": b0,
            "b1": b1,
            "b2": b2,
            "b3": b3,
            "euler_characteristic": self.euler_characteristic,
            "volume": self.volume,
        }

    def __repr__(self) -> str:
        return (
            f"TetMesh(n_vertices={self.n_vertices}, n_tets={self.n_tets}, dim={self.dim}, "
            f"n_components={self.n_components}, volume={self.volume:.6g})"
        )
