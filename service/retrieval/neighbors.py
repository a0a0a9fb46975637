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
The matrix and its maintenance are :mod:`service.retrieval.matrix`. A large matrix is also saved
as a snapshot (:mod:`service.retrieval.snapshot`) after a full read and on :meth:`close`; the
first query of a new process starts from a snapshot it can trust and fetches only the rows
written since, instead of reading and decoding the whole collection.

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

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine

from service.retrieval.matrix import (
    PRUNE_MIN_ROWS,
    U32,
    U64,
    Matrix,
    Row,
    merged,
    metric_digest,
    scaled_rows,
)
from service.retrieval.snapshot import (
    MATRIX_ARRAYS,
    SNAPSHOT_MIN_ROWS,
    read_snapshot,
    save_matrix,
)
from service.store.records import Neighbor
from solver.tolerances import DISTANCE_BOUND_FLOOR

__all__ = ["Neighbor", "NeighborIndex", "check_length", "nearest"]


def check_length(size: int, dim: int, collection: str, kind: str) -> None:
    """Refuse a query vector of ``size`` values where the stored ``kind`` vectors of
    ``collection`` have ``dim`` (ValueError naming both)."""
    if size != dim:
        raise ValueError(
            f"query vector has {size} values but {kind!r} descriptors in collection "
            f"{collection!r} have {dim}; compute the query with the same configuration"
        )


class NeighborIndex:
    """Per-process cache of descriptor matrices with exact Euclidean k-NN queries.

    Parameters
    ----------
    engine : sqlalchemy Engine
    config_hash : str
        Only descriptors made by this configuration are searched.
    snapshot_dir : path, optional
        Folder where matrices of ``snapshot_min_rows`` rows or more are saved after a full read
        (by a background thread, off the query that read them) and on :meth:`close`, and
        loaded from by the next process's first query (:mod:`service.retrieval.snapshot`);
        none: every cold start reads the database.

    Thread-safe: queries from several threads share one cache.
    """

    def __init__(
        self,
        engine: Engine,
        config_hash: str,
        snapshot_dir: str | Path | None = None,
        snapshot_min_rows: int = SNAPSHOT_MIN_ROWS,
    ) -> None:
        self.engine = engine
        self.config_hash = config_hash
        self.snapshot_dir = Path(snapshot_dir) if snapshot_dir is not None else None
        self.snapshot_min_rows = int(snapshot_min_rows)
        #: ``seq`` and ``generation`` of the snapshot last saved or loaded per key.
        self._snapshot_at: dict[tuple[str, str], tuple[int, int]] = {}
        #: Matrices waiting for the background saver, and the saver thread (None: idle).
        self._to_save: dict[tuple[str, str], Matrix] = {}
        self._saver: threading.Thread | None = None
        self._save_lock = threading.Lock()
        self._cache: dict[tuple[str, str], Matrix] = {}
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
        self._calibration_sql = (
            "SELECT data FROM calibrations "
            f"WHERE collection = {mark} AND kind = {mark} AND config_hash = {mark}"
        )
        #: Calibration diagonal per key and the generation it was read at (None: identity).
        self._scales: dict[tuple[str, str], tuple[int, np.ndarray | None]] = {}
        self._rows_after_sql = f"SELECT {cols} AND d.seq > {mark} ORDER BY d.seq, d.id"
        where = f"collection = {mark} AND kind = {mark} AND config_hash = {mark}"
        self._count_sql = f"SELECT COUNT(*) FROM descriptors WHERE {where}"
        self._sample_sql = (  # by the unique (mesh_id, kind, config_hash) index
            "SELECT mesh_id, vector, seq, collection FROM descriptors "
            f"WHERE kind = {mark} AND config_hash = {mark} AND mesh_id IN "
        )
        #: Counters for tests and metrics: full rebuilds and incremental updates done.
        self.rebuilds = 0
        self.updates = 0
        #: Snapshots saved and loaded, and why the last one found was not used (None: used).
        self.snapshot_saves = 0
        self.snapshot_loads = 0
        self.snapshot_rejected: str | None = None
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
        """Save the snapshots of matrices changed since their last one, then give back the
        index's database connection (the caches stay)."""
        self.flush_snapshots()
        with self._lock:
            for key, m in self._cache.items():
                if self._snapshot_at.get(key) != (m.seq, m.generation):
                    self._save_snapshot(key, m)
            self._drop_connection()

    def flush_snapshots(self) -> None:
        """Wait until the snapshots scheduled by full reads are written."""
        while True:
            with self._save_lock:
                saver = self._saver
            if saver is None:
                return
            saver.join()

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

    def scales(
        self, collection: str, kind: str, generation: int | None = None
    ) -> np.ndarray | None:
        """The calibration diagonal of (collection, kind) (:mod:`service.store.calibrated_metric`),
        None when the vectors are searched as stored. A calibration changes only with the
        collection's ``generation``, so it is read once per generation."""
        key = (collection, kind)
        if generation is None:
            generation = self.state(collection)[1]
        got = self._scales.get(key)
        if got is not None and got[0] == generation:
            return got[1]
        from service.store.calibrated_metric import Calibration

        rows = self._fetch(self._calibration_sql, (collection, kind, self.config_hash))
        scales = None
        if rows:
            cal = Calibration.from_json(json.loads(rows[0][0]))
            scales = None if cal.is_identity else cal.scales()
        self._scales[key] = (generation, scales)
        return scales

    def calibrated(self, collection: str, kind: str, vector: np.ndarray) -> np.ndarray:
        """A raw query ``vector`` of ``kind`` in the metric ``collection`` is searched in."""
        q = np.asarray(vector, dtype=np.float32).ravel()
        s = self.scales(collection, kind)
        if s is None:
            return q
        check_length(q.size, s.size, collection, kind)
        return scaled_rows(q[None, :], s)[0]

    # -- cache maintenance -------------------------------------------------------------------
    def matrix(self, collection: str, kind: str) -> Matrix:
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
            scales = self.scales(collection, kind, generation)
            snap = self._load_snapshot(key, seq, generation) if cached is None else None
            full_read = False
            if snap is not None:
                fresh = snap
            elif (
                cached is None
                or cached.generation != generation
                or cached.metric != metric_digest(scales)
            ):
                fresh = merged(Matrix(), self._rows(collection, kind, None), scales)
                self.rebuilds += 1
                full_read = True
            else:
                fresh = merged(cached, self._rows(collection, kind, cached.seq), scales)
                self.updates += 1
            fresh.seq, fresh.generation = seq, generation
            if full_read:  # worth keeping: the next cold start need not repeat it
                self._schedule_snapshot(key, fresh)
            self._cache[key] = fresh  # a new object: queries running on the old one are unaffected
            return fresh

    # -- snapshots (service.retrieval.snapshot) ------------------------------------------------
    def _schedule_snapshot(self, key: tuple[str, str], m: Matrix) -> None:
        """Have the background saver write ``m`` (matrices are never changed once made, so it
        can be written while queries use it); a later matrix of ``key`` replaces a waiting one."""
        if self.snapshot_dir is None or len(m) < self.snapshot_min_rows:
            return
        with self._save_lock:
            self._to_save[key] = m
            if self._saver is None:
                self._saver = threading.Thread(
                    target=self._save_waiting, name="phasedna-snapshot", daemon=True
                )
                self._saver.start()

    def _save_waiting(self) -> None:
        while True:
            with self._save_lock:
                if not self._to_save:
                    self._saver = None
                    return
                key = next(iter(self._to_save))
                m = self._to_save.pop(key)
            self._save_snapshot(key, m)

    def _save_snapshot(self, key: tuple[str, str], m: Matrix) -> None:
        if self.snapshot_dir is None or len(m) < self.snapshot_min_rows:
            return
        if save_matrix(self.snapshot_dir, key, self.config_hash, m):
            self.snapshot_saves += 1
            self._snapshot_at[key] = (m.seq, m.generation)

    def _load_snapshot(self, key: tuple[str, str], seq: int, generation: int) -> Matrix | None:
        """The saved matrix of ``key`` brought up to the database, if it can be trusted."""
        if self.snapshot_dir is None:
            return None
        try:
            got = read_snapshot(self.snapshot_dir, key, self.config_hash)
            if got is None:
                return None
            stamp, f = got
            if stamp["generation"] != generation:
                raise ValueError("meshes were deleted since it was saved")
            if stamp["seq"] > seq:
                raise ValueError("newer than the database (a replaced or restored database)")
            m = Matrix(
                seq=int(stamp["seq"]),
                generation=generation,
                dim=stamp["dim"],
                ids=f["ids"],
                names=f["names"],
                labels=f["labels"],
                row_of=dict(zip(f["ids"], range(len(f["ids"])), strict=True)),
                centred_at=int(stamp["centred_at"]),
                basis_gain=float(stamp["basis_gain"]),
                proj_norm_max=float(stamp["proj_norm_max"]),
                proj_err_max=float(stamp["proj_err_max"]),
                metric=str(stamp.get("metric", "")),
                **{name: f[name] for name in MATRIX_ARRAYS},
            )
            scales = self.scales(key[0], key[1], generation)
            if m.metric != metric_digest(scales):
                raise ValueError("saved under another calibration")
            self._check_sample(key, m, scales)
            fresh = merged(m, self._rows(key[0], key[1], m.seq), scales)
            (count,) = self._fetch(self._count_sql, (key[0], key[1], self.config_hash))[0]
            if int(count) != len(fresh):
                raise ValueError(f"holds {len(fresh)} rows, the database {int(count)}")
        except Exception as exc:  # any doubt: read the database
            self.snapshot_rejected = f"{type(exc).__name__}: {exc}"
            return None
        self.snapshot_rejected = None
        self.snapshot_loads += 1
        self._snapshot_at[key] = (m.seq, m.generation)
        fresh.seq, fresh.generation = seq, generation
        return fresh

    def _check_sample(
        self, key: tuple[str, str], m: Matrix, scales: np.ndarray | None = None, size: int = 64
    ) -> None:
        """Raise ValueError unless a random sample of ``m``'s rows equals the stored vectors
        (rows rewritten since the snapshot are skipped: they are fetched anyway)."""
        if len(m) == 0:
            return
        rng = np.random.default_rng()
        rows = rng.choice(len(m), size=min(size, len(m)), replace=False)
        ids = [m.ids[int(r)] for r in rows]
        mark = "?" if self.engine.dialect.paramstyle == "qmark" else "%s"
        sql = self._sample_sql + "(" + ", ".join([mark] * len(ids)) + ")"
        stored = {r[0]: r for r in self._fetch(sql, (key[1], self.config_hash, *ids))}
        for r, mesh_id in zip(rows.tolist(), ids, strict=True):
            got = stored.get(mesh_id)
            if got is None or got[3] != key[0]:
                raise ValueError(f"holds mesh {mesh_id} the database does not have")
            stored_row = scaled_rows(np.frombuffer(bytes(got[1]), "<f4")[None, :], scales)[0]
            if (
                int(got[2]) <= m.seq
                and stored_row.astype("<f4").tobytes() != m.data[r].astype("<f4").tobytes()
            ):
                raise ValueError(f"the vector of mesh {mesh_id} differs from the database's")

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
        self, collection: str, kind: str, vector: np.ndarray, k: int, exclude: str | None = None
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
        check_length(q.size, m.dim, collection, kind)
        hits, self.last_candidates, self.last_pruned = nearest(m, q, k, exclude)
        return hits


def nearest(
    m: Matrix, q: np.ndarray, k: int, exclude: str | None
) -> tuple[list[Neighbor], int, bool]:
    """The exact top ``k`` of the matrix ``m`` for the (dim,) float32 query ``q`` (Euclidean,
    ties by mesh id, the mesh ``exclude`` left out), how many rows the bounds sent to the exact
    re-rank, and whether the projections' lower bounds (not a scan of every row) chose them."""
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
            4.0 * dim * U32 * float(np.linalg.norm(v))
            + 1.01 * float(np.linalg.norm(r))
            + 16.0 * dim * U64 * big
        )
        + 16.0 * dim * U64 * (m.sq_norms + qq)
        + DISTANCE_BOUND_FLOOR
    )
    if k < n:
        first = np.argpartition(approx, k - 1)[:k]
        # any row whose approximate distance could fall below the k-th exact one is a candidate
        threshold = float(np.max(_exact_sq(m.data[first], q64)))
        cand = np.flatnonzero(approx - err <= threshold)
    else:
        cand = np.flatnonzero(np.isfinite(approx))
    return (*_ranked(m, cand, q64, k), False)


def _ranked(m: Matrix, cand: np.ndarray, q64: np.ndarray, k: int) -> tuple[list[Neighbor], int]:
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


def _pruned(m: Matrix, q64: np.ndarray, k: int, skip: int | None) -> np.ndarray | None:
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
    e_q = 1.01 * float(np.sqrt(gap @ gap)) + 4.0 * dim * r * U64 * qn
    yy = float(y64 @ y64)
    # a_i = |proj_i - yq|^2, all in float32: the product rounds by at most r u32 |proj| |yq|,
    # |proj|^2 by u32 |proj|^2 and each of the three sums by u32 of at most ``big``
    a = m.proj @ yq
    a *= np.float32(-2.0)
    a += m.proj_sq
    a += np.float32(yy)
    p_max = m.proj_norm_max
    big = p_max * p_max + 2.0 * p_max * np.sqrt(yy) + yy
    err_a = (2.0 * r + 8.0) * U32 * big * 1.01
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
