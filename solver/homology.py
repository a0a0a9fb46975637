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

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, dijkstra, minimum_spanning_tree

from .cuts import Cut
from .mesh import SurfaceMesh

__all__ = [
    "HOMOLOGY_METHODS",
    "homology_basis",
    "homology_classes",
    "homology_rank",
    "z2_homology_classes",
    "z2_rank",
]

#: Accepted values of ``method`` in :func:`homology_basis`.
HOMOLOGY_METHODS = ("shortest", "tree-cotree")

_U1 = np.uint64(1)


# ---------------------------------------------------------------------------- bit helpers
def _n_words(n_bits: int) -> int:
    return max(1, (n_bits + 63) // 64)


def _unpack(words: np.ndarray, n_bits: int) -> np.ndarray:
    """(k, W) uint64 -> (k, n_bits) uint8 of 0/1, bit j of word w is column 64 w + j."""
    w = np.ascontiguousarray(words, dtype="<u8")
    bits = np.unpackbits(w.view(np.uint8).reshape(w.shape[0], -1), axis=1, bitorder="little")
    return bits[:, :n_bits].astype(np.uint8)


def _to_int(row: np.ndarray) -> int:
    return sum(int(x) << (64 * i) for i, x in enumerate(row))


def z2_rank(classes: np.ndarray) -> int:
    """Rank over Z_2 of a 0/1 matrix.

    Parameters
    ----------
    classes : ndarray, shape (k, r)
        Rows are Z_2 vectors (any integer dtype; only the parity of each entry is used).

    Returns
    -------
    int
        Dimension of the span of the rows.
    """
    a = np.asarray(classes, dtype=np.int64) & 1
    if a.ndim != 2:
        raise ValueError(f"classes must be a 2-D (k, r) array, got shape {a.shape}")
    basis: dict[int, int] = {}
    for row in np.packbits(a.astype(np.uint8), axis=1, bitorder="little"):
        x = int.from_bytes(row.tobytes(), "little")
        while x:
            h = x.bit_length() - 1
            if h not in basis:
                basis[h] = x
                break
            x ^= basis[h]
    return len(basis)


# ---------------------------------------------------------------------------- rooted forests
class _Forest:
    """Rooted forest given by a predecessor array, with binary-lifting tables.

    ``pred[x] < 0`` marks a root (or an unreached node, which is then a singleton tree).
    """

    def __init__(self, pred: np.ndarray) -> None:
        pred = np.asarray(pred, dtype=np.int64)
        idx = np.arange(pred.size, dtype=np.int64)
        parent = np.where(pred >= 0, pred, idx)
        depth = (pred >= 0).astype(np.int64)
        up = [parent]
        while True:
            anc = up[-1]
            nxt = anc[anc]
            if np.array_equal(nxt, anc):
                break
            depth = depth + depth[anc]
            up.append(nxt)
        self.parent = parent
        self.depth = depth
        self.up = up

    def xor_to_root(self, values: np.ndarray) -> np.ndarray:
        """XOR of ``values[y]`` over the nodes y on the path from x up to (excluding) its root.

        ``values`` has shape (N, W); roots must carry zeros.
        """
        acc = values.copy()
        for anc in self.up:
            acc ^= acc[anc]
        return acc

    def ancestor(self, x: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The k-th ancestor of each x (k <= depth[x])."""
        x = np.asarray(x, dtype=np.int64).copy()
        k = np.asarray(k, dtype=np.int64)
        for j, anc in enumerate(self.up):
            bit = ((k >> j) & 1).astype(bool)
            x = np.where(bit, anc[x], x)
        return x

    def lca(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Lowest common ancestor of each pair (a[i], b[i]) in the same tree."""
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        da, db = self.depth[a], self.depth[b]
        a = self.ancestor(a, np.maximum(da - db, 0))
        b = self.ancestor(b, np.maximum(db - da, 0))
        for anc in reversed(self.up):
            ua, ub = anc[a], anc[b]
            move = ua != ub
            a = np.where(move, ua, a)
            b = np.where(move, ub, b)
        return np.where(a == b, a, self.parent[a])

    def path_up(self, x: int, top: int) -> np.ndarray:
        """Nodes from x up to its ancestor ``top`` (both included)."""
        k = int(self.depth[x] - self.depth[top])
        steps = np.arange(k + 1, dtype=np.int64)
        return self.ancestor(np.full(k + 1, x, dtype=np.int64), steps)


# ---------------------------------------------------------------------------- graphs
def _graph(mesh: SurfaceMesh, mask: np.ndarray) -> sp.csr_matrix:
    """Symmetric vertex graph on the edges in ``mask`` weighted by edge length."""
    e = mesh.edges[mask]
    w = mesh.edge_lengths[mask]
    n = mesh.n_vertices
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n, n))


def _tree_edge_ids(mesh: SurfaceMesh, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes x with a parent, and the edge index of (pred[x], x)."""
    x = np.flatnonzero(pred >= 0)
    return x, mesh.edge_index(np.column_stack([pred[x], x]))


def _shortest_forest(
    graph: sp.csr_matrix, sources: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multi-source Dijkstra: distance, predecessor and nearest source of every vertex."""
    sources = np.asarray(sources, dtype=np.int64)
    if sources.size == 1:  # the single-source variant is faster
        s = int(sources[0])
        dist, pred = dijkstra(graph, directed=True, indices=s, return_predecessors=True)
        src = np.where(np.isfinite(dist), s, -9999)
        return dist, pred.astype(np.int64), src.astype(np.int64)
    dist, pred, src = dijkstra(
        graph, directed=True, indices=sources, min_only=True, return_predecessors=True
    )
    return dist, pred.astype(np.int64), src.astype(np.int64)


# ---------------------------------------------------------------------------- Z_2 coordinates
class _Coordinates:
    """Z_2 homology coordinates of edge chains in H_1(M, dM) (see the module docstring).

    Attributes: ``n_loop_bits`` (= 2g), ``n_bits`` (= rank), ``edge_words`` (E, W) uint64 with the
    dual-cycle bits of every edge, ``loop_bit_component`` (2g,), ``eps_bit`` (n_boundaries,) bit
    index of each boundary loop or -1 for the first loop of a component.
    """

    def __init__(self, mesh: SurfaceMesh) -> None:
        n, nf, ne = mesh.n_vertices, mesh.n_faces, mesh.n_edges
        edges, ef = mesh.edges, mesh.edge_faces
        interior = ef[:, 1] >= 0
        # vertex tree containing every boundary loop except its closing edge
        weight = np.full(ne, 2.0)
        loops = mesh.boundary_loops
        if loops:
            a = np.concatenate([lp[:-1] for lp in loops])
            b = np.concatenate([lp[1:] for lp in loops])
            weight[mesh.edge_index(np.column_stack([a, b]))] = 1.0
        mst = minimum_spanning_tree(
            sp.csr_matrix((weight, (edges[:, 0], edges[:, 1])), shape=(n, n))
        ).tocoo()
        in_tree = np.zeros(ne, dtype=bool)
        in_tree[mesh.edge_index(np.column_stack([mst.row, mst.col]))] = True
        # face tree (faces only) on interior edges not in the vertex tree, rooted at a super node
        dual = np.flatnonzero(interior & ~in_tree)
        fa, fb = ef[dual, 0], ef[dual, 1]
        _, first_face = np.unique(mesh.face_component, return_index=True)
        rows = np.concatenate([fa, fb, np.full(first_face.size, nf), first_face])
        cols = np.concatenate([fb, fa, first_face, np.full(first_face.size, nf)])
        g = sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(nf + 1, nf + 1))
        _, fpred = breadth_first_order(g, nf, directed=True, return_predecessors=True)
        fpred = fpred.astype(np.int64)
        fpred[nf] = -1
        if np.any(fpred[:nf] < 0):  # pragma: no cover - guaranteed by the topology
            raise RuntimeError("internal error: the face tree does not reach every face")
        child = np.flatnonzero((fpred >= 0) & (fpred < nf))
        # edge of each face-tree link: look the face pair up among the dual edges
        dual_key = np.minimum(fa, fb) * nf + np.maximum(fa, fb)
        order = np.argsort(dual_key)
        key = np.minimum(child, fpred[child]) * nf + np.maximum(child, fpred[child])
        link_edge = dual[order[np.searchsorted(dual_key[order], key)]]
        in_cotree = np.zeros(ne, dtype=bool)
        in_cotree[link_edge] = True
        leftover = np.flatnonzero(interior & ~in_tree & ~in_cotree)
        leftover = leftover[np.lexsort((leftover, mesh.face_component[ef[leftover, 0]]))]
        g2 = int(2 * mesh.genus)
        if leftover.size != g2:  # pragma: no cover - guaranteed by the topology
            raise RuntimeError(
                f"internal error: {leftover.size} leftover edges for total genus {mesh.genus}"
            )
        # boundary loops after the first of each component carry one bit each
        loop_comp = mesh.boundary_loop_component
        first_loop = np.zeros(loop_comp.size, dtype=bool)
        first_loop[np.unique(loop_comp, return_index=True)[1]] = True
        eps_bit = np.full(loop_comp.size, -1, dtype=np.int64)
        extra = np.flatnonzero(~first_loop)
        eps_bit[extra] = g2 + np.arange(extra.size)
        self.n_loop_bits = g2
        self.n_bits = g2 + int(extra.size)
        self.n_words = _n_words(self.n_bits)
        self.eps_bit = eps_bit
        self.loop_bit_component = mesh.face_component[ef[leftover, 0]]
        self.loop_comp = loop_comp
        # dual cycle k: leftover edge k plus the face-tree path between its two faces; mark the
        # face-tree links on that path by XOR-ing both root paths (common parts cancel)
        words = np.zeros((ne, self.n_words), dtype=np.uint64)
        if g2:
            forest = _Forest(fpred)
            marks = np.zeros((nf + 1, self.n_words), dtype=np.uint64)
            nodes, bits = [], []
            for k, lft in enumerate(leftover):
                for face in ef[lft]:
                    p = forest.path_up(int(face), nf)
                    nodes.append(p)
                    bits.append(np.full(p.size, k, dtype=np.int64))
            nd, bt = np.concatenate(nodes), np.concatenate(bits)
            for w in range(self.n_words):
                sel = (bt // 64) == w
                np.bitwise_xor.at(marks[:, w], nd[sel], _U1 << (bt[sel] % 64).astype(np.uint64))
            words[link_edge] = marks[child]
            kk = np.arange(g2)
            words[leftover, kk // 64] ^= _U1 << (kk % 64).astype(np.uint64)
        self.edge_words = words
        self.leftover = leftover
        self._edge_faces = ef
        self._face_tree = (fpred, child, link_edge)
        self._signed: np.ndarray | None = None

    def signed_edges(self) -> np.ndarray:
        """(E, 2g) int64: signed crossings of each edge, directed i -> j (i < j), with each dual
        cycle; +1 when the dual cycle crosses from the left face of i -> j to the right face."""
        if self._signed is None:
            ef, (fpred, child, link_edge) = self._edge_faces, self._face_tree
            nf = fpred.size - 1
            g2 = self.n_loop_bits
            out = np.zeros((ef.shape[0], g2), dtype=np.int64)
            if g2:
                # dual cycle k crosses leftover edge k from its left face f1 to its right face f2,
                # then returns through the face tree: up from f2, down to f1
                forest = _Forest(fpred)
                marks = np.zeros((nf + 1, g2), dtype=np.int64)
                for k, lft in enumerate(self.leftover):
                    np.add.at(marks[:, k], forest.path_up(int(ef[lft, 1]), nf), 1)
                    np.add.at(marks[:, k], forest.path_up(int(ef[lft, 0]), nf), -1)
                # a link traversed child -> parent crosses its edge left-to-right iff the child
                # is the edge's left face
                side = np.where(ef[link_edge, 0] == child, 1, -1)
                out[link_edge] = marks[child] * side[:, None]
                out[self.leftover, np.arange(g2)] += 1
            self._signed = out
        return self._signed

    def cut_integers(self, mesh: SurfaceMesh, cut: Cut) -> np.ndarray:
        """(rank,) int64 signed intersection numbers of a cut (see :func:`homology_classes`)."""
        ea = cut.edge_array
        e = mesh.edge_index(ea)
        if np.any(e < 0):
            cut.validate(mesh)
        direction = np.where(ea[:, 0] < ea[:, 1], 1, -1)
        out = np.zeros(self.n_bits, dtype=np.int64)
        out[: self.n_loop_bits] = direction @ self.signed_edges()[e]
        if not cut.closed:
            label = mesh.boundary_loop_of_vertex
            for end, sign in ((cut.vertices[0], -1), (cut.vertices[-1], 1)):
                lp = int(label[end])
                if lp >= 0 and self.eps_bit[lp] >= 0:
                    out[self.eps_bit[lp]] += sign
        return out

    def chain_words(self, edge_ids: np.ndarray) -> np.ndarray:
        """Class words (W,) of the Z_2 chain with the given edges (an edge twice cancels)."""
        return np.bitwise_xor.reduce(self.edge_words[edge_ids], axis=0)

    def cut_words(self, mesh: SurfaceMesh, cut: Cut) -> np.ndarray:
        e = mesh.edge_index(cut.edge_array)
        if np.any(e < 0):
            cut.validate(mesh)  # raises with a precise message
        words = self.chain_words(e).copy()
        if not cut.closed:
            label = mesh.boundary_loop_of_vertex
            for end in (cut.vertices[0], cut.vertices[-1]):
                lp = int(label[end])
                if lp >= 0 and self.eps_bit[lp] >= 0:
                    k = int(self.eps_bit[lp])
                    words[k // 64] ^= _U1 << np.uint64(k % 64)
        return words


def homology_rank(mesh: SurfaceMesh) -> int:
    """Rank of H_1(M, dM): sum over components of ``2 g + max(b - 1, 0)``.

    >>> from solver.mesh import SurfaceMesh
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    >>> homology_rank(SurfaceMesh(v, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    0
    """
    g = mesh.component_genus
    b = mesh.component_n_boundaries
    return int((2 * g + np.maximum(b - 1, 0)).sum())


def homology_classes(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> np.ndarray:
    """Integer homology classes of oriented cuts in H_1(M, dM; Z).

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Closed loops or arcs with both ends on the boundary, oriented by their vertex order.

    Returns
    -------
    ndarray, shape (len(cuts), homology_rank(mesh)), int64
        Row i holds the signed intersection numbers of cut i with the same basis of H_1(M; Z) as
        :func:`z2_homology_classes` (which is this matrix mod 2): first the 2g dual cycles, then
        the boundary loops after the first of each component (+1 for an arc ending on the loop,
        -1 for one starting there). Reversing a cut negates its row; homologous cuts have equal
        rows; ``rank`` cuts form a basis over the integers iff the determinant is +-1.
    """
    coords = _Coordinates(mesh)
    if len(cuts) == 0:
        return np.zeros((0, coords.n_bits), dtype=np.int64)
    return np.stack([coords.cut_integers(mesh, c) for c in cuts])


def z2_homology_classes(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> np.ndarray:
    """Z_2 homology classes of cuts in H_1(M, dM).

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Closed loops (absolute cycles) or arcs with both ends on the boundary.

    Returns
    -------
    ndarray, shape (len(cuts), homology_rank(mesh)), uint8
        Row i holds the Z_2 intersection numbers of cut i with a fixed basis of H_1(M; Z_2):
        first 2g dual cycles, then one boundary loop per component except its first loop. Two
        cuts are homologous (mod 2, relative to the boundary) iff their rows are equal, and a set
        of cuts is a basis of H_1(M, dM; Z_2) iff the matrix is square with full Z_2 rank.
    """
    coords = _Coordinates(mesh)
    if len(cuts) == 0:
        return np.zeros((0, coords.n_bits), dtype=np.uint8)
    words = np.stack([coords.cut_words(mesh, c) for c in cuts])
    return _unpack(words, coords.n_bits)


# ---------------------------------------------------------------------------- loops
def _seeded_roots(
    mesh: SurfaceMesh, comps: np.ndarray, eligible: np.ndarray, seed: int
) -> np.ndarray:
    """One seeded random eligible vertex per component in ``comps`` (-1 when none)."""
    rng = np.random.default_rng(seed)
    key = rng.random(mesh.n_vertices)
    vc = mesh.vertex_component
    cand = np.flatnonzero(eligible & np.isin(vc, comps))
    out = np.full(comps.size, -1, dtype=np.int64)
    if cand.size:
        order = cand[np.lexsort((-key[cand], vc[cand]))]
        uc, first = np.unique(vc[order], return_index=True)
        out[np.searchsorted(comps, uc)] = order[first]
    return out


class _LoopPool:
    """Candidate loops (fundamental cycles of shortest-path trees) with their Z_2 classes."""

    def __init__(self, mesh: SurfaceMesh, coords: _Coordinates, graph_mask: np.ndarray) -> None:
        self.mesh, self.coords = mesh, coords
        self.graph = _graph(mesh, graph_mask)
        self.in_graph = np.flatnonzero(graph_mask)
        n = mesh.n_vertices
        self.keys = mesh.edges[:, 0] * n + mesh.edges[:, 1]
        self.preds: list[np.ndarray] = []
        self.roots: set[int] = set()
        self._parts: list[tuple[np.ndarray, ...]] = []

    def add_round(self, roots: np.ndarray) -> np.ndarray:
        """Add the candidates of the shortest-path trees of ``roots`` (at most one per component);
        return the distances from the roots."""
        mesh, coords = self.mesh, self.coords
        n = mesh.n_vertices
        dist, pred, _ = _shortest_forest(self.graph, roots)
        r = len(self.preds)
        self.preds.append(pred)
        self.roots.update(int(x) for x in roots)
        forest = _Forest(pred)
        x = np.flatnonzero(pred >= 0)
        p = pred[x]
        eid = np.searchsorted(self.keys, np.minimum(p, x) * n + np.maximum(p, x))
        vals = np.zeros((n, coords.n_words), dtype=np.uint64)
        vals[x] = coords.edge_words[eid]
        h = forest.xor_to_root(vals)
        is_tree = np.zeros(mesh.n_edges, dtype=bool)
        is_tree[eid] = True
        e = self.in_graph[~is_tree[self.in_graph]]
        u, v = mesh.edges[e, 0], mesh.edges[e, 1]
        cls = h[u] ^ h[v] ^ coords.edge_words[e]
        keep = np.any(cls != 0, axis=1) & np.isfinite(dist[u])
        e, u, v, cls = e[keep], u[keep], v[keep], cls[keep]
        w = forest.lca(u, v)
        length = dist[u] + dist[v] + mesh.edge_lengths[e] - 2.0 * dist[w]
        self._parts.append((length, np.full(e.size, r, dtype=np.int64), u, v, w, e, cls))
        return dist

    def select(self, target: int) -> list[tuple[float, int, int, int, int]]:
        """Greedy: shortest candidates independent in Z_2 homology, up to ``target`` of them.

        Returns (length, round, u, v, top) per chosen loop, shortest first.
        """
        if not self._parts:
            return []
        length, rnd, cu, cv, cw, ce, cls = (
            np.concatenate(c) for c in zip(*self._parts, strict=True)
        )
        order = np.lexsort((ce, rnd, length))
        # only the shortest candidate of each distinct class can be chosen
        _, first = np.unique(cls[order], axis=0, return_index=True)
        basis: dict[int, int] = {}
        chosen: list[tuple[float, int, int, int, int]] = []
        for i in order[np.sort(first)]:
            x = _to_int(cls[i])
            while x:
                hb = x.bit_length() - 1
                if hb not in basis:
                    basis[hb] = x
                    chosen.append(
                        (float(length[i]), int(rnd[i]), int(cu[i]), int(cv[i]), int(cw[i]))
                    )
                    break
                x ^= basis[hb]
            if len(chosen) == target:
                break
        return chosen

    def cut(self, rnd: int, u: int, v: int, top: int) -> Cut:
        """The simple loop top -> ... -> u -> v -> ... -> top in the tree of round ``rnd``."""
        f = _Forest(self.preds[rnd])
        left = f.path_up(u, top)[::-1]
        right = f.path_up(v, top)[:-1]
        return Cut(tuple(np.concatenate([left, right]).tolist()), closed=True)


def _shortest_loops(
    mesh: SurfaceMesh,
    coords: _Coordinates,
    comps: np.ndarray,
    graph_mask: np.ndarray,
    n_roots: int,
    seed: int,
    refine: int = 2,
) -> dict[int, list[Cut]]:
    """Greedy shortest 2g_c independent loops for each component in ``comps``."""
    target = int(np.isin(coords.loop_bit_component, comps).sum())
    pool = _LoopPool(mesh, coords, graph_mask)
    n = mesh.n_vertices
    vc = mesh.vertex_component
    eligible = np.diff(pool.graph.indptr) > 0
    roots = _seeded_roots(mesh, comps, eligible, seed)
    roots = roots[roots >= 0]
    active = np.zeros(mesh.n_components, dtype=bool)
    active[vc[roots]] = True
    mindist = np.full(n, np.inf)
    for _ in range(min(n_roots, n)):
        if roots.size == 0:
            break
        mindist = np.minimum(mindist, pool.add_round(roots))
        # farthest-point sampling: next root per component is its vertex farthest from all roots
        score = np.where(np.isfinite(mindist) & active[vc], mindist, -1.0)
        best = np.full(mesh.n_components, -1.0)
        np.maximum.at(best, vc, score)
        cand = np.flatnonzero((score == best[vc]) & (score > 0))
        roots = cand[np.unique(vc[cand], return_index=True)[1]]
    chosen = pool.select(target)
    # refinement: re-root at the far side of every chosen loop, where a shorter loop of the same
    # class through a different point is most likely
    for _ in range(refine):
        far: dict[int, list[int]] = {}
        for _, _, u, _, _ in chosen:
            if u not in pool.roots:
                far.setdefault(int(vc[u]), []).append(u)
        if not far:
            break
        for j in range(max(len(x) for x in far.values())):
            pool.add_round(np.array([x[j] for x in far.values() if len(x) > j], dtype=np.int64))
        chosen = pool.select(target)
    result: dict[int, list[Cut]] = {}
    for _, rnd, u, v, top in chosen:
        result.setdefault(int(vc[u]), []).append(pool.cut(rnd, u, v, top))
    return result


def _tree_cotree_loops(
    mesh: SurfaceMesh, comps: np.ndarray, seed: int
) -> tuple[dict[int, list[Cut]], np.ndarray]:
    """Erickson-Whittlesey loops: one loop in a shortest-path tree T per leftover edge."""
    n, nf, ne = mesh.n_vertices, mesh.n_faces, mesh.n_edges
    ef = mesh.edge_faces
    interior = ef[:, 1] >= 0
    all_comps = np.arange(mesh.n_components)
    mask = interior
    graph = _graph(mesh, mask)
    roots = _seeded_roots(mesh, all_comps, np.diff(graph.indptr) > 0, seed)
    dist = np.full(n, np.inf)
    if np.all(roots >= 0):
        dist, pred, _ = _shortest_forest(graph, roots)
    if not np.all(np.isfinite(dist)):
        mask = np.ones(ne, dtype=bool)
        graph = _graph(mesh, mask)
        roots = _seeded_roots(mesh, all_comps, np.ones(n, dtype=bool), seed)
        dist, pred, _ = _shortest_forest(graph, roots)
    forest = _Forest(pred)
    _, tree_e = _tree_edge_ids(mesh, pred)
    in_tree = np.zeros(ne, dtype=bool)
    in_tree[tree_e] = True
    # dual graph: faces plus one node per boundary loop; boundary edges preferred in the cotree
    label = mesh.boundary_loop_of_vertex
    cand = np.flatnonzero(~in_tree)
    a = ef[cand, 0]
    b = np.where(interior[cand], ef[cand, 1], nf + label[mesh.edges[cand, 0]])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    nn = nf + mesh.n_boundaries
    key = lo * nn + hi
    ukey, first = np.unique(key, return_index=True)  # parallel face-to-loop links: keep one
    w = np.where(interior[cand[first]], 2.0, 1.0)
    mst = minimum_spanning_tree(sp.csr_matrix((w, (lo[first], hi[first])), shape=(nn, nn))).tocoo()
    tkey = np.minimum(mst.row, mst.col).astype(np.int64) * nn + np.maximum(mst.row, mst.col)
    in_cotree = np.zeros(ne, dtype=bool)
    in_cotree[cand[first[np.searchsorted(ukey, tkey)]]] = True
    leftover = np.flatnonzero(~in_tree & ~in_cotree)
    vc = mesh.vertex_component
    wanted = {int(c) for c in comps}
    result: dict[int, list[Cut]] = {}
    if leftover.size:
        u, v = mesh.edges[leftover, 0], mesh.edges[leftover, 1]
        top = forest.lca(u, v)
        for i in range(leftover.size):
            c = int(vc[u[i]])
            if c not in wanted:
                continue
            left = forest.path_up(int(u[i]), int(top[i]))[::-1]
            right = forest.path_up(int(v[i]), int(top[i]))[:-1]
            cut = Cut(tuple(np.concatenate([left, right]).tolist()), closed=True)
            result.setdefault(c, []).append(cut)
    return result, mask


# ---------------------------------------------------------------------------- arcs
def _arc_from_forest(pred: np.ndarray, end: int) -> Cut:
    """Arc from the source that reached ``end`` to ``end``, following predecessors."""
    f = _Forest(pred)
    path = f.ancestor(np.full(int(f.depth[end]) + 1, end), np.arange(int(f.depth[end]) + 1))
    return Cut(tuple(path[::-1].tolist()), closed=False)


def _loops_by_component(mesh: SurfaceMesh) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for i, c in enumerate(mesh.boundary_loop_component.tolist()):
        out.setdefault(int(c), []).append(i)
    return out


def _shortest_arcs(mesh: SurfaceMesh) -> list[Cut]:
    """Per component, b - 1 arcs forming a minimum spanning tree of its boundary loops."""
    by_comp = {c: lp for c, lp in _loops_by_component(mesh).items() if len(lp) >= 2}
    if not by_comp:
        return []
    loops = mesh.boundary_loops
    label = mesh.boundary_loop_of_vertex
    bverts = np.concatenate(loops)
    blabel = label[bverts]
    arcs: list[Cut] = []
    for mask in (mesh.edge_faces[:, 1] >= 0, np.ones(mesh.n_edges, dtype=bool)):
        graph = _graph(mesh, mask)
        pairs: dict[int, list[tuple[float, int, int, int, int]]] = {c: [] for c in by_comp}
        preds: list[np.ndarray] = []
        for r in range(max(len(lp) for lp in by_comp.values())):
            src_loops = [lp[r] for lp in by_comp.values() if len(lp) > r]
            sources = np.concatenate([loops[i] for i in src_loops])
            dist, pred, _ = _shortest_forest(graph, sources)
            preds.append(pred)
            d = dist[bverts]
            order = np.lexsort((bverts, d, blabel))
            ul, first = np.unique(blabel[order], return_index=True)
            best = order[first]
            for c, lp in by_comp.items():
                if len(lp) <= r:
                    continue
                for j in lp[r + 1 :]:
                    k = int(best[np.searchsorted(ul, j)])
                    if np.isfinite(d[k]):
                        pairs[c].append((float(d[k]), lp[r], j, int(bverts[k]), r))
        arcs = []
        complete = True
        for c, lp in by_comp.items():
            parent = {i: i for i in lp}

            def find(i: int, parent: dict[int, int] = parent) -> int:
                while parent[i] != i:
                    parent[i] = parent[parent[i]]
                    i = parent[i]
                return i

            n_arcs = 0
            for _, i, j, end, r in sorted(pairs[c]):
                ri, rj = find(i), find(j)
                if ri == rj:
                    continue
                parent[rj] = ri
                arcs.append(_arc_from_forest(preds[r], end))
                n_arcs += 1
            complete &= n_arcs == len(lp) - 1
        if complete:
            return arcs
    raise RuntimeError("internal error: boundary loops of a component are not connected")


def _star_arcs(mesh: SurfaceMesh) -> list[Cut]:
    """Per component, arcs from boundary loop 0 to each other loop, avoiding the others."""
    by_comp = {c: lp for c, lp in _loops_by_component(mesh).items() if len(lp) >= 2}
    if not by_comp:
        return []
    loops = mesh.boundary_loops
    label = mesh.boundary_loop_of_vertex
    local = np.full(mesh.n_boundaries, -1, dtype=np.int64)
    for lp in by_comp.values():
        local[lp] = np.arange(len(lp))
    interior = mesh.edge_faces[:, 1] >= 0
    edges = mesh.edges
    arcs: list[Cut] = []
    for r in range(1, max(len(lp) for lp in by_comp.values())):
        todo = [(lp[0], lp[r]) for lp in by_comp.values() if len(lp) > r]
        # vertices of loops other than 0 and r are blocked
        vloc = np.where(label >= 0, local[np.maximum(label, 0)], -1)
        blocked = (vloc > 0) & (vloc != r)
        ok = ~blocked[edges[:, 0]] & ~blocked[edges[:, 1]]
        for mask in (interior & ok, interior, np.ones(mesh.n_edges, dtype=bool)):
            graph = _graph(mesh, mask)
            sources = np.concatenate([loops[s] for s, _ in todo])
            dist, pred, _ = _shortest_forest(graph, sources)
            missing = []
            for s, t in todo:
                tv = loops[t]
                k = int(np.lexsort((tv, dist[tv]))[0])
                if np.isfinite(dist[tv[k]]):
                    arcs.append(_arc_from_forest(pred, int(tv[k])))
                else:
                    missing.append((s, t))
            todo = missing
            if not todo:
                break
        if todo:  # pragma: no cover - a component is connected
            raise RuntimeError("internal error: boundary loops of a component are not connected")
    return arcs


# ---------------------------------------------------------------------------- public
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
            coords = _Coordinates(mesh)
            found = _shortest_loops(mesh, coords, comps, mesh.edge_faces[:, 1] >= 0, n_roots, seed)
            short = np.array([c for c in comps if len(found.get(int(c), [])) != 2 * genus[c]])
            if short.size:
                more = _shortest_loops(
                    mesh, coords, short, np.ones(mesh.n_edges, dtype=bool), n_roots, seed
                )
                found.update({int(c): more.get(int(c), []) for c in short})
        else:
            found, _ = _tree_cotree_loops(mesh, comps, seed)
        for c in comps:
            got = found.get(int(c), [])
            if len(got) != 2 * genus[c]:  # pragma: no cover - guaranteed by the topology
                raise RuntimeError(
                    f"internal error: found {len(got)} loops for component {c} of genus {genus[c]}"
                )
            cuts.extend(got)
    cuts.extend(_shortest_arcs(mesh) if method == "shortest" else _star_arcs(mesh))
    lengths = [c.length(mesh) for c in cuts]
    order = sorted(range(len(cuts)), key=lambda i: (lengths[i], cuts[i].vertices))
    return [cuts[i] for i in order]
