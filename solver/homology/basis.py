"""A basis of H_1(M, dM) as cuts along mesh edges, shortest first."""

from __future__ import annotations

import numpy as np

from ..cuts import Cut
from ..mesh import SurfaceMesh
from .arcs import shortest_arcs, star_arcs
from .classes import HomologyCoordinates
from .loops import shortest_loops, tree_cotree_loops

#: Accepted values of ``method`` in :func:`homology_basis`.
HOMOLOGY_METHODS = ("shortest", "tree-cotree")


def homology_basis(
    mesh: SurfaceMesh, method: str = "shortest", seed: int = 0, n_roots: int = 8
) -> list[Cut]:
    """A basis of H_1(M, dM) as cuts along mesh edges, shortest first.

    Parameters
    ----------
    mesh : SurfaceMesh
        Orientable surface, possibly with several components and boundaries.
    method : {"shortest", "tree-cotree"}
        Greedy shortest basis (default) or Erickson-Whittlesey tree-cotree (see module docstring).
    seed : int
        Seed for the choice of base vertices; the result is deterministic for a given seed.
    n_roots : int
        Number of shortest-path trees per component for ``"shortest"`` (farthest-point spread);
        more roots find shorter loops on irregular shapes at linear extra cost.

    Returns
    -------
    list of Cut
        Per component 2g simple closed loops and ``max(b - 1, 0)`` arcs joining two different
        boundary loops, sorted by length (ties by vertex sequence); ``len == homology_rank(mesh)``.

    Examples
    --------
    >>> import numpy as np
    >>> from solver.mesh import SurfaceMesh
    >>> u, v = np.meshgrid(np.arange(6), np.arange(4), indexing="ij")
    >>> i = lambda a, b: (a % 6) * 4 + (b % 4)
    >>> a, b = u.ravel(), v.ravel()
    >>> faces = np.r_[np.c_[i(a, b), i(a + 1, b), i(a + 1, b + 1)],
    ...               np.c_[i(a, b), i(a + 1, b + 1), i(a, b + 1)]]
    >>> t, p = 2 * np.pi * u.ravel() / 6, 2 * np.pi * v.ravel() / 4
    >>> xyz = np.c_[(3 + np.cos(p)) * np.cos(t), (3 + np.cos(p)) * np.sin(t), np.sin(p)]
    >>> cuts = homology_basis(SurfaceMesh(xyz, faces))
    >>> len(cuts), [len(c.vertices) for c in cuts]
    (2, [4, 6])
    """
    if method not in HOMOLOGY_METHODS:
        raise ValueError(f"unknown homology method {method!r}; use one of {HOMOLOGY_METHODS}")
    if not isinstance(n_roots, int | np.integer) or n_roots < 1:
        raise ValueError(f"n_roots must be a positive integer, got {n_roots!r}")
    genus = mesh.component_genus
    comps = np.flatnonzero(genus > 0)
    cuts: list[Cut] = []
    if comps.size:
        if method == "shortest":
            coords = HomologyCoordinates(mesh)
            found = shortest_loops(mesh, coords, comps, mesh.edge_faces[:, 1] >= 0, n_roots, seed)
            short = np.array([c for c in comps if len(found.get(int(c), [])) != 2 * genus[c]])
            if short.size:
                more = shortest_loops(
                    mesh, coords, short, np.ones(mesh.n_edges, dtype=bool), n_roots, seed
                )
                found.update({int(c): more.get(int(c), []) for c in short})
        else:
            found, _ = tree_cotree_loops(mesh, comps, seed)
        for c in comps:
            got = found.get(int(c), [])
            if len(got) != 2 * genus[c]:  # pragma: no cover - guaranteed by the topology
                raise RuntimeError(
                    f"internal error: found {len(got)} loops for component {c} of genus {genus[c]}"
                )
            cuts.extend(got)
    cuts.extend(shortest_arcs(mesh) if method == "shortest" else star_arcs(mesh))
    lengths = [c.length(mesh) for c in cuts]
    order = sorted(range(len(cuts)), key=lambda i: (lengths[i], cuts[i].vertices))
    return [cuts[i] for i in order]
