"""The neighbour index of a deployment, by the ``PHASEDNA_NEIGHBOR_BACKEND`` setting."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine

from service.retrieval.neighbors import NeighborIndex

__all__ = ["make_neighbor_index"]


def index_folders(engine: Engine, index_dir: str | None = None) -> tuple[str | None, str | None]:
    """(graph folder, snapshot folder) of a deployment: under ``index_dir`` when given, else
    beside an SQLite database file (``<db>.graphs``, ``<db>.matrices``); none for an in-memory
    database or PostgreSQL without ``index_dir``."""
    if index_dir is not None:
        return str(Path(index_dir) / "graphs"), str(Path(index_dir) / "matrices")
    if engine.dialect.name == "sqlite":
        db = engine.url.database or ""
        if db and db != ":memory:" and "mode=memory" not in str(engine.url):
            return db + ".graphs", db + ".matrices"
    return None, None


def make_neighbor_index(
    engine: Engine,
    config_hash: str,
    backend: str = "exact",
    index_dir: str | None = None,
    ef_search: int | None = None,
) -> NeighborIndex:
    """The index of ``backend``: ``"exact"`` (:class:`NeighborIndex`), ``"hnswlib"`` / ``"faiss"``
    (:class:`service.retrieval.approximate.ApproximateIndex`, an HNSW graph with exact re-rank)
    or ``"pgvector"`` (:class:`service.retrieval.pgvector.PgvectorIndex`, HNSW inside
    PostgreSQL). Graphs and exact-matrix snapshots are saved in the folders of
    :func:`index_folders`. ``ef_search`` is the search beam of the HNSW backends (None: each
    backend's default, chosen by ``bench/nn_scale.py``)."""
    graphs, snapshots = index_folders(engine, index_dir)
    if backend == "exact":
        return NeighborIndex(engine, config_hash, snapshot_dir=snapshots)
    if backend == "pgvector":
        from service.retrieval.pgvector import EF_SEARCH, PgvectorIndex

        return PgvectorIndex(
            engine, config_hash, ef_search=EF_SEARCH if ef_search is None else ef_search
        )
    from service.retrieval.approximate import ApproximateIndex, HnswParams

    return ApproximateIndex(
        engine,
        config_hash,
        library=backend,
        params=HnswParams() if ef_search is None else HnswParams(ef_search=ef_search),
        graph_dir=graphs,
        snapshot_dir=snapshots,
    )
