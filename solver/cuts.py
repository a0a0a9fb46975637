"""Cuts: paths along mesh edges that carry a phase jump.

A :class:`Cut` is either a closed loop of mesh vertices (the first vertex is *not* repeated at the
end) or an arc whose two end vertices lie on two different boundary loops. Together a list of cuts
represents a basis of the relative homology H_1(M, dM).

Orientation convention: a cut is traversed in the order of ``vertices``. Faces are oriented
counter-clockwise, so the face containing the directed edge (u -> v) lies to the *left* of a cut
that goes from u to v, and the face containing (v -> u) lies to its *right*. The phase e^{i beta} is
applied on the right side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .mesh import SurfaceMesh


@dataclass(frozen=True)
class Cut:
    """A path along mesh edges.

    Parameters
    ----------
    vertices : tuple of int
        Vertex indices in traversal order. For a closed loop the first vertex is not repeated.
    closed : bool
        True for a closed loop, False for a boundary-to-boundary arc.
    """

    vertices: tuple[int, ...]
    closed: bool

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices", tuple(int(v) for v in self.vertices))
        need = 3 if self.closed else 2
        if len(self.vertices) < need:
            kind = "closed loop" if self.closed else "arc"
            raise ValueError(f"a {kind} needs at least {need} vertices, got {len(self.vertices)}")

    @property
    def edge_array(self) -> np.ndarray:
        """Directed edges (n_edges, 2) in traversal order; a loop includes the closing edge."""
        v = np.asarray(self.vertices, dtype=np.int64)
        if self.closed:
            return np.column_stack([v, np.roll(v, -1)])
        return np.column_stack([v[:-1], v[1:]])

    def length(self, mesh: SurfaceMesh) -> float:
        """Total Euclidean length of the path on ``mesh`` (units of the vertex coordinates)."""
        e = self.edge_array
        d = mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]]
        return float(np.sqrt((d * d).sum(axis=1)).sum())

    def validate(self, mesh: SurfaceMesh) -> None:
        """Raise ``ValueError`` unless the cut runs along edges of ``mesh`` (and an arc ends on
        two different boundary loops)."""
        v = np.asarray(self.vertices, dtype=np.int64)
        if v.min() < 0 or v.max() >= mesh.n_vertices:
            bad = int(v[(v < 0) | (v >= mesh.n_vertices)][0])
            raise ValueError(
                f"cut vertex {bad} is out of range: the mesh has {mesh.n_vertices} vertices"
            )
        e = np.sort(self.edge_array, axis=1)
        idx = mesh.edge_index(e)
        if np.any(idx < 0):
            j = int(np.flatnonzero(idx < 0)[0])
            raise ValueError(
                f"cut step {j} from vertex {e[j, 0]} to {e[j, 1]} is not a mesh edge; "
                "a cut must run along edges of the mesh"
            )
        if not self.closed:
            label = mesh.boundary_loop_of_vertex
            a, b = int(label[v[0]]), int(label[v[-1]])
            if a < 0 or b < 0:
                end = v[0] if a < 0 else v[-1]
                raise ValueError(
                    f"arc end vertex {int(end)} is not on a boundary; an open cut must join two "
                    "boundary loops (pass closed=True for a loop)"
                )
            if a == b:
                raise ValueError(
                    f"arc joins boundary loop {a} to itself; an arc must join two different "
                    "boundary loops"
                )


def validate_cuts(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> tuple[Cut, ...]:
    """Check every cut against ``mesh`` (see :meth:`Cut.validate`); errors name the cut index.

    Raises ``TypeError`` for an entry that is not a :class:`Cut`, ``ValueError`` for a cut that
    does not run along the mesh's edges or an arc that does not join two boundary loops.
    """
    out = tuple(cuts)
    for k, c in enumerate(out):
        if not isinstance(c, Cut):
            raise TypeError(f"cuts[{k}] is a {type(c).__name__}, expected solver.Cut")
        try:
            c.validate(mesh)
        except ValueError as err:
            raise ValueError(f"cut {k}: {err}") from None
    return out
