"""Nearest neighbours inside PostgreSQL: pgvector HNSW indexes that every API process shares.

The vectors live in ``vectors.embeddings`` (created by the start-up of this backend, after the
check that the server's pgvector runs: :mod:`service.store.pgvector_probe`), one row per
descriptor row, written by the store in the descriptors' own transaction (:mod:`service.store.embeddings`: the
job completion, batch indexing and bulk loads; a backfill after the migrations for rows written
before) and deleted with it by ``ON DELETE CASCADE``. So a committed descriptor is searchable at
once, a deleted mesh is gone from the index in its own transaction and is never answered, and a
recomputed descriptor answers with its new value. Each (collection, kind, config hash) is a
*space* (``vectors.spaces``) with its own partial HNSW index on ``embedding::vector(dim)``.

A query only reads: the space's id and length, then the candidates. It works on a read-only
connection (``phasedna query``, ``default_transaction_read_only``, a read replica) and costs the
same after a burst of writes as before it. It asks the index for ``k + 1 + overfetch``
candidates and re-ranks them exactly (float64) from the stored float32 descriptors, ties broken
by mesh id.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import Engine

from service.retrieval.matrix import scaled_rows
from service.retrieval.neighbors import Neighbor, NeighborIndex, check_length
from service.store.embeddings import SPACE_SQL, vector_text
from service.store.pgvector_probe import PgvectorUnavailable

#: Default ``hnsw.ef_search``: at 10^6 real descriptors (dim 100, the space index of degree 32,
#: build beam 200) recall@10 is 0.987 at 100 and 0.993 at 150, for about 1 ms more per query
#: (``bench/nn_scale.py --ef-search``).
EF_SEARCH = 150


class PgvectorIndex(NeighborIndex):
    """Nearest neighbours through pgvector HNSW indexes in the PostgreSQL database.

    Parameters
    ----------
    engine : sqlalchemy Engine
        A PostgreSQL engine whose database has the ``vectors`` schema (a migration with this
        backend creates it).
    config_hash : str
    ef_search : int
        Search beam width (``hnsw.ef_search``).
    overfetch : int
        Candidates fetched beyond ``k`` before the exact re-rank.
    """

    def __init__(
        self,
        engine: Engine,
        config_hash: str,
        ef_search: int = EF_SEARCH,
        overfetch: int = 16,
    ) -> None:
        if engine.dialect.name != "postgresql":
            raise PgvectorUnavailable(
                "neighbour backend 'pgvector' needs a PostgreSQL database; "
                f"PHASEDNA_DATABASE_URL names {engine.dialect.name}"
            )
        super().__init__(engine, config_hash)
        self.ef_search, self.overfetch = int(ef_search), int(overfetch)
        if self._fetch("SELECT to_regclass('vectors.embeddings')", ())[0][0] is None:
            raise PgvectorUnavailable(
                "neighbour backend 'pgvector' needs the vectors schema, which this database "
                "does not have yet: run `phasedna migrate` with PHASEDNA_NEIGHBOR_BACKEND=pgvector "
                "(it creates the schema with CREATE EXTENSION vector and copies the embeddings)"
            )

    def _prepare(self, conn: Any) -> None:
        cur = conn.cursor()
        try:
            cur.execute(f"SET hnsw.ef_search = {self.ef_search}")
            cur.execute("SET hnsw.iterative_scan = relaxed_order")
        finally:
            cur.close()

    def _space(self, collection: str, kind: str) -> tuple[int, int] | None:
        """``(space id, dim)`` of ``collection`` / ``kind``, None before its first vectors."""
        with self._lock:
            got = self._fetch(SPACE_SQL, (collection, kind, self.config_hash))
        return (int(got[0][0]), int(got[0][1])) if got else None

    # -- queries ----------------------------------------------------------------------------
    def vector_of(self, collection: str, kind: str, mesh_id: str) -> np.ndarray | None:
        """The stored vector of ``mesh_id`` (float32) in the collection's calibrated metric, or
        None if it has none."""
        with self._lock:
            scales = self.scales(collection, kind)
            got = self._fetch(
                "SELECT vector FROM descriptors WHERE mesh_id = %s AND kind = %s "
                "AND config_hash = %s AND collection = %s",
                (mesh_id, kind, self.config_hash, collection),
            )
        if not got:
            return None
        return scaled_rows(np.frombuffer(bytes(got[0][0]), "<f4")[None, :], scales)[0].copy()

    def dim(self, collection: str, kind: str) -> int | None:
        """Vector length of the space of ``kind`` in ``collection`` (None before its first)."""
        space = self._space(collection, kind)
        return None if space is None else space[1]

    def query(
        self, collection: str, kind: str, vector: np.ndarray, k: int, exclude: str | None = None
    ) -> list[Neighbor]:
        """Like :meth:`NeighborIndex.query` (ValueError for a vector of another length), from
        HNSW candidates re-ranked exactly."""
        space = self._space(collection, kind)
        q = np.asarray(vector, dtype=np.float32).ravel()
        if space is None or k <= 0:
            return []
        space_id, dim = space
        check_length(q.size, dim, collection, kind)
        limit = int(k) + 1 + self.overfetch
        with self._lock:
            scales = self.scales(collection, kind)
            got = self._fetch(
                "SELECT d.mesh_id, m.name, m.label, d.vector FROM "
                f"(SELECT descriptor_id, embedding::vector({dim}) <-> %s::vector({dim}) AS dist "
                f"FROM vectors.embeddings WHERE space_id = {space_id} "
                f"ORDER BY dist LIMIT {limit}) c "
                "JOIN descriptors d ON d.id = c.descriptor_id JOIN meshes m ON m.id = d.mesh_id",
                (vector_text(q),),
            )
        got = [r for r in got if r[0] != exclude]
        if not got:
            return []
        X = np.frombuffer(b"".join(bytes(r[3]) for r in got), "<f4").reshape(len(got), dim)
        X = scaled_rows(X, scales)  # the embeddings are calibrated, the descriptors raw
        diff = X.astype(np.float64) - q.astype(np.float64)
        d2 = np.einsum("ij,ij->i", diff, diff)
        order = np.lexsort((np.array([r[0] for r in got], dtype=str), d2))[: int(k)]
        return [Neighbor(got[j][0], got[j][1], got[j][2], float(np.sqrt(d2[j]))) for j in order]
