"""Bulk loading of finished descriptors: many meshes with one vector kind in one transaction.

For benchmarks and tests of the neighbour search at scale (10^4 .. 10^6 rows), where storing each
mesh through the upload and job path would take hours: rows are prepared as plain tuples up front
and go in with Core ``executemany`` batches (no ORM unit of work) in one transaction, as ``done``
meshes whose descriptors carry one new sequence number of the collection. On SQLite the load runs
with a large page cache (the index pages of a big batch stay in memory; restored afterwards).
In a process with the pgvector backend (PostgreSQL, the ``vectors`` schema) the embeddings are
written in the same transaction by binary ``COPY``, and a space the load creates gets its HNSW index
built after its rows (:func:`service.store.embeddings.copy_embeddings`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Connection, Engine
from sqlalchemy.types import TypeDecorator

from service.store.db import write_session
from service.store.embeddings import copy_embeddings, has_embeddings
from service.store.models import DONE, Blob, DescriptorRow, Mesh, utcnow
from service.store.rows import bump_collection, new_id

#: Rows per ``executemany`` batch.
BATCH = 20000

#: SQLite page cache during a load, KiB (negative ``cache_size``).
SQLITE_LOAD_CACHE_KIB = 256 * 1024


def bulk_add_descriptors(
    engine: Engine,
    config_hash: str,
    collection: str,
    kind: str,
    vectors: np.ndarray,
    names: Sequence[str] | None = None,
    labels: Sequence[str | None] | None = None,
) -> list[str]:
    """Store ``vectors`` (n, dim) as ``n`` finished meshes of ``collection``; returns their ids.

    Each mesh gets a tiny distinct blob (its name), no spectrum and no job; the collection's mesh
    counter grows by ``n`` in the same transaction. ``config_hash`` must already be recorded
    (``Storage`` does that on construction).
    """
    vecs = np.ascontiguousarray(vectors, dtype="<f4")
    n, dim = vecs.shape
    names = list(names) if names is not None else [f"bulk{i}" for i in range(n)]
    labels = list(labels) if labels is not None else [None] * n
    ids = [new_id() for _ in range(n)]
    now = utcnow()
    blob_t, mesh_t, desc_t = Blob.__table__, Mesh.__table__, DescriptorRow.__table__
    mesh_const = {
        "collection": collection,
        "format": "obj",
        "n_vertices": 0,
        "n_faces": 0,
        "genus": 0,
        "n_boundaries": 0,
        "n_components": 1,
        "euler_characteristic": 2,
        "area": 0.0,
        "status": DONE,
        "created_at": now,
        "updated_at": now,
    }
    desc_const = {
        "collection": collection,
        "kind": kind,
        "config_hash": config_hash,
        "dim": dim,
        "created_at": now,
        "updated_at": now,
    }
    with write_session(engine) as s:
        conn = s.connection()
        sqlite = conn.dialect.name == "sqlite"
        if sqlite:
            conn.exec_driver_sql(f"PRAGMA cache_size = -{SQLITE_LOAD_CACHE_KIB}")
        try:
            seq = bump_collection(s, collection, added_meshes=n)
            blobs = _Insert(conn, blob_t, ["sha256", "size_bytes", "data"], {"created_at": now})
            meshes = _Insert(
                conn, mesh_t, ["id", "name", "label", "sha256", "size_bytes"], mesh_const
            )
            rows = _Insert(conn, desc_t, ["mesh_id", "vector"], desc_const | {"seq": seq})
            for start in range(0, n, BATCH):
                stop = min(start + BATCH, n)
                data = [f"{collection}/{names[i]}/{ids[i]}".encode() for i in range(start, stop)]
                shas = [hashlib.sha256(d).hexdigest() for d in data]
                blobs.run([(h, len(d), d) for h, d in zip(shas, data, strict=True)])
                meshes.run(
                    [
                        (ids[i], names[i], labels[i], h, len(d))
                        for i, h, d in zip(range(start, stop), shas, data, strict=True)
                    ]
                )
                rows.run([(ids[i], vecs[i].tobytes()) for i in range(start, stop)])
            if has_embeddings(conn):
                _copy_embeddings(conn, config_hash, collection, kind, seq, ids, vecs)
        finally:
            if sqlite:
                conn.exec_driver_sql("PRAGMA cache_size = -2000")
    return ids


def _copy_embeddings(
    conn: Connection,
    config_hash: str,
    collection: str,
    kind: str,
    seq: int,
    mesh_ids: list[str],
    vecs: np.ndarray,
) -> None:
    """The embeddings of the descriptors just loaded (those stamped ``seq``), in ``mesh_ids``
    order."""
    row_of = {m: i for i, m in enumerate(mesh_ids)}
    found = conn.exec_driver_sql(
        "SELECT mesh_id, id FROM descriptors WHERE collection = %s AND kind = %s "
        "AND config_hash = %s AND seq = %s",
        (collection, kind, config_hash, seq),
    ).all()
    desc_ids = np.zeros(len(mesh_ids), np.int64)
    for mesh_id, desc_id in found:
        desc_ids[row_of[mesh_id]] = desc_id
    if len(found) != len(mesh_ids):
        raise RuntimeError(
            f"bulk load of {collection!r}: {len(found)} descriptor rows of "
            f"{len(mesh_ids)} found; the database is inconsistent"
        )
    copy_embeddings(conn, collection, kind, config_hash, desc_ids.tolist(), vecs)


class _Insert:
    """One prepared ``INSERT`` of ``table``: per-row ``columns`` passed as they are (ids, names,
    bytes, integers: the driver takes them directly) and ``constants`` converted once through
    their columns' bind processors (timestamps), then ``executemany`` on the driver."""

    def __init__(
        self, conn: Connection, table: Any, columns: list[str], constants: dict[str, Any]
    ) -> None:
        dialect = conn.dialect
        self.conn = conn
        self.constants = tuple(
            _bound(table.c[name].type, dialect, value) for name, value in constants.items()
        )
        names = [*columns, *constants]
        mark = "?" if dialect.paramstyle == "qmark" else "%s"
        self.sql = (
            f"INSERT INTO {table.name} ({', '.join(names)}) "
            f"VALUES ({', '.join([mark] * len(names))})"
        )

    def run(self, rows: list[tuple[Any, ...]]) -> None:
        """Insert ``rows`` (values of the per-row columns, in order)."""
        c = self.constants
        self.conn.exec_driver_sql(self.sql, [r + c for r in rows])


def _bound(type_: Any, dialect: Any, value: Any) -> Any:
    process = type_.dialect_impl(dialect).bind_processor(dialect)
    if isinstance(type_, TypeDecorator):
        value = type_.process_bind_param(value, dialect)
        impl = type_.impl_instance
        process = impl.dialect_impl(dialect).bind_processor(dialect)
    return process(value) if process is not None else value
