"""Nearest neighbours inside PostgreSQL: pgvector HNSW indexes that every API process shares.

The vectors live in ``vectors.embeddings`` (migration ``0004``), one row per descriptor
row, deleted with it by ``ON DELETE CASCADE``: a deleted mesh is gone from the index in the same
transaction and is never answered. Each (collection, kind, config hash) is a *space*
(``vectors.spaces``) with its own partial HNSW index on ``embedding::vector(dim)``.

The store's write path is not touched: the embeddings follow the descriptors by ``seq``. Before a
query the collection's counter (one primary-key row) is compared with the space's; when
descriptors were written since, the new rows are copied over (binary ``COPY``) in a transaction
that holds the space's row lock (``SELECT ... FOR UPDATE``), so processes syncing at once queue
instead of copying twice, and every query reflects every committed write. The first sync of a
space copies all its rows and then builds the space's HNSW index (faster than inserting into a
graph row by row); later rows are inserted into the existing index.

A query asks the index for ``k + 1 + overfetch`` candidates and re-ranks them exactly (float64)
from the stored float32 descriptors, ties broken by mesh id.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Engine

from service.retrieval.neighbors import Neighbor, NeighborIndex

#: Rows per chunk of the binary COPY of a sync.
_COPY_CHUNK = 50_000


class PgvectorIndex(NeighborIndex):
    """Nearest neighbours through pgvector HNSW indexes in the PostgreSQL database.

    Parameters
    ----------
    engine : sqlalchemy Engine
        A PostgreSQL engine whose database has the ``0004`` migration.
    config_hash : str
    m, ef_construction : int
        HNSW graph degree and build beam width of the indexes this index creates.
    ef_search : int
        Search beam width (``hnsw.ef_search``).
    overfetch : int
        Candidates fetched beyond ``k`` before the exact re-rank.
    """

    def __init__(
        self,
        engine: Engine,
        config_hash: str,
        m: int = 16,
        ef_construction: int = 100,
        ef_search: int = 100,
        overfetch: int = 16,
    ) -> None:
        if engine.dialect.name != "postgresql":
            raise RuntimeError(
                "neighbour backend 'pgvector' needs a PostgreSQL database; "
                f"PHASEDNA_DATABASE_URL names {engine.dialect.name}"
            )
        super().__init__(engine, config_hash)
        self.m, self.ef_construction = int(m), int(ef_construction)
        self.ef_search, self.overfetch = int(ef_search), int(overfetch)
        if self._fetch("SELECT to_regclass('vectors.embeddings')", ())[0][0] is None:
            raise RuntimeError(
                "neighbour backend 'pgvector' needs the pgvector extension on the server "
                "(CREATE EXTENSION vector) and the 0004 migration"
            )
        #: Counters for tests: syncs that copied rows, HNSW indexes built.
        self.syncs = 0
        self.index_builds = 0

    def _prepare(self, conn: Any) -> None:
        cur = conn.cursor()
        try:
            cur.execute(f"SET hnsw.ef_search = {self.ef_search}")
            cur.execute("SET hnsw.iterative_scan = relaxed_order")
        finally:
            cur.close()

    # -- keeping the embeddings in step with the descriptors -----------------------------------
    def _space(self, collection: str, kind: str) -> tuple[int, int, int] | None:
        got = self._fetch(
            "SELECT id, dim, seq FROM vectors.spaces "
            "WHERE collection = %s AND kind = %s AND config_hash = %s",
            (collection, kind, self.config_hash),
        )
        return (int(got[0][0]), int(got[0][1]), int(got[0][2])) if got else None

    def sync(self, collection: str, kind: str) -> tuple[int, int] | None:
        """Bring the space of ``collection`` / ``kind`` up to the collection's committed writes;
        returns ``(space id, dim)``, None while it holds no descriptors."""
        with self._lock:
            seq, _generation = self.state(collection)
            space = self._space(collection, kind)
            if space is not None and space[2] >= seq:
                return space[0], space[1]
            return self._copy_new_rows(collection, kind, seq)

    def _copy_new_rows(self, collection: str, kind: str, seq: int) -> tuple[int, int] | None:
        key = (collection, kind, self.config_hash)
        raw = self.engine.raw_connection()
        try:
            cur = raw.cursor()
            cur.execute(
                "SELECT dim FROM descriptors WHERE collection = %s AND kind = %s "
                "AND config_hash = %s LIMIT 1",
                key,
            )
            first = cur.fetchone()
            if first is None:
                raw.rollback()
                return None
            cur.execute(
                "INSERT INTO vectors.spaces (collection, kind, config_hash, dim) "
                "VALUES (%s, %s, %s, %s) ON CONFLICT DO NOTHING",
                (*key, int(first[0])),
            )
            cur.execute(
                "SELECT id, dim, seq, indexed FROM vectors.spaces WHERE collection = %s "
                "AND kind = %s AND config_hash = %s FOR UPDATE",
                key,
            )
            locked = cur.fetchone()
            assert locked is not None  # inserted just above, never deleted here
            space_id, dim, done, indexed = locked
            if done < seq:  # not copied by another process while this one waited for the lock
                cur.execute(
                    "SELECT id, vector, dim FROM descriptors WHERE collection = %s AND kind = %s "
                    "AND config_hash = %s AND seq > %s",
                    (*key, done),
                )
                rows = cur.fetchall()
                if any(int(r[2]) != dim for r in rows):
                    raise RuntimeError(
                        f"descriptors of {kind!r} in {collection!r} have different lengths; "
                        "the database is inconsistent"
                    )
                self._copy(cur, rows, space_id, dim, fresh=done < 0)
                cur.execute("UPDATE vectors.spaces SET seq = %s WHERE id = %s", (seq, space_id))
                self.syncs += 1
            if not indexed:
                cur.execute("ANALYZE vectors.embeddings")  # the planner then uses the index
                cur.execute("SET LOCAL maintenance_work_mem = '2GB'")
                cur.execute("SET LOCAL max_parallel_maintenance_workers = 1")
                cur.execute(
                    f"CREATE INDEX IF NOT EXISTS ix_embeddings_hnsw_{int(space_id)} "
                    f"ON vectors.embeddings USING hnsw ((embedding::vector({int(dim)})) "
                    f"vector_l2_ops) WITH (m = {self.m}, ef_construction = "
                    f"{self.ef_construction}) WHERE space_id = {int(space_id)}"
                )
                cur.execute("UPDATE vectors.spaces SET indexed = true WHERE id = %s", (space_id,))
                self.index_builds += 1
            raw.commit()
            return int(space_id), int(dim)
        except BaseException:
            raw.rollback()
            raise
        finally:
            raw.close()

    @staticmethod
    def _copy(cur: Any, rows: Sequence[Any], space_id: int, dim: int, fresh: bool) -> None:
        """Write ``rows`` (descriptor id, float32 blob, dim) as embeddings of ``space_id``."""
        if not rows:
            return
        target = "vectors.embeddings"
        if not fresh:  # rows may replace earlier ones (recomputed descriptors): via a temp table
            cur.execute(
                "CREATE TEMP TABLE IF NOT EXISTS new_embeddings "
                "(LIKE vectors.embeddings) ON COMMIT DELETE ROWS"
            )
            target = "new_embeddings"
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
        with cur.copy(
            f"COPY {target} (descriptor_id, space_id, embedding) FROM STDIN (FORMAT BINARY)"
        ) as copy:
            copy.write(b"PGCOPY\n\xff\r\n\x00" + bytes(8))
            for a in range(0, len(rows), _COPY_CHUNK):
                chunk = rows[a : a + _COPY_CHUNK]
                t = np.zeros(len(chunk), tuple_t)
                t["fields"], t["l_id"], t["l_space"], t["space"] = 3, 4, 4, space_id
                t["l_vec"], t["dim"] = 4 + 4 * dim, dim
                t["id"] = np.fromiter((int(r[0]) for r in chunk), np.int64, len(chunk))
                t["v"] = np.frombuffer(b"".join(bytes(r[1]) for r in chunk), "<f4").reshape(
                    len(chunk), dim
                )
                copy.write(t.tobytes())
            copy.write(b"\xff\xff")
        if not fresh:
            cur.execute(
                "INSERT INTO vectors.embeddings SELECT * FROM new_embeddings "
                "ON CONFLICT (descriptor_id) DO UPDATE SET embedding = EXCLUDED.embedding"
            )

    # -- queries ----------------------------------------------------------------------------
    def vector_of(self, collection: str, kind: str, mesh_id: str) -> np.ndarray | None:
        """The stored vector of ``mesh_id`` (float32), or None if it has none."""
        with self._lock:
            got = self._fetch(
                "SELECT vector FROM descriptors WHERE mesh_id = %s AND kind = %s "
                "AND config_hash = %s AND collection = %s",
                (mesh_id, kind, self.config_hash, collection),
            )
        return np.frombuffer(bytes(got[0][0]), "<f4").copy() if got else None

    def dim(self, collection: str, kind: str) -> int | None:
        """Vector length of ``kind`` in ``collection``, None while it holds no vectors."""
        space = self.sync(collection, kind)
        return None if space is None else space[1]

    def query(
        self,
        collection: str,
        kind: str,
        vector: np.ndarray,
        k: int,
        exclude: str | None = None,
    ) -> list[Neighbor]:
        """The ``k`` stored vectors nearest to ``vector`` (HNSW candidates, exact re-rank).

        Raises
        ------
        ValueError
            If the vector length differs from the stored vectors' length.
        """
        space = self.sync(collection, kind)
        q = np.asarray(vector, dtype=np.float32).ravel()
        if space is None or k <= 0:
            return []
        space_id, dim = space
        if q.size != dim:
            raise ValueError(
                f"query vector has {q.size} values but {kind!r} descriptors in collection "
                f"{collection!r} have {dim}; compute the query with the same configuration"
            )
        text = "[" + ",".join(repr(x) for x in q.astype(np.float64).tolist()) + "]"
        limit = int(k) + 1 + self.overfetch
        with self._lock:
            got = self._fetch(
                "SELECT d.mesh_id, m.name, m.label, d.vector FROM "
                f"(SELECT descriptor_id, embedding::vector({dim}) <-> %s::vector({dim}) AS dist "
                f"FROM vectors.embeddings WHERE space_id = {space_id} "
                f"ORDER BY dist LIMIT {limit}) c "
                "JOIN descriptors d ON d.id = c.descriptor_id JOIN meshes m ON m.id = d.mesh_id",
                (text,),
            )
        got = [r for r in got if r[0] != exclude]
        if not got:
            return []
        X = np.frombuffer(b"".join(bytes(r[3]) for r in got), "<f4").reshape(len(got), dim)
        diff = X.astype(np.float64) - q.astype(np.float64)
        d2 = np.einsum("ij,ij->i", diff, diff)
        order = np.lexsort((np.array([r[0] for r in got], dtype=str), d2))[: int(k)]
        return [Neighbor(got[j][0], got[j][1], got[j][2], float(np.sqrt(d2[j]))) for j in order]
