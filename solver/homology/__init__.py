"""Bases of the first relative homology H_1(M, dM) as cuts along mesh edges.

For each connected component of genus g with b boundary loops, a basis of H_1(M, dM) has
``2g + max(b - 1, 0)`` generators: 2g closed loops and ``b - 1`` arcs between boundary loops.
:func:`homology_basis` returns them as :class:`~solver.cuts.Cut` objects, shortest first.

Homology classes are computed over Z_2 as intersection numbers with a fixed basis of the
*absolute* homology H_1(M; Z_2), which by Lefschetz duality determines a relative class:

* for each of 2g *dual cycles* (a leftover edge of a tree-cotree decomposition in which every
  boundary loop except one edge belongs to the vertex tree, closed by its path in the face tree),
  the parity of the number of cut edges the dual cycle crosses;
* for every boundary loop of a component except its first, the parity of the number of arc ends
  on that loop (the intersection with a loop pushed slightly into the surface).

These coordinates are the columns of :func:`z2_homology_classes`.

Modules, each importing only those before it: :mod:`.z2` (bit-packed Z_2 ranks), :mod:`.forests`
(rooted forests, edge graphs), :mod:`.classes` (homology coordinates), :mod:`.loops` and
:mod:`.arcs` (candidate generators), :mod:`.basis` (:func:`homology_basis`).

Methods
-------
``"shortest"`` (default)
    Greedy shortest basis: candidate loops are the fundamental cycles of shortest-path trees rooted
    at ``n_roots`` well-spread vertices per component (farthest-point sampling, seeded), with the
    common tail of the two tree paths removed so every loop is simple. Candidates are taken in
    order of length and kept while independent in Z_2 homology. Arcs are shortest paths between
    boundary loops, chosen greedily by length (a minimum spanning tree of the boundary loops), so
    an arc may join any two loops of a component. Candidate loops use interior edges only when that
    suffices, so loops do not run along the boundary.
``"tree-cotree"``
    Erickson & Whittlesey: a shortest-path tree T of the vertices, a spanning tree of the dual graph
    (each boundary loop counted as one extra face) using edges not in T, and one loop in T per
    leftover edge; arcs are shortest paths from boundary loop 0 of each component to each other
    loop, avoiding the component's remaining loops where possible.

Both methods return all generators, loops and arcs together, sorted by length (the canonical
order used by descriptors). Arcs run from the lower-numbered boundary loop to the higher-numbered
one; a loop starts where its two tree paths part.

Cost of ``"shortest"``: ``n_roots`` Dijkstra runs plus up to ``2 * 2g`` refinement runs (two
rounds that re-root at the far side of each chosen loop), each O(E log V); the class bookkeeping
is O(V log V) per run with bit-packed classes. Loops from ``"tree-cotree"`` may run along boundary
edges when a face has two boundary edges on one loop; ``"shortest"`` avoids boundary edges.
"""

from __future__ import annotations

from .basis import HOMOLOGY_METHODS, homology_basis
from .classes import homology_classes, homology_rank, z2_homology_classes
from .z2 import z2_rank

__all__ = [
    "HOMOLOGY_METHODS",
    "homology_basis",
    "homology_classes",
    "homology_rank",
    "z2_homology_classes",
    "z2_rank",
]
