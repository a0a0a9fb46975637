"""Flat connections given by phase jumps across cuts: per-element corner phases.

Following the paper (§3.2, Fig. 4), a section jumps by ``exp(i beta_k)`` across cut ``gamma_k``: on
the elements to the RIGHT of the cut (orientation convention of :mod:`solver.cuts`) the basis
function of every node on the cut is multiplied by ``exp(i beta_k)``; several cuts through one node
multiply.

Implementation. For each cut and each element node (vertex corner ``(f, v)`` or P2 edge node) we
compute an integer *winding* ``w_k`` such that the corner phase is ``exp(i sum_k beta_k w_k)``. Around
a vertex v on cut k the corners form a fan; crossing an edge {v, s} of the fan from the face left of
the cut's traversal ``v -> s`` to the face right of it raises w by the cut's net number of
traversals of ``v -> s`` (traversals ``s -> v`` count -1). The windings are integrated around every
fan at once with a breadth-first spanning forest of the corner graph (scipy.sparse.csgraph) and
normalised so that the smallest winding at each vertex is 0. For a simple cut this is exactly
"the sector right of the cut gets 1, the left sector 0"; it also handles cuts ending on a
boundary, cuts sharing vertices or edges with other cuts, and a non-simple cut that crosses or
retraces itself (the winding then counts passes; an edge traversed once in each direction cancels).
The phases depend only on the relative jumps; any other normalisation is a diagonal unitary gauge
that leaves spectra unchanged.

The result never depends on phases, so :func:`cut_sides` runs once per mesh and cut set and
:func:`corner_phases` is a cheap function of the phase vector.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from .cuts import Cut, validate_cuts
from .fem.expansions import unit_phase

if TYPE_CHECKING:  # pragma: no cover
    from .mesh import SurfaceMesh

__all__ = ["CutSides", "corner_phases", "corner_windings", "cut_faces", "cut_sides"]


@dataclass(frozen=True, eq=False)
class CutSides:
    """Nonzero integer windings of element nodes about each cut (phase independent).

    Attributes
    ----------
    n_cuts : int
    order : int
        Element order, 1 (nodes per element q = 3) or 2 (q = 6, edge node ``3 + j`` on the edge
        from local vertex ``j`` to ``(j + 1) % 3``).
    n_elements : int
        Number of faces m.
    cut : (N,) int64
        Cut id of each entry.
    element : (N,) int64
        Face of each entry.
    local : (N,) int64
        Local node (0..q-1) of each entry.
    winding : (N,) int64
        Nonzero winding; the corner phase is ``exp(i sum_k beta_k * winding)``.
    """

    n_cuts: int
    order: int
    n_elements: int
    cut: np.ndarray
    element: np.ndarray
    local: np.ndarray
    winding: np.ndarray

    @property
    def nodes_per_element(self) -> int:
        return 3 if self.order == 1 else 6

    def right_side(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(element, local)`` of the nodes with positive winding about cut ``k`` (its right side)."""
        if not 0 <= k < self.n_cuts:
            raise ValueError(f"cut index {k} is out of range: there are {self.n_cuts} cuts")
        sel = (self.cut == k) & (self.winding > 0)
        return self.element[sel], self.local[sel]


def _half_edge_twins(faces: np.ndarray, face_edges: np.ndarray) -> np.ndarray:
    """``twin[h]`` for half-edges ``h = 3 f + j`` (``faces[f, j] -> faces[f, (j + 1) % 3]``);
    -1 on boundary edges."""
    he_edge = face_edges.ravel()
    order = np.argsort(he_edge, kind="stable")
    counts = np.bincount(he_edge)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    twin = np.full(he_edge.size, -1, dtype=np.int64)
    inner = np.flatnonzero(counts == 2)
    a, b = order[starts[inner]], order[starts[inner] + 1]
    twin[a], twin[b] = b, a
    return twin


def _gather_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for all (s, c), vectorised."""
    total = int(counts.sum())
    offsets = np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + (np.arange(total) - offsets)


class _MeshTopology:
    """Half-edge twins and the vertex -> corner map of a mesh (computed once per call)."""

    def __init__(self, mesh: SurfaceMesh) -> None:
        f = np.asarray(mesh.faces, dtype=np.int64)
        self.faces = f
        self.edge_index = mesh.edge_index
        self.edges = np.asarray(mesh.edges, dtype=np.int64)
        self.twin = _half_edge_twins(f, np.asarray(mesh.face_edges, dtype=np.int64))
        fe = np.asarray(mesh.face_edges, dtype=np.int64).ravel()
        # half-edges of each edge: first and second in sorted order (second -1 on the boundary)
        order = np.argsort(fe, kind="stable")
        counts = np.bincount(fe, minlength=self.edges.shape[0])
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.edge_he = np.full((self.edges.shape[0], 2), -1, dtype=np.int64)
        self.edge_he[:, 0] = order[starts]
        two = counts == 2
        self.edge_he[two, 1] = order[starts[two] + 1]
        self.tail = f.ravel()
        corner_vertex = f.ravel()
        self.vc_order = np.argsort(corner_vertex, kind="stable")  # corners grouped by vertex
        self.vc_count = np.bincount(corner_vertex, minlength=mesh.n_vertices)
        self.vc_start = np.concatenate([[0], np.cumsum(self.vc_count)[:-1]])


def _cut_windings(topo: _MeshTopology, cut: Cut, k: int, order: int) -> tuple[np.ndarray, ...]:
    """(element, local, winding) of the nonzero windings about one cut."""
    empty = np.zeros(0, dtype=np.int64)
    directed = cut.edge_array
    e = topo.edge_index(directed)  # the cut was validated to run along edges
    sign = np.where(directed[:, 0] < directed[:, 1], 1, -1)
    ue, inv = np.unique(e, return_inverse=True)
    net = np.bincount(inv.ravel(), weights=sign, minlength=ue.size).round().astype(np.int64)
    keep = net != 0
    ue, net = ue[keep], net[keep]
    if ue.size == 0:
        return empty, empty, empty
    # sigma_h = net traversals of the half-edge's own direction tail -> head
    he = topo.edge_he[ue]  # (c, 2)
    he_net = np.where(topo.tail[he] == topo.edges[ue, 0][:, None], net[:, None], -net[:, None])
    valid = he >= 0
    he_ids, he_sigma = he[valid], he_net[valid]
    srt = np.argsort(he_ids)
    he_ids, he_sigma = he_ids[srt], he_sigma[srt]

    # corners at the cut's vertices, grouped by vertex
    verts = np.unique(topo.edges[ue].ravel())
    cnt = topo.vc_count[verts]
    corners = topo.vc_order[_gather_ranges(topo.vc_start[verts], cnt)]  # global ids 3 f + j
    L = corners.size
    local_of = np.argsort(corners)
    sorted_corners = corners[local_of]

    def local_index(c: np.ndarray) -> np.ndarray:
        return local_of[np.searchsorted(sorted_corners, c)]

    # fan adjacency: the outgoing half-edge of corner (f, j) is h = 3 f + j; its twin h' = 3 f' + j'
    # ends at the same vertex, in corner 3 f' + (j' + 1) % 3. w(partner) - w(corner) = sigma_h.
    tw = topo.twin[corners]
    has = tw >= 0
    src = np.flatnonzero(has)
    t = tw[has]
    partner = local_index(3 * (t // 3) + (t % 3 + 1) % 3)
    pos = np.minimum(np.searchsorted(he_ids, corners[has]), max(he_ids.size - 1, 0))
    weight = np.where(he_ids[pos] == corners[has], he_sigma[pos], 0)

    # spanning forest from a virtual root joined to the first corner of every vertex
    root = L
    firsts = np.cumsum(cnt) - cnt
    gi = np.concatenate([src, np.full(firsts.size, root)])
    gj = np.concatenate([partner, firsts])
    graph = sp.csr_matrix((np.ones(gi.size), (gi, gj)), shape=(L + 1, L + 1))
    reached, pred = breadth_first_order(graph, root, directed=False, return_predecessors=True)
    if reached.size != L + 1:
        raise ValueError(
            f"cut {k}: the faces around a cut vertex do not form one fan; the mesh is not manifold"
        )
    # weight of each tree edge pred -> node from the directed adjacency list (both directions)
    key = np.concatenate([src * (L + 1) + partner, partner * (L + 1) + src])
    val = np.concatenate([weight, -weight])
    ks = np.argsort(key, kind="stable")
    key, val = key[ks], val[ks]
    nodes = np.arange(L)
    p = pred[:L]
    acc = np.zeros(L + 1, dtype=np.int64)
    tree = p != root
    q = np.searchsorted(key, p[tree] * (L + 1) + nodes[tree])
    acc[:L][tree] = val[q]
    anc = np.append(np.where(tree, p, root), root)
    while np.any(anc != root):  # pointer jumping: O(log depth) vectorised sweeps
        acc = acc + acc[anc]
        anc = anc[anc]
    w = acc[:L]
    w = w - np.repeat(np.minimum.reduceat(w, firsts), cnt)
    bad = np.flatnonzero(w[partner] - w[src] != weight)
    if bad.size:
        v = int(topo.tail[corners[src[bad[0]]]])
        raise ValueError(
            f"cut {k} does not close up at vertex {v}: its traversals in and out of the vertex do "
            "not balance; a cut must be a closed loop or an arc between boundary loops"
        )
    nz = w != 0
    elem, loc, wind = corners[nz] // 3, corners[nz] % 3, w[nz]
    if order == 2:
        # edge node of an interior cut edge: the face right of the net traversal gets |net|;
        # the face containing h lies right of head -> tail, i.e. of a net negative sigma_h
        right = (he_sigma < 0) & (topo.twin[he_ids] >= 0)
        h = he_ids[right]
        elem = np.concatenate([elem, h // 3])
        loc = np.concatenate([loc, 3 + h % 3])
        wind = np.concatenate([wind, -he_sigma[right]])
    return elem.astype(np.int64), loc.astype(np.int64), wind.astype(np.int64)


def cut_sides(mesh: SurfaceMesh, cuts: Sequence[Cut], order: int = 1) -> CutSides:
    """Integer windings of the element nodes on the right side of each cut.

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Validated against ``mesh`` (:meth:`Cut.validate`).
    order : {1, 2}
        Element order (P2 adds the edge nodes of cut edges).

    Returns
    -------
    CutSides
        Phase-independent; pass it to :func:`corner_phases` for any phase vector.

    Examples
    --------
    >>> from solver.mesh import SurfaceMesh
    >>> from solver.shapes import flat_torus_r4
    >>> mesh = SurfaceMesh(*flat_torus_r4(nu=4, nv=4))
    >>> sides = cut_sides(mesh, [Cut(tuple(range(0, 16, 4)), closed=True)])
    >>> int(cut_faces(sides).sum()), int(sides.winding.sum())  # 8 faces right of it, 12 corners
    (8, 12)
    """
    if order not in (1, 2):
        raise ValueError(f"element order must be 1 or 2, got {order!r}")
    cl = list(validate_cuts(mesh, cuts))
    topo = _MeshTopology(mesh)
    parts = [_cut_windings(topo, c, k, order) for k, c in enumerate(cl)]
    ids = [np.full(p[0].size, k, dtype=np.int64) for k, p in enumerate(parts)]

    def cat(arrays: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64)

    return CutSides(
        n_cuts=len(cl),
        order=order,
        n_elements=int(mesh.n_faces),
        cut=cat(ids),
        element=cat([p[0] for p in parts]),
        local=cat([p[1] for p in parts]),
        winding=cat([p[2] for p in parts]),
    )


def _check_phases(sides: CutSides, phases: Any) -> np.ndarray:
    b = np.asarray(phases, dtype=np.float64).reshape(-1)
    if b.size != sides.n_cuts:
        raise ValueError(
            f"got {b.size} phases for {sides.n_cuts} cuts; pass one phase (radians) per cut"
        )
    if not np.all(np.isfinite(b)):
        raise ValueError(f"phases must be finite, got {b.tolist()}")
    return b


def corner_phases(sides: CutSides, phases: Any) -> np.ndarray:
    """Unit corner phases ``exp(i sum_k beta_k w_k)`` of every element node.

    Parameters
    ----------
    sides : CutSides
    phases : (n_cuts,) float
        Phase jump ``beta_k`` (radians) across each cut.

    Returns
    -------
    (m, q) complex128
        1 away from the cuts. Where the total angle is a multiple of pi the value is exactly real
        (±1), so phases in {0, pi} give real bundle matrices.
    """
    b = _check_phases(sides, phases)
    m, q = sides.n_elements, sides.nodes_per_element
    theta = np.bincount(
        sides.element * q + sides.local, weights=b[sides.cut] * sides.winding, minlength=m * q
    )
    return unit_phase(theta).reshape(m, q)


def corner_windings(sides: CutSides, elements: Any = None) -> np.ndarray:
    """Dense integer windings (len(elements), q, n_cuts); all faces when ``elements`` is None.

    For :meth:`solver.fem.SplitMatrix.fourier`, pass ``elements = np.flatnonzero(cut_faces(sides))``.
    """
    m, q, k = sides.n_elements, sides.nodes_per_element, sides.n_cuts
    ids = np.arange(m) if elements is None else np.asarray(elements, dtype=np.int64).ravel()
    if ids.size and (ids.min() < 0 or ids.max() >= m):
        bad = int(ids[(ids < 0) | (ids >= m)][0])
        raise ValueError(f"element {bad} is out of range: there are {m} faces")
    row_of = np.full(m, -1, dtype=np.int64)
    row_of[ids] = np.arange(ids.size)
    out = np.zeros((ids.size, q, k), dtype=np.int64)
    r = row_of[sides.element]
    sel = r >= 0
    np.add.at(out, (r[sel], sides.local[sel], sides.cut[sel]), sides.winding[sel])
    return out


def cut_faces(sides: CutSides) -> np.ndarray:
    """(m,) bool: faces with a node of nonzero winding, i.e. whose phases can differ from 1."""
    mask = np.zeros(sides.n_elements, dtype=bool)
    mask[sides.element] = True
    return mask
