"""Candidate loops of a homology basis: shortest-path-tree loops and tree-cotree loops."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import minimum_spanning_tree

from ..cuts import Cut
from ..mesh import SurfaceMesh
from .classes import HomologyCoordinates
from .forests import Forest, edge_length_graph, shortest_forest, tree_edge_ids
from .z2 import words_to_int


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


class LoopPool:
    """Candidate loops (fundamental cycles of shortest-path trees) with their Z_2 classes."""

    def __init__(
        self, mesh: SurfaceMesh, coords: HomologyCoordinates, graph_mask: np.ndarray
    ) -> None:
        self.mesh, self.coords = mesh, coords
        self.graph = edge_length_graph(mesh, graph_mask)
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
        dist, pred, _ = shortest_forest(self.graph, roots)
        r = len(self.preds)
        self.preds.append(pred)
        self.roots.update(int(x) for x in roots)
        forest = Forest(pred)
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
        # only the shortest candidate of each distinct class can be chosen (first occurrences:
        # a stable sort; one word of classes, up to 64 loops, sorts as plain integers, far
        # faster than rows)
        ordered = cls[order]
        if ordered.shape[1] == 1:
            _, first = np.unique(ordered[:, 0], return_index=True)
        else:
            _, first = np.unique(ordered, axis=0, return_index=True)
        basis: dict[int, int] = {}
        chosen: list[tuple[float, int, int, int, int]] = []
        for i in order[np.sort(first)]:
            x = words_to_int(cls[i])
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
        f = Forest(self.preds[rnd])
        left = f.path_up(u, top)[::-1]
        right = f.path_up(v, top)[:-1]
        return Cut(tuple(np.concatenate([left, right]).tolist()), closed=True)


def shortest_loops(
    mesh: SurfaceMesh,
    coords: HomologyCoordinates,
    comps: np.ndarray,
    graph_mask: np.ndarray,
    n_roots: int,
    seed: int,
    refine: int = 2,
) -> dict[int, list[Cut]]:
    """Greedy shortest 2g_c independent loops for each component in ``comps``."""
    target = int(np.isin(coords.loop_bit_component, comps).sum())
    pool = LoopPool(mesh, coords, graph_mask)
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


def tree_cotree_loops(
    mesh: SurfaceMesh, comps: np.ndarray, seed: int
) -> tuple[dict[int, list[Cut]], np.ndarray]:
    """Erickson-Whittlesey loops: one loop in a shortest-path tree T per leftover edge."""
    n, nf, ne = mesh.n_vertices, mesh.n_faces, mesh.n_edges
    ef = mesh.edge_faces
    interior = ef[:, 1] >= 0
    all_comps = np.arange(mesh.n_components)
    mask = interior
    graph = edge_length_graph(mesh, mask)
    roots = _seeded_roots(mesh, all_comps, np.diff(graph.indptr) > 0, seed)
    dist = np.full(n, np.inf)
    if np.all(roots >= 0):
        dist, pred, _ = shortest_forest(graph, roots)
    if not np.all(np.isfinite(dist)):
        mask = np.ones(ne, dtype=bool)
        graph = edge_length_graph(mesh, mask)
        roots = _seeded_roots(mesh, all_comps, np.ones(n, dtype=bool), seed)
        dist, pred, _ = shortest_forest(graph, roots)
    forest = Forest(pred)
    _, tree_e = tree_edge_ids(mesh, pred)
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
