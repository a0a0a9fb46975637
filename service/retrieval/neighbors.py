"""Exact nearest-neighbour search over stored descriptor vectors (the default backend; an HNSW
graph with exact re-rank is :mod:`service.retrieval.approximate`, chosen by
:func:`service.retrieval.backends.make_neighbor_index`).

One in-memory float32 matrix is kept per (collection, kind, config hash). Before every query the
cache reads the collection's change counters (one primary-key row of ``collection_state``, on a
connection the index keeps open, without a session or ORM):

- ``generation`` changed (a mesh was deleted): the matrix is rebuilt from the database;
- only ``seq`` grew (descriptors written, by any process): just the rows written since are
  fetched (``descriptors.seq > cached seq``) and appended or replaced;
- neither changed: the cached matrix is used as is.

So a query always reflects every committed write, also those of other processes (workers).

Distances are Euclidean. On a matrix of ``PRUNE_MIN_ROWS`` rows or more a query first computes
rigorous lower bounds of every row's distance from its projection on the ``PRUNE_AXES`` leading
principal axes (descriptors keep most of their variance on a few axes), so only the rows whose
bound is within the distance of the k-th of a few probed rows are compared in full
(:func:`_pruned`). When the bounds leave too many rows, or on smaller matrices, a query costs one
float32 matrix-vector product against the query *centred* on the matrix's mean ``c``: with
``v = fl32(q - c)``,

    |x - q|^2 = |x|^2 - 2 (x.c + x.v + x.r) + |q|^2,    r = q - c - v,

where ``|x|^2`` and ``x.c`` are kept per row in float64. The float32 rounding of ``x.v`` is at most
``dim u |x| |v|`` and ``|x.r| <= |x| |r|``; since ``|v|`` is the spread of the data around its mean,
not the size of the vectors, the rigorous bound admits only the few rows that can still be in
the top ``k``. Those are re-ranked with exact float64 distances, so the ranking equals brute
force on the stored float32 vectors (ties broken by mesh id).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import Engine

_U32 = float(np.finfo(np.float32).eps) / 2  # unit roundoff of float32
_U64 = float(np.finfo(np.float64).eps) / 2  # unit roundoff of float64

#: Rows per chunk when row statistics are computed in float64 (bounds the temporary memory).
_CHUNK = 65536

#: Principal axes the matrix is projected on for the lower-bound pruning of exact queries.
PRUNE_AXES = 16
#: Matrices with fewer rows skip the pruning (one product over the whole matrix is as quick).
PRUNE_MIN_ROWS = 4096


@dataclass(frozen=True)
class Neighbor:
    """One search hit: mesh id, name, label and Euclidean distance to the query."""

    id: str
    name: str
    label: str | None
    distance: float


@dataclass
class _Matrix:
    """Cached descriptor vectors of one (collection, kind, config hash).

    ``centre`` is the mean the query is centred on (fixed between re-centrings), ``xc`` the
    float64 product of every row with it, ``row_seq`` the ``seq`` each row was written with.
    """

    seq: int = -1
    generation: int = -1
    dim: int | None = None
    ids: list[str] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    labels: list[str | None] = field(default_factory=list)
    data: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    sq_norms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    row_of: dict[str, int] = field(default_factory=dict)
    row_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    centre: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xc: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Rows the matrix had when ``centre`` was last computed.
    centred_at: int = 0
    #: Principal axes of the centred rows (dim, r) and the rows projected on them (n, r),
    #: with float32 ``|proj|^2`` and a bound on each projection's rounding (see :func:`_pruned`).
    basis: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    proj: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    proj_sq: np.ndarray = field(default_factory=lambda: np.zeros(0))
    proj_err: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Upper bounds of ``sqrt(proj_sq)`` and ``proj_err`` over the rows.
    proj_norm_max: float = 0.0
    proj_err_max: float = 0.0
    #: ``|V^T z| <= basis_gain |z|`` for every z (V is orthonormal up to rounding).
    basis_gain: float = 1.0

    def __len__(self) -> int:
        return len(self.ids)


#: One stored descriptor as read for the cache: mesh id, name, label, vector bytes, dim, seq.
Row = tuple[str, str, "str | None", bytes, int, int]


def _row_stats(data: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Float64 ``|x|^2`` and ``x . centre`` of every row of ``data``, in bounded chunks."""
    sq = np.empty(len(data))
    xc = np.empty(len(data))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64)
        sq[a : a + _CHUNK] = np.einsum("ij,ij->i", block, block)
        xc[a : a + _CHUNK] = block @ centre
    return sq, xc


def _principal_axes(data: np.ndarray, centre: np.ndarray) -> tuple[np.ndarray, float]:
    """The ``PRUNE_AXES`` leading principal axes (dim, r) of ``data`` about ``centre`` and the
    gain bound ``sqrt(1 + |V^T V - I|_F)`` (with a margin for its own rounding)."""
    dim = data.shape[1]
    r = min(PRUNE_AXES, dim)
    cov = np.zeros((dim, dim))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64) - centre
        cov += block.T @ block
    _, vecs = np.linalg.eigh(cov)
    basis = np.ascontiguousarray(vecs[:, ::-1][:, :r])
    defect = float(np.linalg.norm(basis.T @ basis - np.eye(r))) + 1e-12
    return basis, float(np.sqrt(1.0 + defect))


def _projections(
    data: np.ndarray, centre: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float32 projections of ``data - centre`` on ``basis``, their float64 ``|.|^2`` and a bound
    on their distance to the exact projections (float32 rounding, measured, plus the float64
    rounding of the product)."""
    dim, r = basis.shape
    proj = np.empty((len(data), r), np.float32)
    err = np.empty(len(data))
    for a in range(0, len(data), _CHUNK):
        block = data[a : a + _CHUNK].astype(np.float64)
        z = (block - centre) @ basis
        proj[a : a + _CHUNK] = z
        gap = proj[a : a + _CHUNK].astype(np.float64) - z
        size = np.sqrt(np.einsum("ij,ij->i", block, block)) + float(np.linalg.norm(centre))
        err[a : a + _CHUNK] = (
            1.01 * np.sqrt(np.einsum("ij,ij->i", gap, gap)) + 4.0 * dim * r * _U64 * size
        )
    p64 = proj.astype(np.float64)
    return proj, np.einsum("ij,ij->i", p64, p64).astype(np.float32), err


def _vectors(rows: list[Row]) -> tuple[np.ndarray, int]:
    """The (n, dim) float32 matrix of ``rows``' blobs, decoded at once from one joined buffer."""
    dims = set(map(int, {r[4] for r in rows}))
    if len(dims) != 1:
        raise RuntimeError(
            f"descriptors of one kind and config have different lengths {sorted(dims)}; "
            "the database is inconsistent"
        )
    dim = dims.pop()
    buf = b"".join([r[3] for r in rows])
    if len(buf) != 4 * dim * len(rows):
        raise RuntimeError(f"a stored descriptor's length differs from its row's dim={dim}")
    return np.frombuffer(buf, dtype="<f4").reshape(len(rows), dim).astype(np.float32), dim  # a copy


def _merged(m: _Matrix, rows: list[Row]) -> _Matrix:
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
        row_seq=m.row_seq,
        centre=m.centre,
        xc=m.xc,
        centred_at=m.centred_at,
        basis=m.basis,
        proj=m.proj,
        proj_sq=m.proj_sq,
        proj_err=m.proj_err,
        basis_gain=m.basis_gain,
        proj_norm_max=m.proj_norm_max,
        proj_err_max=m.proj_err_max,
    )
    if not rows:
        return out
    vecs, dim = _vectors(rows)
    if m.dim is not None and dim != m.dim:
        raise RuntimeError(
            f"descriptors of one kind and config have different lengths {sorted({dim, m.dim})}; "
            "the database is inconsistent"
        )
    n_old = len(m)
    seqs = np.array([r[5] for r in rows], dtype=np.int64)
    fetched = [r[0] for r in rows]
    if n_old == 0 and len(set(fetched)) == len(fetched):  # a full read: every mesh once
        out.ids, out.names, out.labels = fetched, [r[1] for r in rows], [r[2] for r in rows]
        out.row_of = dict(zip(fetched, range(len(fetched)), strict=True))
        target = np.arange(len(rows), dtype=np.int64)
    else:
        target = np.empty(len(rows), dtype=np.int64)  # matrix row each fetched row lands in
        for j, (mesh_id, name, label, _blob, _d, _seq) in enumerate(rows):
            row = out.row_of.get(mesh_id)
            if row is None:  # a new mesh (the same mesh twice in one batch lands on one row)
                row = out.row_of[mesh_id] = len(out.ids)
                out.ids.append(mesh_id)
                out.names.append(name)
                out.labels.append(label)
            target[j] = row
    n = len(out.ids)
    if n_old == 0 and n == len(rows):  # rows in matrix order
        data, row_seq = vecs, seqs
    else:
        data = np.empty((n, dim), np.float32)
        row_seq = np.empty(n, np.int64)
        if n_old:
            data[:n_old] = m.data
            row_seq[:n_old] = m.row_seq
        # the same mesh twice in one batch: its later row wins
        _, last = np.unique(target[::-1], return_index=True)
        keep = len(target) - 1 - last
        data[target[keep]] = vecs[keep]
        row_seq[target[keep]] = seqs[keep]
    out.dim, out.data, out.row_seq = dim, data, row_seq
    if n_old == 0 or n >= 2 * max(m.centred_at, 1):  # (re)centre on the mean
        out.centre = data.mean(axis=0, dtype=np.float64)
        out.sq_norms, out.xc = _row_stats(data, out.centre)
        out.centred_at = n
        if n >= PRUNE_MIN_ROWS:
            out.basis, out.basis_gain = _principal_axes(data, out.centre)
            out.proj, out.proj_sq, out.proj_err = _projections(data, out.centre, out.basis)
        else:
            out.basis = np.zeros((dim, 0))
            out.proj = np.zeros((n, 0), np.float32)
            out.proj_sq, out.proj_err = np.zeros(n, np.float32), sq0(n)
    else:  # statistics of the touched rows only
        touched = np.unique(target)
        sq, xc = sq0(n), sq0(n)
        sq[:n_old], xc[:n_old] = m.sq_norms, m.xc
        sq[touched], xc[touched] = _row_stats(data[touched], out.centre)
        out.sq_norms, out.xc = sq, xc
        r = out.basis.shape[1]
        proj = np.zeros((n, r), np.float32)
        psq, perr = np.zeros(n, np.float32), sq0(n)
        proj[:n_old], psq[:n_old], perr[:n_old] = m.proj, m.proj_sq, m.proj_err
        if r:
            proj[touched], psq[touched], perr[touched] = _projections(
                data[touched], out.centre, out.basis
            )
        out.proj, out.proj_sq, out.proj_err = proj, psq, perr
    if len(out.proj_sq) and out.proj.shape[1]:
        out.proj_norm_max = float(np.sqrt(out.proj_sq.max())) * (1 + 4 * _U32)
        out.proj_err_max = float(out.proj_err.max())
    return out


def sq0(n: int) -> np.ndarray:
    """``n`` float64 zeros."""
    return np.zeros(n)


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
        self._conn: Any = None  # DBAPI connection of the freshness checks (under ``_lock``)
        mark = "?" if engine.dialect.paramstyle == "qmark" else "%s"
        self._state_sql = f"SELECT seq, generation FROM collection_state WHERE collection = {mark}"
        cols = (
            "d.mesh_id, m.name, m.label, d.vector, d.dim, d.seq FROM descriptors d "
            "JOIN meshes m ON m.id = d.mesh_id "
            f"WHERE d.collection = {mark} AND d.kind = {mark} AND d.config_hash = {mark}"
        )
        self._rows_sql = f"SELECT {cols} ORDER BY d.seq, d.id"
        self._rows_after_sql = f"SELECT {cols} AND d.seq > {mark} ORDER BY d.seq, d.id"
        #: Counters for tests and metrics: full rebuilds and incremental updates done.
        self.rebuilds = 0
        self.updates = 0
        #: Rows the rigorous bounds left for the exact re-rank in the last exact query, and
        #: whether the projections' lower bounds (not a scan of the whole matrix) chose them.
        self.last_candidates = 0
        self.last_pruned = False

    # -- database reads (raw DBAPI: one statement each, no session) ---------------------------
    def _fetch(self, sql: str, params: tuple[Any, ...]) -> list[Any]:
        """Rows of one autocommitted statement on the index's own connection (reopened once)."""
        for attempt in (0, 1):
            try:
                if self._conn is None:
                    conn = self.engine.raw_connection()
                    if self.engine.dialect.name != "sqlite":
                        conn.driver_connection.autocommit = True  # type: ignore[union-attr]
                    self._prepare(conn)
                    self._conn = conn
                cur = self._conn.cursor()
                try:
                    cur.execute(sql, params)
                    return list(cur.fetchall())
                finally:
                    cur.close()
            except Exception:
                self._drop_connection()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def _prepare(self, conn: Any) -> None:
        """Session settings of a newly opened connection (none here)."""

    def _drop_connection(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.invalidate() if self.engine.dialect.name != "sqlite" else conn.close()
            except Exception:  # a connection that is already broken cannot be closed cleanly
                pass

    def close(self) -> None:
        """Give back the index's database connection (the caches stay)."""
        with self._lock:
            self._drop_connection()

    def state(self, collection: str) -> tuple[int, int]:
        """``(seq, generation)`` of ``collection`` now (``(0, 0)`` before its first write)."""
        got = self._fetch(self._state_sql, (collection,))
        return (int(got[0][0]), int(got[0][1])) if got else (0, 0)

    def _rows(self, collection: str, kind: str, after_seq: int | None) -> list[Row]:
        if after_seq is None:
            return self._fetch(self._rows_sql, (collection, kind, self.config_hash))
        return self._fetch(
            self._rows_after_sql, (collection, kind, self.config_hash, int(after_seq))
        )

    # -- cache maintenance -------------------------------------------------------------------
    def matrix(self, collection: str, kind: str) -> _Matrix:
        """The up-to-date matrix of ``collection`` and ``kind`` (refreshed if the DB changed)."""
        key = (collection, kind)
        with self._lock:
            cached = self._cache.get(key)
            seq, generation = self.state(collection)
            if cached is not None and (cached.seq, cached.generation) == (seq, generation):
                return cached
            # Rows are read after the counters: rows committed in between may be included;
            # their seq is larger than ``seq``, so the next refresh fetches them again (an
            # idempotent replace). A delete in between bumps the generation again: rebuilt then.
            if cached is None or cached.generation != generation:
                fresh = _merged(_Matrix(), self._rows(collection, kind, None))
                self.rebuilds += 1
            else:
                fresh = _merged(cached, self._rows(collection, kind, cached.seq))
                self.updates += 1
            fresh.seq, fresh.generation = seq, generation
            self._cache[key] = fresh  # a new object: queries running on the old one are unaffected
            return fresh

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
        hits, self.last_candidates, self.last_pruned = _nearest(m, q, k, exclude)
        return hits


def _nearest(
    m: _Matrix, q: np.ndarray, k: int, exclude: str | None
) -> tuple[list[Neighbor], int, bool]:
    """The exact top ``k`` of ``m`` for ``q``, how many rows the bounds sent to the re-rank and
    whether the projections' lower bounds chose them."""
    n = len(m)
    skip = m.row_of.get(exclude) if exclude is not None else None
    k = min(int(k), n - (skip is not None))
    if k <= 0:
        return [], 0, False
    q64 = q.astype(np.float64)
    if m.proj.shape[1] and n >= PRUNE_MIN_ROWS:
        pruned = _pruned(m, q64, k, skip)
        if pruned is not None:
            return (*_ranked(m, pruned, q64, k), True)
    v = (q64 - m.centre).astype(np.float32)
    r = q64 - m.centre - v.astype(np.float64)
    qq = float(q64 @ q64)
    approx = m.sq_norms - 2.0 * (m.xc + (m.data @ v).astype(np.float64)) + qq
    if skip is not None:
        approx[skip] = np.inf
    # |fl32(x.v) - x.v| <= dim u |x| |v| and |x.r| <= |x| |r| (with margins); the float64 terms
    # (|x|^2, x.c, the sum, r itself) are bounded by a few dim u64 of the magnitudes involved.
    dim = m.dim or 1
    norms = np.sqrt(m.sq_norms)
    big = float(np.sqrt(qq)) + float(np.linalg.norm(m.centre))
    err = (
        2.0
        * norms
        * (
            4.0 * dim * _U32 * float(np.linalg.norm(v))
            + 1.01 * float(np.linalg.norm(r))
            + 16.0 * dim * _U64 * big
        )
        + 16.0 * dim * _U64 * (m.sq_norms + qq)
        + 1e-300
    )
    if k < n:
        first = np.argpartition(approx, k - 1)[:k]
        # any row whose approximate distance could fall below the k-th exact one is a candidate
        threshold = float(np.max(_exact_sq(m.data[first], q64)))
        cand = np.flatnonzero(approx - err <= threshold)
    else:
        cand = np.flatnonzero(np.isfinite(approx))
    return (*_ranked(m, cand, q64, k), False)


def _ranked(m: _Matrix, cand: np.ndarray, q64: np.ndarray, k: int) -> tuple[list[Neighbor], int]:
    """The top ``k`` of the candidate rows by exact float64 distance, ties by mesh id."""
    d2 = _exact_sq(m.data[cand], q64)
    kth = float(np.partition(d2, k - 1)[k - 1])
    sel = np.flatnonzero(d2 <= kth)  # the k nearest and whatever ties the k-th
    ids = np.array([m.ids[int(cand[j])] for j in sel], dtype=str)
    out = []
    for j in sel[np.lexsort((ids, d2[sel]))][:k]:
        row = int(cand[j])
        out.append(Neighbor(m.ids[row], m.names[row], m.labels[row], float(np.sqrt(d2[j]))))
    return out, len(cand)


def _pruned(m: _Matrix, q64: np.ndarray, k: int, skip: int | None) -> np.ndarray | None:
    """Rows that can be in the top ``k``, from rigorous lower bounds on their distances.

    A projection on orthonormal axes never lengthens a vector, so the distance between the
    projections (``r`` values instead of ``dim``) bounds ``|x - q|`` from below once the rounding
    of the stored projections (at most ``proj_err_max``), of the query's, of the float32 product
    and of the axes' orthonormality (``basis_gain``) is allowed for. The exact distances of the
    rows with the smallest projected distances give a threshold ``tau``; a row is a candidate
    only if its projected distance can be within ``tau``. None when that leaves too many rows
    (data whose variance the axes miss): the caller then scans the whole matrix.
    """
    n, r = m.proj.shape
    dim = m.dim or 1
    z = (q64 - m.centre) @ m.basis
    yq = z.astype(np.float32)
    y64 = yq.astype(np.float64)
    gap = y64 - z
    qn = float(np.sqrt(q64 @ q64)) + float(np.linalg.norm(m.centre))
    e_q = 1.01 * float(np.sqrt(gap @ gap)) + 4.0 * dim * r * _U64 * qn
    yy = float(y64 @ y64)
    # a_i = |proj_i - yq|^2, all in float32: the product rounds by at most r u32 |proj| |yq|,
    # |proj|^2 by u32 |proj|^2 and each of the three sums by u32 of at most ``big``
    a = m.proj @ yq
    a *= np.float32(-2.0)
    a += m.proj_sq
    a += np.float32(yy)
    p_max = m.proj_norm_max
    big = p_max * p_max + 2.0 * p_max * np.sqrt(yy) + yy
    err_a = (2.0 * r + 8.0) * _U32 * big * 1.01
    if skip is not None:
        a[skip] = np.inf
    probe = min(n, max(4 * k, 32))
    first = np.argpartition(a, probe - 1)[:probe]
    first = first[np.isfinite(a[first])]
    if len(first) < k:
        return None
    tau = float(np.partition(_exact_sq(m.data[first], q64), k - 1)[k - 1])
    # |x - q| >= (|proj - yq| - proj_err - e_q) / gain, and |proj - yq|^2 >= a - err_a
    reach = np.sqrt(tau) * m.basis_gain + m.proj_err_max + e_q
    limit = np.nextafter(np.float32(reach * reach + err_a), np.float32(np.inf))  # rounded up
    cand = np.flatnonzero(a <= limit)
    return cand if len(cand) <= n // 8 else None


def _exact_sq(rows: np.ndarray, q64: np.ndarray) -> np.ndarray:
    diff = rows.astype(np.float64) - q64
    return np.einsum("ij,ij->i", diff, diff)
