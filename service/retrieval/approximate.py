"""Approximate nearest neighbours on the local machine: an HNSW graph over the cached matrix.

:class:`ApproximateIndex` is a :class:`~service.retrieval.neighbors.NeighborIndex` (same cache, same
freshness rules, same answers to ``vector_of`` / ``dim``) whose ``query`` asks an HNSW graph for
a few more candidates than wanted and re-ranks them with exact float64 distances from the cached
matrix. The graph follows the matrix incrementally:

- rows appended to the matrix (new descriptors, from any process) are added to the graph;
- a recomputed vector gets a fresh graph label and its old label is retired;
- after a delete (the matrix is rebuilt) the labels of the meshes that are gone are retired.

A retired label is never answered: candidates are mapped back to mesh ids through the live
labels only, so a deleted mesh cannot come back even where the graph library cannot delete
(faiss). When retired labels outnumber a fifth of the graph it is rebuilt.

Two graph libraries are supported: ``hnswlib`` (the default, chosen by ``bench/nn_scale.py``)
and ``faiss`` (``IndexHNSWFlat``). Collections smaller than ``exact_below`` are searched exactly.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import Engine

from service.retrieval.neighbors import Neighbor, NeighborIndex, _Matrix, _nearest

#: Graph libraries this module can drive.
LIBRARIES = ("hnswlib", "faiss")


@dataclass
class HnswParams:
    """HNSW parameters: graph degree ``m``, build and search beam widths, extra candidates."""

    m: int = 16
    ef_construction: int = 100
    ef_search: int = 64
    #: Candidates fetched beyond ``k`` before the exact re-rank.
    overfetch: int = 16


class _Graph:
    """One HNSW graph of float32 vectors with integer labels (hnswlib or faiss underneath)."""

    def __init__(self, library: str, dim: int, params: HnswParams, capacity: int) -> None:
        if library not in LIBRARIES:
            raise ValueError(f"unknown graph library {library!r}; use one of {LIBRARIES}")
        self.library, self.dim, self.params = library, dim, params
        self.count = 0
        if library == "hnswlib":
            import hnswlib

            self._g: Any = hnswlib.Index(space="l2", dim=dim)
            self._g.init_index(
                max_elements=max(capacity, 16),
                M=params.m,
                ef_construction=params.ef_construction,
                random_seed=7,
            )
            self._g.set_num_threads(1)
        else:
            import faiss

            self._hnsw = faiss.IndexHNSWFlat(dim, params.m)
            self._hnsw.hnsw.efConstruction = params.ef_construction
            self._g = faiss.IndexIDMap2(self._hnsw)

    def add(self, vectors: np.ndarray, labels: np.ndarray) -> None:
        """Insert ``vectors`` (n, dim) under ``labels`` (n,)."""
        if len(labels) == 0:
            return
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if self.library == "hnswlib":
            need = self.count + len(labels)
            if need > self._g.get_max_elements():
                self._g.resize_index(max(need, 2 * self._g.get_max_elements()))
            self._g.add_items(vectors, labels.astype(np.uint64), num_threads=1)
        else:
            self._g.add_with_ids(vectors, labels.astype(np.int64))
        self.count += len(labels)

    def retire(self, labels: np.ndarray) -> None:
        """Stop answering ``labels`` where the library can (the caller filters them anyway)."""
        if self.library == "hnswlib":
            for label in labels.tolist():
                self._g.mark_deleted(int(label))

    def search(self, q: np.ndarray, k: int) -> np.ndarray:
        """Labels of about the ``k`` nearest stored vectors to ``q`` (fewer if the graph is small)."""
        k = min(k, self.count)
        if k <= 0:
            return np.zeros(0, np.int64)
        q2 = np.ascontiguousarray(q.reshape(1, -1), dtype=np.float32)
        if self.library == "hnswlib":
            self._g.set_ef(max(self.params.ef_search, k))
            labels, _ = self._g.knn_query(q2, k=k, num_threads=1)
        else:
            self._hnsw.hnsw.efSearch = max(self.params.ef_search, k)
            _, labels = self._g.search(q2, k)
        out = np.asarray(labels, dtype=np.int64).ravel()
        return out[out >= 0]


@dataclass
class _Synced:
    """The graph of one (collection, kind) and the matrix it was last brought up to."""

    graph: _Graph
    matrix: _Matrix
    #: mesh id -> its live label; label -> mesh id for every label ever given (live or retired).
    label_of: dict[str, int] = field(default_factory=dict)
    id_of: list[str] = field(default_factory=list)
    retired: int = 0


class ApproximateIndex(NeighborIndex):
    """:class:`NeighborIndex` whose queries go through an HNSW graph and an exact re-rank.

    Parameters
    ----------
    engine, config_hash
        As for :class:`NeighborIndex`.
    library : {"hnswlib", "faiss"}
    params : HnswParams, optional
    exact_below : int
        Collections with fewer vectors are searched exactly (no graph is built for them).
    """

    def __init__(
        self,
        engine: Engine,
        config_hash: str,
        library: str = "hnswlib",
        params: HnswParams | None = None,
        exact_below: int = 5000,
    ) -> None:
        super().__init__(engine, config_hash)
        if library not in LIBRARIES:
            raise ValueError(f"unknown graph library {library!r}; use one of {LIBRARIES}")
        import importlib.util

        if importlib.util.find_spec(library) is None:  # say so at start, not at a query
            extra = "hnsw" if library == "hnswlib" else "faiss"
            raise RuntimeError(
                f"neighbour backend {library!r} needs the {library} package: "
                f"pip install 'phasedna[{extra}]'"
            )
        self.library = library
        self.params = params or HnswParams()
        self.exact_below = int(exact_below)
        self._graphs: dict[tuple[str, str], _Synced] = {}
        self._graph_lock = threading.Lock()
        #: Counters for tests: graphs built from scratch and incremental graph updates.
        self.graph_builds = 0
        self.graph_updates = 0

    def invalidate(self) -> None:
        """Drop every cached matrix and graph."""
        super().invalidate()
        with self._graph_lock:
            self._graphs.clear()

    def query(
        self, collection: str, kind: str, vector: np.ndarray, k: int, exclude: str | None = None
    ) -> list[Neighbor]:
        """Like :meth:`NeighborIndex.query`, through the graph once the collection is large."""
        m = self.matrix(collection, kind)
        if m.dim is None or len(m) < max(self.exact_below, 1):
            return super().query(collection, kind, vector, k, exclude)
        q = np.asarray(vector, dtype=np.float32).ravel()
        if q.size != m.dim:
            return super().query(collection, kind, vector, k, exclude)  # raises the same error
        n_valid = len(m) - (1 if exclude is not None and exclude in m.row_of else 0)
        k = min(int(k), n_valid)
        if k <= 0:
            return []
        with self._graph_lock:
            synced = self._sync((collection, kind), m)
            labels = synced.graph.search(q, k + 1 + self.params.overfetch)
            ids = [synced.id_of[int(lab)] for lab in labels.tolist()]
            live = [
                i
                for lab, i in zip(labels.tolist(), ids, strict=True)
                if synced.label_of.get(i) == lab and i != exclude and i in m.row_of
            ]
        if len(live) < k:  # the graph missed too much (a tiny or heavily retired graph)
            return _nearest(m, q, k, exclude)
        rows = np.fromiter((m.row_of[i] for i in live), dtype=np.int64, count=len(live))
        diff = m.data[rows].astype(np.float64) - q.astype(np.float64)
        d2 = np.einsum("ij,ij->i", diff, diff)
        order = np.lexsort((np.array(live, dtype=str), d2))[:k]
        return [
            Neighbor(
                m.ids[int(rows[j])],
                m.names[int(rows[j])],
                m.labels[int(rows[j])],
                float(np.sqrt(d2[j])),
            )
            for j in order
        ]

    # -- keeping the graph in step with the matrix ---------------------------------------------
    def _build(self, m: _Matrix) -> _Synced:
        graph = _Graph(self.library, int(m.dim or 0), self.params, capacity=len(m) + 1024)
        graph.add(m.data, np.arange(len(m), dtype=np.int64))
        self.graph_builds += 1
        return _Synced(graph, m, {i: n for n, i in enumerate(m.ids)}, list(m.ids))

    def _sync(self, key: tuple[str, str], m: _Matrix) -> _Synced:
        synced = self._graphs.get(key)
        if synced is None or synced.graph.dim != m.dim:
            synced = self._graphs[key] = self._build(m)
            return synced
        if synced.matrix is m:
            return synced
        prev = synced.matrix
        if m.generation == prev.generation and m.ids[: len(prev)] == prev.ids:
            # appended rows, and rows replaced in place (recomputed descriptors)
            n_old = len(prev)
            changed = np.flatnonzero(np.any(m.data[:n_old] != prev.data, axis=1))
            fresh = [*changed.tolist(), *range(n_old, len(m))]
            gone: list[str] = [m.ids[r] for r in changed.tolist()]
        else:  # rebuilt after a delete: compare by mesh id
            gone = [i for i in prev.ids if i not in m.row_of]
            fresh = []
            for r, mesh_id in enumerate(m.ids):
                old = prev.row_of.get(mesh_id)
                if old is None or not np.array_equal(prev.data[old], m.data[r]):
                    fresh.append(r)
                    if old is not None:
                        gone.append(mesh_id)
        retire = np.array(
            [synced.label_of.pop(i) for i in gone if i in synced.label_of], dtype=np.int64
        )
        synced.graph.retire(retire)
        synced.retired += len(retire)
        if synced.retired > 0.2 * max(synced.graph.count, 1):
            synced = self._graphs[key] = self._build(m)
            return synced
        rows = np.asarray(fresh, dtype=np.int64)
        labels = np.arange(len(synced.id_of), len(synced.id_of) + len(rows), dtype=np.int64)
        for r, lab in zip(rows.tolist(), labels.tolist(), strict=True):
            synced.label_of[m.ids[r]] = lab
            synced.id_of.append(m.ids[r])
        synced.graph.add(m.data[rows], labels)
        synced.matrix = m
        self.graph_updates += 1
        return synced
