"""Rooted spanning forests with binary lifting, and the edge-length graphs they grow on."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..mesh import SurfaceMesh


class Forest:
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
def edge_length_graph(mesh: SurfaceMesh, mask: np.ndarray) -> sp.csr_matrix:
    """Symmetric vertex graph on the edges in ``mask`` weighted by edge length."""
    e = mesh.edges[mask]
    w = mesh.edge_lengths[mask]
    n = mesh.n_vertices
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n, n))


def tree_edge_ids(mesh: SurfaceMesh, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes x with a parent, and the edge index of (pred[x], x)."""
    x = np.flatnonzero(pred >= 0)
    return x, mesh.edge_index(np.column_stack([pred[x], x]))


def shortest_forest(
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
