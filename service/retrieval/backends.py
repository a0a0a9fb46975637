"""The neighbour index of a deployment, by the ``PHASEDNA_NEIGHBOR_BACKEND`` setting."""

from __future__ import annotations

from sqlalchemy import Engine

from service.retrieval.neighbors import NeighborIndex

__all__ = ["make_neighbor_index"]


def make_neighbor_index(
    engine: Engine, config_hash: str, backend: str = "exact", graph_dir: str | None = None
) -> NeighborIndex:
    """The index of ``backend``: ``"exact"`` (:class:`NeighborIndex`), ``"hnswlib"`` / ``"faiss"``
    (:class:`service.retrieval.approximate.ApproximateIndex`, an HNSW graph with exact re-rank,
    saved in ``graph_dir``, by default a folder beside an SQLite database file) or ``"pgvector"``
    (:class:`service.retrieval.pgvector.PgvectorIndex`, HNSW inside PostgreSQL)."""
    if backend == "exact":
        return NeighborIndex(engine, config_hash)
    if backend == "pgvector":
        from service.retrieval.pgvector import PgvectorIndex

        return PgvectorIndex(engine, config_hash)
    from service.retrieval.approximate import ApproximateIndex

    if graph_dir is None and engine.dialect.name == "sqlite":
        db = engine.url.database or ""
        if db and db != ":memory:" and "mode=memory" not in str(engine.url):
            graph_dir = db + ".graphs"
    return ApproximateIndex(engine, config_hash, library=backend, graph_dir=graph_dir)
