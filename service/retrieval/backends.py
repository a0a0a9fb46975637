"""The neighbour index of a deployment, by the ``PHASEDNA_NEIGHBOR_BACKEND`` setting.

The index belongs to retrieval and is made for an open store: a process passes
:func:`make_neighbor_index` to :class:`service.store.storage.Storage` (``index=``), which calls
it with itself once the database is open, and asks the index for its searches
(:func:`storage_with_index` opens a store so).
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine

from service.retrieval.neighbors import NeighborIndex
from service.settings import Settings
from service.store.storage import Storage

__all__ = ["index_folders", "make_neighbor_index", "storage_with_index"]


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


def make_neighbor_index(store: Storage) -> NeighborIndex:
    """The neighbour index of ``store``: over its engine and configuration, of the backend its
    settings name (``neighbor_backend``, ``index_dir``, ``hnsw_ef_search``).

    ``"exact"`` (:class:`NeighborIndex`), ``"hnswlib"`` / ``"faiss"``
    (:class:`service.retrieval.approximate.ApproximateIndex`, an HNSW graph with exact re-rank)
    or ``"pgvector"`` (:class:`service.retrieval.pgvector.PgvectorIndex`, HNSW inside
    PostgreSQL). Graphs and exact-matrix snapshots are saved in the folders of
    :func:`index_folders`. ``hnsw_ef_search`` is the search beam of the HNSW backends (None:
    each backend's default, chosen by ``bench/nn_scale.py``)."""
    engine, config_hash, settings = store.engine, store.config_hash, store.settings
    backend, ef_search = settings.neighbor_backend, settings.hnsw_ef_search
    graphs, snapshots = index_folders(engine, settings.index_dir)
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


def storage_with_index(
    settings: Settings, *, migrate: bool = False, read_only: bool = False
) -> Storage:
    """A :class:`~service.store.storage.Storage` of ``settings`` that searches through the
    index of its backend (:func:`make_neighbor_index`)."""
    return Storage(settings, migrate=migrate, read_only=read_only, index=make_neighbor_index)
