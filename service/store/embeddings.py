"""pgvector embeddings of the descriptors, written in the descriptors' own transaction.

Only a process whose neighbour backend is ``pgvector`` touches the ``vector`` type: its start-up
(:func:`service.store.db.upgrade_database` with ``neighbor_backend="pgvector"``) checks that the
server's extension runs (:mod:`service.store.pgvector_probe`), creates the ``vector`` extension
and the ``vectors`` schema when missing (:func:`create_schema`), marks its engine
(:func:`enable`) and backfills. With any other backend no statement here uses the type, so a
server whose pgvector cannot run on its CPU (or has none) serves the exact and graph backends.

``vectors.spaces`` holds one row per (collection, kind, config hash) with its vector length,
``vectors.embeddings`` one ``vector`` per descriptor row (``ON DELETE CASCADE`` from
``descriptors``), and every space has its own partial HNSW index ``ix_embeddings_hnsw_<space id>``
on ``embedding::vector(dim) WHERE space_id = <space id>``. On SQLite, on PostgreSQL without the
schema, and for an engine not marked, every writing function here is a no-op
(:func:`has_embeddings`); the schema's shape is that of migrations ``0004`` + ``0005`` (a later
migration that changes it must, like those, apply only where the schema exists).

The store writes the embeddings with the descriptors, so a committed descriptor is searchable and
a query only reads (:mod:`service.retrieval.pgvector`, also on a read-only connection):

- :func:`write_embeddings` (from :func:`service.store.rows.write_results`, one mesh) upserts the
  embedding of each descriptor just written, replacing that of a recomputed descriptor; a
  process with another backend writing to a database that has the schema deletes those
  embeddings instead (a plain row delete, no pgvector code), so none is ever stale;
- :func:`copy_embeddings` (from :mod:`service.store.bulk`) writes many new rows by binary
  ``COPY``; a space that is new gets its HNSW index built after its rows (faster than
  inserting into a graph row by row);
- :func:`backfill_embeddings` (after the migrations of a pgvector start-up) copies the
  descriptors that have no embedding (written before this code, or by a process with another
  backend) and builds any missing space index.

An embedding is the descriptor under its collection's calibration (the diagonal scaling of
:mod:`service.store.calibrated_metric`, read from ``calibrations`` in the writing transaction), so
pgvector searches the metric the other backends search; :func:`rescale_space` rewrites a
space's embeddings when its calibration changes.

A space that does not exist yet is created in the transaction that writes its first rows
(:func:`ensure_space`): it takes the ``SHARE ROW EXCLUSIVE`` lock of ``vectors.embeddings``
(which conflicts with itself and with row writes), inserts the space with ``ON CONFLICT DO
NOTHING`` and creates the index under its deterministic name with ``IF NOT EXISTS``. Two writers
creating spaces at once therefore queue, and the second finds the space of the first. The lock
is held to the end of that one transaction; a rare crossing with another writer's locks (e.g. a
delete in the same collection at that moment) is a deadlock PostgreSQL breaks by aborting one
transaction, which the store's writes run again (``retry_conflicts``).
"""

from __future__ import annotations

import json
import weakref
from collections.abc import Iterable
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine

#: HNSW graph degree and build beam width of the space indexes. Measured by bench/nn_scale.py on
#: 100k real descriptors: degree 16 with beam 100 stalls at recall@10 0.985 whatever
#: hnsw.ef_search is, degree 32 with beam 200 reaches 0.992 (the index build takes twice as long).
HNSW_M = 32
HNSW_EF_CONSTRUCTION = 200

#: Rows per binary ``COPY`` chunk (bulk loads and the backfill).
COPY_CHUNK = 50_000

#: Whether the database of a connection pool has ``vectors.embeddings``.
_present: weakref.WeakKeyDictionary[Any, bool] = weakref.WeakKeyDictionary()

#: Connection pools of engines whose process selected the pgvector backend (:func:`enable`).
_enabled: weakref.WeakSet[Any] = weakref.WeakSet()

#: Key of the advisory lock that serialises :func:`create_schema` (the migrations' key).
SCHEMA_LOCK_KEY = 0x70686173


def enable(engine: Engine) -> None:
    """Let ``engine`` write pgvector embeddings (its process uses the pgvector backend, whose
    start-up check passed); without this no statement of this module uses the vector type."""
    _enabled.add(engine.pool)


def has_schema(conn: Connection) -> bool:
    """True when ``conn``'s database has ``vectors.embeddings``: once found, remembered per
    engine; while absent, asked on every call (a pgvector start-up of another process may
    create it while this one runs, and its writes must then keep it free of stale rows)."""
    if conn.dialect.name != "postgresql":
        return False
    pool = conn.engine.pool
    if _present.get(pool):
        return True
    found = conn.exec_driver_sql("SELECT to_regclass('vectors.embeddings')").scalar() is not None
    if found:
        _present[pool] = True
    return found


def has_embeddings(conn: Connection) -> bool:
    """True when writes on ``conn`` keep pgvector embeddings: its engine was marked by
    :func:`enable` and its database has the ``vectors`` schema."""
    return conn.engine.pool in _enabled and has_schema(conn)


def forget(engine: Engine) -> None:
    """Check again on the next write whether ``engine``'s database keeps embeddings (after a
    migration changed the schema)."""
    _present.pop(engine.pool, None)


def create_schema(engine: Engine) -> bool:
    """Create the ``vector`` extension and the ``vectors`` schema where they are missing (the
    start-up of the pgvector backend, after its check); True when created. Concurrent start-ups
    queue on an advisory lock and the later ones find the schema."""
    with engine.begin() as conn:
        conn.exec_driver_sql("SELECT pg_advisory_xact_lock(%s)", (SCHEMA_LOCK_KEY,))
        if conn.exec_driver_sql("SELECT to_regclass('vectors.embeddings')").scalar() is not None:
            return False
        conn.exec_driver_sql("CREATE EXTENSION IF NOT EXISTS vector")
        conn.exec_driver_sql("CREATE SCHEMA IF NOT EXISTS vectors")
        conn.exec_driver_sql(
            "CREATE TABLE IF NOT EXISTS vectors.spaces ("
            "id serial PRIMARY KEY, collection varchar(100) NOT NULL, "
            "kind varchar(32) NOT NULL, config_hash varchar(64) NOT NULL, "
            "dim integer NOT NULL, indexed boolean NOT NULL DEFAULT false, "
            "CONSTRAINT uq_spaces_collection_kind_config_hash "
            "UNIQUE (collection, kind, config_hash))"
        )
        conn.exec_driver_sql(
            "CREATE TABLE vectors.embeddings ("
            "descriptor_id integer PRIMARY KEY REFERENCES descriptors (id) ON DELETE CASCADE, "
            "space_id integer NOT NULL REFERENCES vectors.spaces (id) ON DELETE CASCADE, "
            "embedding vector NOT NULL)"
        )
    forget(engine)
    return True


def index_name(space_id: int) -> str:
    """Name of the partial HNSW index of space ``space_id``."""
    return f"ix_embeddings_hnsw_{int(space_id)}"


def vector_text(v: np.ndarray) -> str:
    """pgvector's text form of a float32 vector (exact: each value round-trips to float32)."""
    return "[" + ",".join(map(repr, np.asarray(v, np.float32).astype(np.float64).tolist())) + "]"


#: ``(id, dim)`` of the space of (collection, kind, config hash); psycopg parameters.
SPACE_SQL = (
    "SELECT id, dim FROM vectors.spaces WHERE collection = %s AND kind = %s AND config_hash = %s"
)


def calibration_scales(
    conn: Connection, collection: str, kind: str, config_hash: str
) -> np.ndarray | None:
    """The stored calibration's diagonal of (collection, kind, config hash), None without one."""
    row = conn.exec_driver_sql(
        "SELECT data FROM calibrations WHERE collection = %s AND kind = %s AND config_hash = %s"
        if conn.dialect.paramstyle != "qmark"
        else "SELECT data FROM calibrations WHERE collection = ? AND kind = ? AND config_hash = ?",
        (collection, kind, config_hash),
    ).first()
    if row is None:
        return None
    from service.store.calibrated_metric import Calibration

    scales: np.ndarray = Calibration.from_json(json.loads(row[0])).scales()
    return scales


def _scaled(X: np.ndarray, scales: np.ndarray | None) -> np.ndarray:
    if scales is None:
        return np.asarray(X, np.float32)
    scaled: np.ndarray = (np.asarray(X, np.float64) * scales).astype(np.float32)
    return scaled


def rescale_space(
    conn: Connection, collection: str, kind: str, config_hash: str, scales: np.ndarray
) -> int:
    """Rewrite every embedding of (collection, kind, config hash) as its descriptor times
    ``scales`` and rebuild the space's HNSW index, in the caller's transaction; returns the
    rows rewritten (0 without :func:`has_embeddings` or without the space)."""
    if not has_embeddings(conn):
        return 0
    found = _space_row(conn, (collection, kind, config_hash))
    if found is None:
        return 0
    space_id, dim = found
    conn.exec_driver_sql("LOCK TABLE vectors.embeddings IN SHARE ROW EXCLUSIVE MODE")
    conn.exec_driver_sql(f"DROP INDEX IF EXISTS vectors.{index_name(space_id)}")
    conn.exec_driver_sql("DELETE FROM vectors.embeddings WHERE space_id = %s", (space_id,))
    rows = conn.exec_driver_sql(
        "SELECT id, vector FROM descriptors WHERE collection = %s AND kind = %s "
        "AND config_hash = %s ORDER BY id",
        (collection, kind, config_hash),
    ).all()
    if rows:
        ids = np.fromiter((int(r[0]) for r in rows), np.int64, len(rows))
        X = np.frombuffer(b"".join(bytes(r[1]) for r in rows), "<f4").reshape(len(rows), dim)
        _copy_rows(conn, space_id, ids, _scaled(X, scales))
    create_index(conn, space_id, dim, after_rows=True)
    return len(rows)


def _space_row(conn: Connection, key: tuple[str, str, str]) -> tuple[int, int] | None:
    got = conn.exec_driver_sql(SPACE_SQL, key).first()
    return None if got is None else (int(got[0]), int(got[1]))


def _check_dim(key: tuple[str, str, str], dim: int, stored: int) -> None:
    if dim != stored:
        raise RuntimeError(
            f"descriptors of {key[1]!r} in collection {key[0]!r} have {dim} values but the "
            f"pgvector space of that kind holds vectors of {stored}; the database is "
            "inconsistent: delete the meshes of one length or recompute them"
        )


def ensure_space(
    conn: Connection,
    collection: str,
    kind: str,
    config_hash: str,
    dim: int,
    *,
    build_index: bool = True,
) -> tuple[int, bool]:
    """The space of (``collection``, ``kind``, ``config_hash``) inside the caller's
    transaction, created with its HNSW index when missing; returns ``(space id, created)``.

    ``build_index=False`` leaves a new space without its index: the caller writes its rows and
    then calls :func:`create_index` in the same transaction. ``RuntimeError`` when the space
    holds vectors of another length.
    """
    key = (collection, kind, config_hash)
    found = _space_row(conn, key)
    if found is None:
        conn.exec_driver_sql("LOCK TABLE vectors.embeddings IN SHARE ROW EXCLUSIVE MODE")
        new = conn.exec_driver_sql(
            "INSERT INTO vectors.spaces (collection, kind, config_hash, dim) "
            "VALUES (%s, %s, %s, %s) ON CONFLICT DO NOTHING RETURNING id",
            (*key, int(dim)),
        ).first()
        if new is not None:
            if build_index:
                create_index(conn, int(new[0]), int(dim))
            return int(new[0]), True
        found = _space_row(conn, key)  # committed by another writer while this one waited
        assert found is not None  # the store never deletes a space
    _check_dim(key, int(dim), found[1])
    return found[0], False


def create_index(conn: Connection, space_id: int, dim: int, *, after_rows: bool = False) -> None:
    """Build the HNSW index of ``space_id`` and mark the space indexed. ``after_rows``: its rows
    are already written (a bulk load, the backfill): the planner's statistics are refreshed
    and the build gets more memory."""
    if after_rows:
        conn.exec_driver_sql("ANALYZE vectors.embeddings")
        conn.exec_driver_sql("SET LOCAL maintenance_work_mem = '2GB'")
        conn.exec_driver_sql("SET LOCAL max_parallel_maintenance_workers = 1")
    conn.exec_driver_sql(
        f"CREATE INDEX IF NOT EXISTS {index_name(space_id)} ON vectors.embeddings "
        f"USING hnsw ((embedding::vector({int(dim)})) vector_l2_ops) "
        f"WITH (m = {HNSW_M}, ef_construction = {HNSW_EF_CONSTRUCTION}) "
        f"WHERE space_id = {int(space_id)}"
    )
    conn.exec_driver_sql(
        "UPDATE vectors.spaces SET indexed = true WHERE id = %s AND NOT indexed", (space_id,)
    )


def write_embeddings(
    conn: Connection,
    mesh_id: str,
    config_hash: str,
    collection: str,
    vectors: dict[str, np.ndarray],
) -> None:
    """Upsert the embeddings of the descriptors of ``mesh_id`` just written (kind -> float32
    vector), in the caller's transaction. An engine not marked by :func:`enable` deletes them
    where the schema exists (the backfill of the next pgvector start-up writes them anew);
    nothing on a database without it."""
    if not vectors or not has_schema(conn):
        return
    if not has_embeddings(conn):
        conn.exec_driver_sql(
            "DELETE FROM vectors.embeddings e USING descriptors d WHERE e.descriptor_id = d.id "
            "AND d.mesh_id = %s AND d.config_hash = %s AND d.kind = ANY(%s)",
            (mesh_id, config_hash, list(vectors)),
        )
        return
    for kind, v in vectors.items():
        space_id, _created = ensure_space(conn, collection, kind, config_hash, int(v.size))
        v = _scaled(v, calibration_scales(conn, collection, kind, config_hash))
        conn.exec_driver_sql(
            "INSERT INTO vectors.embeddings (descriptor_id, space_id, embedding) "
            "SELECT d.id, %s, %s::vector FROM descriptors d "
            "WHERE d.mesh_id = %s AND d.kind = %s AND d.config_hash = %s "
            "ON CONFLICT (descriptor_id) DO UPDATE "
            "SET space_id = EXCLUDED.space_id, embedding = EXCLUDED.embedding",
            (space_id, vector_text(v), mesh_id, kind, config_hash),
        )


def _copy_rows(conn: Connection, space_id: int, ids: np.ndarray, X: np.ndarray) -> None:
    """Binary ``COPY`` of new embeddings: descriptor ``ids`` (n,) with rows of ``X`` (n, dim)."""
    n, dim = X.shape
    if n == 0:
        return
    tuple_t = np.dtype(
        [
            ("fields", ">i2"),
            ("l_id", ">i4"),
            ("id", ">i4"),
            ("l_space", ">i4"),
            ("space", ">i4"),
            ("l_vec", ">i4"),
            ("dim", ">i2"),
            ("unused", ">i2"),
            ("v", ">f4", (dim,)),
        ]
    )
    cur = conn.connection.cursor()
    try:
        with cur.copy(
            "COPY vectors.embeddings (descriptor_id, space_id, embedding) "
            "FROM STDIN (FORMAT BINARY)"
        ) as copy:
            copy.write(b"PGCOPY\n\xff\r\n\x00" + bytes(8))
            for a in range(0, n, COPY_CHUNK):
                t = np.zeros(min(COPY_CHUNK, n - a), tuple_t)
                t["fields"], t["l_id"], t["l_space"], t["space"] = 3, 4, 4, space_id
                t["l_vec"], t["dim"] = 4 + 4 * dim, dim
                t["id"] = ids[a : a + COPY_CHUNK]
                t["v"] = X[a : a + COPY_CHUNK]
                copy.write(t.tobytes())
            copy.write(b"\xff\xff")
    finally:
        cur.close()


def copy_embeddings(
    conn: Connection,
    collection: str,
    kind: str,
    config_hash: str,
    descriptor_ids: Iterable[int],
    vectors: np.ndarray,
) -> None:
    """Write the embeddings of new descriptor rows (``descriptor_ids``, with ``vectors``
    (n, dim) float32) by binary ``COPY`` in the caller's transaction; a new space gets its HNSW
    index after the rows. Nothing without :func:`has_embeddings`."""
    if not has_embeddings(conn):
        return
    X = _scaled(vectors, calibration_scales(conn, collection, kind, config_hash))
    ids = np.fromiter(descriptor_ids, np.int64, len(X))
    space_id, created = ensure_space(
        conn, collection, kind, config_hash, int(X.shape[1]), build_index=False
    )
    _copy_rows(conn, space_id, ids, X)
    if created:
        create_index(conn, space_id, int(X.shape[1]), after_rows=True)


_MISSING = (
    "FROM descriptors d WHERE NOT EXISTS "
    "(SELECT 1 FROM vectors.embeddings e WHERE e.descriptor_id = d.id)"
)


def _missing_groups(conn: Connection) -> list[Any]:
    """(collection, kind, config hash, min dim, max dim) of the descriptors lacking an
    embedding."""
    return list(
        conn.exec_driver_sql(
            f"SELECT d.collection, d.kind, d.config_hash, min(d.dim), max(d.dim) {_MISSING} "
            "GROUP BY d.collection, d.kind, d.config_hash"
        ).all()
    )


def _unindexed(conn: Connection) -> list[Any]:
    """(space id, dim) of the spaces lacking their HNSW index."""
    return list(
        conn.exec_driver_sql(
            "SELECT id, dim FROM vectors.spaces WHERE NOT indexed OR to_regclass("
            "'vectors.ix_embeddings_hnsw_' || id) IS NULL ORDER BY id"
        ).all()
    )


def backfill_embeddings(engine: Engine) -> int:
    """Copy every descriptor without an embedding into ``vectors.embeddings`` and build the
    missing space indexes, in one transaction (run after the migrations of a pgvector
    start-up); returns the number of rows copied. A no-op (one query) when nothing is missing,
    and without :func:`has_embeddings`."""
    with engine.connect() as conn:
        if not has_embeddings(conn):
            return 0
        if not _missing_groups(conn) and not _unindexed(conn):
            return 0
    copied = 0
    with engine.begin() as conn:
        # writers and other migrating processes queue behind this lock (as for a new space)
        conn.exec_driver_sql("LOCK TABLE vectors.embeddings IN SHARE ROW EXCLUSIVE MODE")
        for collection, kind, config_hash, lo, hi in _missing_groups(conn):
            if lo != hi:
                raise RuntimeError(
                    f"descriptors of {kind!r} in collection {collection!r} have lengths {lo} "
                    f"and {hi}; the database is inconsistent: delete the meshes of one length "
                    "or recompute them"
                )
            space_id, _created = ensure_space(
                conn, collection, kind, config_hash, int(lo), build_index=False
            )
            scales = calibration_scales(conn, collection, kind, config_hash)
            last = -1
            while True:
                rows = conn.exec_driver_sql(
                    f"SELECT d.id, d.vector {_MISSING} AND d.collection = %s AND d.kind = %s "
                    f"AND d.config_hash = %s AND d.id > %s ORDER BY d.id LIMIT {COPY_CHUNK}",
                    (collection, kind, config_hash, last),
                ).all()
                if not rows:
                    break
                ids = np.fromiter((int(r[0]) for r in rows), np.int64, len(rows))
                X = np.frombuffer(b"".join(bytes(r[1]) for r in rows), "<f4").reshape(len(rows), lo)
                _copy_rows(conn, space_id, ids, _scaled(X, scales))
                copied += len(rows)
                last = int(ids[-1])
        for space_id, dim in _unindexed(conn):
            create_index(conn, int(space_id), int(dim), after_rows=True)
    return copied
