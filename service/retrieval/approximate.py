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

The graph is saved next to the data (``graph_dir``: by default a folder beside an SQLite file)
after every build and on close, keyed by (collection, kind, config hash): the library's graph
file, the label map (mesh id of every label, the live labels) as a binary file, and a JSON stamp
with the ``seq`` / ``generation`` it reflects and the checksums of both. A new process loads it
and applies only the rows written after; a file that is stale (a newer stamp than the database, another library or dimension),
corrupt (its checksum differs) or disagrees with the database on a sample of vectors is rebuilt,
never trusted.

Two graph libraries are supported: ``hnswlib`` (the default, chosen by ``bench/nn_scale.py``)
and ``faiss`` (``IndexHNSWFlat``). Collections smaller than ``exact_below`` are searched exactly.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from service.retrieval.matrix import Matrix
from service.retrieval.neighbors import Neighbor, NeighborIndex, nearest
from service.retrieval.snapshot import (
    file_checksum,
    read_arrays,
    temporary,
    text_array,
    texts_of,
    write_arrays,
)

#: Graph libraries this module can drive.
LIBRARIES = ("hnswlib", "faiss")
#: Version of the saved-graph layout (graph file, binary label map, JSON stamp). Layout 1 (the
#: label map inside the stamp, no ``format`` key) is still read; any other is rebuilt.
GRAPH_FORMAT = 2


@dataclass
class HnswParams:
    """HNSW parameters: graph degree ``m``, build and search beam widths, extra candidates.

    The defaults are chosen by ``bench/nn_scale.py`` on real descriptors: at 10^6 vectors a
    graph of degree 16 built with beam 100 stalls at recall@10 0.98 whatever the search beam,
    degree 32 with beam 200 reaches 0.994 at ``ef_search`` 100 and 0.996 at 150, at about
    1.5 ms per query.
    """

    m: int = 32
    ef_construction: int = 200
    ef_search: int = 128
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

            faiss.omp_set_num_threads(1)
            self._hnsw = faiss.IndexHNSWFlat(dim, params.m)
            self._hnsw.hnsw.efConstruction = params.ef_construction
            self._g = faiss.IndexIDMap2(self._hnsw)

    def save(self, path: Path) -> None:
        """Write the graph to ``path``."""
        if self.library == "hnswlib":
            self._g.save_index(str(path))
        else:
            import faiss

            faiss.write_index(self._g, str(path))

    @classmethod
    def load(cls, library: str, dim: int, params: HnswParams, path: Path, count: int) -> _Graph:
        """The graph saved at ``path`` (``count`` labels, none retired since the save)."""
        g = cls.__new__(cls)
        g.library, g.dim, g.params, g.count = library, dim, params, count
        if library == "hnswlib":
            import hnswlib

            g._g = hnswlib.Index(space="l2", dim=dim)
            g._g.load_index(str(path), max_elements=count + 1024)
            g._g.set_num_threads(1)
            if g._g.get_current_count() != count:
                raise ValueError(f"graph holds {g._g.get_current_count()} labels, not {count}")
        else:
            import faiss

            faiss.omp_set_num_threads(1)
            g._g = faiss.read_index(str(path))
            g._hnsw = faiss.downcast_index(g._g.index)  # type: ignore[assignment]
            if g._g.ntotal != count or g._g.d != dim:
                raise ValueError(f"graph holds {g._g.ntotal} vectors of dim {g._g.d}")
        return g

    def vectors(self, labels: np.ndarray) -> np.ndarray:
        """The stored vectors of ``labels`` (n, dim)."""
        if self.library == "hnswlib":
            return np.asarray(self._g.get_items(labels.astype(np.uint64)), np.float32)
        return np.stack([self._g.reconstruct(int(lab)) for lab in labels.tolist()])

    def add(self, vectors: np.ndarray, labels: np.ndarray) -> None:
        """Insert ``vectors`` (n, dim) under ``labels`` (n,)."""
        if len(labels) == 0:
            return
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if self.library == "hnswlib":
            need = self.count + len(labels)
            if need > self._g.get_max_elements():
                self._g.resize_index(max(need, 2 * self._g.get_max_elements()))
            # a build (many rows at once) uses every core; incremental adds stay on one
            threads = (os.cpu_count() or 1) if len(labels) >= 10_000 else 1
            self._g.add_items(vectors, labels.astype(np.uint64), num_threads=threads)
        else:
            import faiss

            faiss.omp_set_num_threads((os.cpu_count() or 1) if len(labels) >= 10_000 else 1)
            try:
                self._g.add_with_ids(vectors, labels.astype(np.int64))
            finally:
                faiss.omp_set_num_threads(1)  # queries: one thread each
        self.count += len(labels)

    def retire(self, labels: np.ndarray) -> None:
        """Stop answering ``labels`` where the library can (the caller filters them anyway)."""
        if self.library == "hnswlib":
            for label in labels.tolist():
                try:
                    self._g.mark_deleted(int(label))
                except RuntimeError:  # already retired (kept so in a saved graph)
                    pass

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
    matrix: Matrix | None
    #: mesh id -> its live label; label -> mesh id for every label ever given (live or retired).
    label_of: dict[str, int] = field(default_factory=dict)
    id_of: list[str] = field(default_factory=list)
    retired: int = 0
    #: Collection counters the graph reflects: every row with ``seq`` above is yet to be added.
    seq: int = -1
    generation: int = -1
    #: Labels added or retired since the graph was last saved.
    unsaved: int = 0
    #: Calibration digest of the vectors in the graph (:attr:`Matrix.metric`).
    metric: str = ""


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
    graph_dir : path, optional
        Folder the graphs are saved in and loaded from (none: kept in memory only).
    snapshot_dir : path, optional
        Folder of the matrix snapshots the exact re-rank's vectors start from
        (:class:`NeighborIndex`).
    """

    def __init__(
        self,
        engine: Engine,
        config_hash: str,
        library: str = "hnswlib",
        params: HnswParams | None = None,
        exact_below: int = 5000,
        graph_dir: str | Path | None = None,
        snapshot_dir: str | Path | None = None,
    ) -> None:
        super().__init__(engine, config_hash, snapshot_dir=snapshot_dir)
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
        self.graph_dir = Path(graph_dir) if graph_dir is not None else None
        #: Counters for tests: graphs built from scratch, loaded from disk, incremental updates.
        self.graph_builds = 0
        self.graph_loads = 0
        self.graph_updates = 0
        #: Why the last saved graph found was not used (None: used, or none found).
        self.graph_rejected: str | None = None

    def close(self) -> None:
        """Save the graphs changed since their last save, then give back the connection."""
        with self._graph_lock:
            for key, synced in self._graphs.items():
                if synced.unsaved:
                    self._save(key, synced)
        super().close()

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
            return nearest(m, q, k, exclude)[0]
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
    def _build(self, key: tuple[str, str], m: Matrix) -> _Synced:
        graph = _Graph(self.library, int(m.dim or 0), self.params, capacity=len(m) + 1024)
        graph.add(m.data, np.arange(len(m), dtype=np.int64))
        self.graph_builds += 1
        synced = _Synced(
            graph,
            m,
            {i: n for n, i in enumerate(m.ids)},
            list(m.ids),
            seq=m.seq,
            generation=m.generation,
            metric=m.metric,
        )
        self._save(key, synced)
        return synced

    def _sync(self, key: tuple[str, str], m: Matrix) -> _Synced:
        synced = self._graphs.get(key)
        if synced is None:
            synced = self._load(key, m)
        if synced is None or synced.graph.dim != m.dim or synced.metric != m.metric:
            # a new calibration rescales every vector: the graph is built again
            synced = self._graphs[key] = self._build(key, m)
            return synced
        self._graphs[key] = synced
        if synced.matrix is m:
            return synced
        # rows written after the graph's counters: new meshes, or recomputed (a fresh label)
        fresh = np.flatnonzero(m.row_seq > synced.seq)
        gone = [m.ids[r] for r in fresh.tolist() if m.ids[r] in synced.label_of]
        if m.generation != synced.generation:  # meshes deleted since
            gone += [i for i in synced.label_of if i not in m.row_of]
        retire = np.array([synced.label_of.pop(i) for i in gone], dtype=np.int64)
        synced.graph.retire(retire)
        synced.retired += len(retire)
        if synced.retired > 0.2 * max(synced.graph.count, 1):
            synced = self._graphs[key] = self._build(key, m)
            return synced
        labels = np.arange(len(synced.id_of), len(synced.id_of) + len(fresh), dtype=np.int64)
        for r, lab in zip(fresh.tolist(), labels.tolist(), strict=True):
            synced.label_of[m.ids[r]] = lab
            synced.id_of.append(m.ids[r])
        synced.graph.add(m.data[fresh], labels)
        synced.matrix, synced.seq, synced.generation = m, m.seq, m.generation
        synced.unsaved += len(fresh) + len(retire)
        self.graph_updates += 1
        return synced

    # -- the saved graph -----------------------------------------------------------------------
    def _paths(self, key: tuple[str, str]) -> tuple[Path, Path]:
        assert self.graph_dir is not None
        name = hashlib.sha256(
            "\0".join((*key, self.config_hash, self.library)).encode()
        ).hexdigest()[:24]
        return self.graph_dir / f"{name}.graph", self.graph_dir / f"{name}.json"

    def _labels_path(self, key: tuple[str, str]) -> Path:
        return self._paths(key)[0].with_suffix(".labels")

    def _stamp(self, key: tuple[str, str], dim: int, metric: str = "") -> dict[str, Any]:
        return {
            "collection": key[0],
            "kind": key[1],
            "config_hash": self.config_hash,
            "library": self.library,
            "dim": dim,
            "metric": metric,
            # the graph's own parameters; ef_search and overfetch are chosen per query
            "params": {"m": self.params.m, "ef_construction": self.params.ef_construction},
        }

    def _save(self, key: tuple[str, str], synced: _Synced) -> None:
        """Write graph, label map and stamp (each file replaced whole, the stamp last; its
        checksums tie the three together)."""
        if self.graph_dir is None:
            return
        ids = text_array(synced.id_of)
        if ids is None:  # a mesh id holding a NUL: the next cold start rebuilds
            return
        live = np.array(sorted(synced.label_of.values()), dtype=np.int64)
        graph_path, meta_path = self._paths(key)
        labels_path = self._labels_path(key)
        try:
            self.graph_dir.mkdir(parents=True, exist_ok=True)
            tmp, labels_tmp, meta_tmp = (temporary(p) for p in (graph_path, labels_path, meta_path))
            synced.graph.save(tmp)
            meta = self._stamp(key, synced.graph.dim, synced.metric) | {
                "format": GRAPH_FORMAT,
                "seq": synced.seq,
                "generation": synced.generation,
                "count": synced.graph.count,
                "retired": synced.retired,
                "digest": file_checksum(tmp),
                "labels": write_arrays(labels_tmp, {"id_of": ids, "live": live}),
            }
            meta_tmp.write_text(json.dumps(meta))
            os.replace(tmp, graph_path)
            os.replace(labels_tmp, labels_path)
            os.replace(meta_tmp, meta_path)
        except OSError:  # a read-only or full disk: only the next cold start is slower
            return
        synced.unsaved = 0

    def _load(self, key: tuple[str, str], m: Matrix) -> _Synced | None:
        """The saved graph of ``key`` if it can be trusted for ``m``, else None (and why)."""
        if self.graph_dir is None:
            return None
        graph_path, meta_path = self._paths(key)
        if not meta_path.exists() or not graph_path.exists():
            return None
        try:
            meta = json.loads(meta_path.read_text())
            version = meta.get("format", 1)
            if version not in (1, GRAPH_FORMAT):
                raise ValueError(f"saved in layout {version!r}, this version reads 1 and 2")
            want = self._stamp(key, int(m.dim or 0), m.metric)
            if {k: meta.get(k, "" if k == "metric" else None) for k in want} != want:
                raise ValueError(
                    "saved for another configuration, library, dimension or calibration"
                )
            if meta["generation"] > m.generation or meta["seq"] > m.seq:
                raise ValueError("newer than the database (a replaced or restored database)")
            if file_checksum(graph_path) != meta["digest"]:
                raise ValueError("graph file does not match its checksum")
            if version == 1:  # the label map inside the stamp (rewritten as 2 at the next save)
                id_of = [str(i) for i in meta["id_of"]]
                live = np.asarray(meta["live"], dtype=np.int64)
            else:
                saved = read_arrays(self._labels_path(key), meta["labels"])
                id_of = texts_of(saved["id_of"], int(meta["count"]))
                live = saved["live"].astype(np.int64)
            graph = _Graph.load(
                self.library, int(m.dim or 0), self.params, graph_path, int(meta["count"])
            )
            if graph.count != len(id_of) or (live.size and int(live.max()) >= len(id_of)):
                raise ValueError("label map does not match the graph")
            retired = np.ones(len(id_of), dtype=bool)
            retired[live] = False
            graph.retire(np.flatnonzero(retired))
            live_labels = live.tolist()
            label_of = dict(zip([id_of[lab] for lab in live_labels], live_labels, strict=True))
            if meta["generation"] == m.generation and not m.row_of.keys() >= label_of.keys():
                raise ValueError("holds meshes the database does not have, and none was deleted")
            # a sample of vectors the database has not rewritten since must be the same
            rng = np.random.default_rng(len(id_of))
            sample = [
                lab
                for lab in rng.choice(live, size=min(64, live.size), replace=False).tolist()
                if id_of[lab] in m.row_of and m.row_seq[m.row_of[id_of[lab]]] <= meta["seq"]
            ]
            if sample:
                rows = np.array([m.row_of[id_of[lab]] for lab in sample])
                if not np.array_equal(graph.vectors(np.array(sample)), m.data[rows]):
                    raise ValueError("stored vectors differ from the database's")
        except Exception as exc:  # any doubt: rebuild
            self.graph_rejected = f"{type(exc).__name__}: {exc}"
            return None
        self.graph_loads += 1
        self.graph_rejected = None
        return _Synced(
            graph,
            None,
            label_of,
            id_of,
            retired=int(meta["retired"]),
            seq=int(meta["seq"]),
            generation=int(meta["generation"]),
            metric=m.metric,
        )
