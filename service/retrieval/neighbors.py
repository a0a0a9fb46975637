"""Exact nearest-neighbour search over stored descriptor vectors (the default backend; an HNSW
graph with exact re-rank is :mod:`service.retrieval.approximate`, chosen by :func:`make_neighbor_index`).

One in-memory float32 matrix is kept per (collection, kind, config hash). Before every query the
cache reads the collection's change counters (one indexed row of ``collection_state``):

- ``generation`` changed (a mesh was deleted): the matrix is rebuilt from the database;
- only ``seq`` grew (descriptors written, by any process): just the rows written since are
  fetched (``descriptors.seq > cached seq``) and appended or replaced;
- neither changed: the cached matrix is used as is.

So a query always reflects every committed write, also those of other processes (workers).

Distances are Euclidean. A query costs one float32 matrix-vector product; the few candidates that
could be in the top ``k`` given a rigorous bound on float32 rounding are then re-ranked with exact
float64 distances, so the ranking equals brute force on the stored float32 vectors (ties broken
by mesh id).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from service.store.db import read_session
from service.store.models import CollectionState, DescriptorRow, Mesh

_U32 = float(np.finfo(np.float32).eps) / 2  # unit roundoff of float32


@dataclass(frozen=True)
class Neighbor:
    """One search hit: mesh id, name, label and Euclidean distance to the query."""

    id: str
    name: str
    label: str | None
    distance: float


@dataclass
class _Matrix:
    """Cached descriptor vectors of one (collection, kind, config hash)."""

    seq: int = -1
    generation: int = -1
    dim: int | None = None
    ids: list[str] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    labels: list[str | None] = field(default_factory=list)
    data: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    sq_norms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    row_of: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.ids)


def _decode(blob: bytes, dim: int) -> np.ndarray:
    v = np.frombuffer(blob, dtype="<f4")
    if v.size != dim:
        raise RuntimeError(f"stored descriptor has {v.size} values, its row says dim={dim}")
    return v


def _merged(m: _Matrix, rows: list[tuple[str, str, str | None, bytes, int, int]]) -> _Matrix:
    """A new matrix: ``m`` with ``rows`` appended (new meshes) or replacing (recomputed ones)."""
    out = _Matrix(
        seq=m.seq,
        generation=m.generation,
        dim=m.dim,
        ids=list(m.ids),
        names=list(m.names),
        labels=list(m.labels),
        data=m.data,
        sq_norms=m.sq_norms,
        row_of=dict(m.row_of),
    )
    if not rows:
        return out
    dims = {int(r[4]) for r in rows} | ({m.dim} if m.dim is not None else set())
    if len(dims) != 1:
        raise RuntimeError(
            f"descriptors of one kind and config have different lengths {sorted(dims)}; "
            "the database is inconsistent"
        )
    dim = dims.pop()
    replaced: dict[int, np.ndarray] = {}
    new_vecs: list[np.ndarray] = []
    for mesh_id, name, label, blob, d, _seq in rows:
        vec = _decode(blob, int(d))
        row = out.row_of.get(mesh_id)
        if row is None:
            out.row_of[mesh_id] = len(out.ids)
            out.ids.append(mesh_id)
            out.names.append(name)
            out.labels.append(label)
            new_vecs.append(vec)
        elif row < len(m.ids):
            replaced[row] = vec
        else:  # the same new mesh twice in one batch: keep the later vector
            new_vecs[row - len(m.ids)] = vec
    data = np.zeros((0, dim), np.float32) if m.dim is None else m.data
    if replaced:
        data = data.copy()
        rows_idx = np.fromiter(replaced, dtype=np.int64, count=len(replaced))
        data[rows_idx] = np.vstack([replaced[int(r)] for r in rows_idx])
    if new_vecs:
        data = np.vstack([data, np.vstack(new_vecs).astype(np.float32)])
    out.dim = dim
    out.data = np.ascontiguousarray(data, dtype=np.float32)
    d64 = out.data.astype(np.float64)
    out.sq_norms = np.einsum("ij,ij->i", d64, d64)
    return out


class NeighborIndex:
    """Per-process cache of descriptor matrices with exact Euclidean k-NN queries.

    Parameters
    ----------
    engine : sqlalchemy Engine
    config_hash : str
        Only descriptors made by this configuration are searched.

    Thread-safe: queries from several threads share one cache.
    """

    def __init__(self, engine: Engine, config_hash: str) -> None:
        self.engine = engine
        self.config_hash = config_hash
        self._cache: dict[tuple[str, str], _Matrix] = {}
        self._lock = threading.Lock()
        #: Counters for tests and metrics: full rebuilds and incremental updates done.
        self.rebuilds = 0
        self.updates = 0

    # -- cache maintenance -------------------------------------------------------------------
    def matrix(self, collection: str, kind: str) -> _Matrix:
        """The up-to-date matrix of ``collection`` and ``kind`` (refreshed if the DB changed)."""
        key = (collection, kind)
        with self._lock:
            cached = self._cache.get(key)
            with read_session(self.engine) as s:
                state = s.execute(
                    select(CollectionState.seq, CollectionState.generation).where(
                        CollectionState.collection == collection
                    )
                ).first()
                seq, generation = (int(state[0]), int(state[1])) if state else (0, 0)
                if cached is not None and (cached.seq, cached.generation) == (seq, generation):
                    return cached
                if cached is None or cached.generation != generation:
                    fresh = _merged(_Matrix(), self._rows(s, collection, kind, None))
                    self.rebuilds += 1
                else:
                    fresh = _merged(cached, self._rows(s, collection, kind, cached.seq))
                    self.updates += 1
            # Rows committed after the state was read may already be included; their seq is
            # larger than ``seq``, so the next refresh fetches them again (an idempotent replace).
            fresh.seq, fresh.generation = seq, generation
            self._cache[key] = fresh  # a new object: queries running on the old one are unaffected
            return fresh

    def _rows(
        self, s: Session, collection: str, kind: str, after_seq: int | None
    ) -> list[tuple[str, str, str | None, bytes, int, int]]:
        q = (
            select(
                DescriptorRow.mesh_id,
                Mesh.name,
                Mesh.label,
                DescriptorRow.vector,
                DescriptorRow.dim,
                DescriptorRow.seq,
            )
            .join(Mesh, Mesh.id == DescriptorRow.mesh_id)
            .where(
                DescriptorRow.collection == collection,
                DescriptorRow.kind == kind,
                DescriptorRow.config_hash == self.config_hash,
            )
            .order_by(DescriptorRow.seq, DescriptorRow.id)
        )
        if after_seq is not None:
            q = q.where(DescriptorRow.seq > after_seq)
        return [tuple(r) for r in s.execute(q).all()]  # type: ignore[misc]

    def invalidate(self) -> None:
        """Drop every cached matrix (they are rebuilt on the next query)."""
        with self._lock:
            self._cache.clear()

    # -- queries ----------------------------------------------------------------------------
    def vector_of(self, collection: str, kind: str, mesh_id: str) -> np.ndarray | None:
        """The stored vector of ``mesh_id`` (float32 copy), or None if it has none."""
        m = self.matrix(collection, kind)
        row = m.row_of.get(mesh_id)
        return None if row is None else m.data[row].copy()

    def dim(self, collection: str, kind: str) -> int | None:
        """Vector length of ``kind`` in ``collection``, None while it holds no vectors."""
        return self.matrix(collection, kind).dim

    def query(
        self,
        collection: str,
        kind: str,
        vector: np.ndarray,
        k: int,
        exclude: str | None = None,
    ) -> list[Neighbor]:
        """The ``k`` stored vectors nearest to ``vector`` (Euclidean), nearest first.

        Parameters
        ----------
        collection, kind : str
        vector : (dim,) array
            Query vector; compared in float32 like the stored vectors.
        k : int
            Number of neighbours wanted (fewer are returned if the collection is smaller).
        exclude : str, optional
            Mesh id left out of the result (the query mesh itself).

        Raises
        ------
        ValueError
            If the vector length differs from the stored vectors' length.
        """
        m = self.matrix(collection, kind)
        q = np.asarray(vector, dtype=np.float32).ravel()
        if m.dim is None or len(m) == 0:
            return []
        if q.size != m.dim:
            raise ValueError(
                f"query vector has {q.size} values but {kind!r} descriptors in collection "
                f"{collection!r} have {m.dim}; compute the query with the same configuration"
            )
        return _nearest(m, q, k, exclude)


def make_neighbor_index(engine: Engine, config_hash: str, backend: str = "exact") -> NeighborIndex:
    """The index of ``backend``: ``"exact"`` (:class:`NeighborIndex`), or ``"hnswlib"`` /
    ``"faiss"`` (:class:`service.retrieval.approximate.ApproximateIndex`, an HNSW graph with exact
    re-rank)."""
    if backend == "exact":
        return NeighborIndex(engine, config_hash)
    from service.retrieval.approximate import ApproximateIndex

    return ApproximateIndex(engine, config_hash, library=backend)


def _nearest(m: _Matrix, q: np.ndarray, k: int, exclude: str | None) -> list[Neighbor]:
    n = len(m)
    q64 = q.astype(np.float64)
    qq = float(q64 @ q64)
    approx = m.sq_norms - 2.0 * (m.data @ q).astype(np.float64) + qq
    # |fl32(x.q) - x.q| <= dim * u * |x| |q| (with margin); the bound is per row.
    bound = 4.0 * (m.dim or 1) * _U32 * np.sqrt(m.sq_norms) * np.sqrt(qq) + 1e-300
    valid = np.ones(n, dtype=bool)
    skip = m.row_of.get(exclude) if exclude is not None else None
    if skip is not None:
        valid[skip] = False
        approx[skip] = np.inf
    n_valid = int(valid.sum())
    k = min(int(k), n_valid)
    if k <= 0:
        return []
    first = np.argpartition(approx, k - 1)[:k] if k < n else np.flatnonzero(valid)
    exact_first = _exact_sq(m.data[first], q64)
    # any row whose approximate distance could fall below the k-th exact one is a candidate
    threshold = float(np.max(exact_first))
    cand = np.flatnonzero(valid & (approx - 2.0 * bound <= threshold))
    d2 = _exact_sq(m.data[cand], q64)
    ids = np.array([m.ids[int(i)] for i in cand], dtype=str)
    order = np.lexsort((ids, d2))[:k]
    out = []
    for j in order:
        row = int(cand[j])
        out.append(Neighbor(m.ids[row], m.names[row], m.labels[row], float(np.sqrt(d2[j]))))
    return out


def _exact_sq(rows: np.ndarray, q64: np.ndarray) -> np.ndarray:
    diff = rows.astype(np.float64) - q64
    return np.einsum("ij,ij->i", diff, diff)
