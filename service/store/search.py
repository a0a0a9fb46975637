"""Nearest-neighbour questions asked of the store, answered by the neighbour index it is given.

The index itself (exact matrices, HNSW graphs, pgvector) is :mod:`service.retrieval`: it reads
the store's descriptor rows and is made for a store by
:func:`service.retrieval.backends.make_neighbor_index`, which a process passes to
:class:`service.store.storage.Storage` as ``index=``. The store defines only what it asks of an
index (:class:`NeighborSearch`) and turns a question it cannot answer into a
:class:`~service.store.records.StorageError`: ``not_found``, ``not_ready``, ``unknown_kind``,
``invalid_request``, ``dimension_mismatch``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from service.store.descriptors import DescriptorRepository
from service.store.jobs import JobRepository
from service.store.meshes import MeshRepository
from service.store.models import DONE, FAILED
from service.store.records import (
    MeshRecord,
    Neighbor,
    StorageError,
    check_collection,
    check_k,
    invalid,
)

__all__ = ["NeighborSearch", "NoIndex", "Search"]


class NeighborSearch(Protocol):
    """What the store asks of a neighbour index
    (:class:`service.retrieval.neighbors.NeighborIndex` and its subclasses)."""

    def vector_of(self, collection: str, kind: str, mesh_id: str) -> np.ndarray | None:
        """The stored vector of ``mesh_id`` in the collection's searched metric, or None."""

    def query(
        self, collection: str, kind: str, vector: np.ndarray, k: int, exclude: str | None = None
    ) -> list[Neighbor]:
        """The ``k`` nearest stored vectors, nearest first; ValueError for a wrong length."""

    def calibrated(self, collection: str, kind: str, vector: np.ndarray) -> np.ndarray:
        """A raw query vector in the metric ``collection`` is searched in."""

    def close(self) -> None:
        """Give back what the index holds (connections; snapshots saved)."""


class NoIndex:
    """The index of a store opened without one: every search is a programming error."""

    def _refuse(self) -> RuntimeError:
        return RuntimeError(
            "this Storage was opened without a neighbour index: open it with "
            "index=service.retrieval.backends.make_neighbor_index to search"
        )

    def vector_of(self, collection: str, kind: str, mesh_id: str) -> np.ndarray | None:
        raise self._refuse()

    def query(
        self, collection: str, kind: str, vector: np.ndarray, k: int, exclude: str | None = None
    ) -> list[Neighbor]:
        raise self._refuse()

    def calibrated(self, collection: str, kind: str, vector: np.ndarray) -> np.ndarray:
        raise self._refuse()

    def close(self) -> None:
        """Nothing to give back."""


class Search:
    """The store's two searches over ``index``: from a stored mesh and from a query vector."""

    def __init__(
        self,
        index: NeighborSearch,
        meshes: MeshRepository,
        descriptors: DescriptorRepository,
        jobs: JobRepository,
    ) -> None:
        self.index = index
        self.meshes = meshes
        self.descriptors = descriptors
        self.jobs = jobs

    def neighbors(
        self, mesh_id: str, k: int, kind: str, record: MeshRecord | None = None
    ) -> list[Neighbor]:
        """The ``k`` meshes of the same collection nearest to ``mesh_id`` by ``kind``
        (:meth:`service.store.storage.Storage.neighbors`)."""
        k = check_k(k)
        mesh = record if record is not None and record.id == mesh_id else self.meshes.get(mesh_id)
        if mesh is None:
            raise StorageError("not_found", f"no mesh with id {mesh_id!r}", 404)
        vec = self.index.vector_of(mesh.collection, kind, mesh.id)
        if vec is None:
            raise self.missing(mesh, kind)
        return self.index.query(mesh.collection, kind, vec, k, exclude=mesh.id)

    def missing(self, mesh: MeshRecord, kind: str) -> StorageError:
        """Why ``mesh`` has no ``kind`` vector to search from: an unknown kind, a failed job, a
        descriptor of another configuration, or a computation not done yet."""
        kinds = self.descriptors.kinds(mesh.id)
        if kinds:
            return StorageError(
                "unknown_kind", f"unknown descriptor kind {kind!r}; available: {kinds}", 422
            )
        if mesh.status == FAILED:
            job = self.jobs.get(mesh.job_id) if mesh.job_id else None
            why = f" ({job.error_code}: {job.error_message})" if job else ""
            return StorageError(
                "not_ready", f"mesh {mesh.id} has no descriptors: its job failed{why}", 409
            )
        if mesh.status == DONE:
            return StorageError(
                "not_ready",
                f"mesh {mesh.id} has no descriptors under the current configuration; "
                "queue it again (requeue_missing)",
                409,
            )
        return StorageError(
            "not_ready",
            f"descriptors of mesh {mesh.id} are not computed yet (status {mesh.status}); "
            "retry when its job is done",
            409,
        )

    def search(self, vector: Any, k: int, kind: str, collection: str) -> list[Neighbor]:
        """The ``k`` meshes of ``collection`` nearest to a raw query ``vector`` of ``kind``,
        searched in the collection's calibrated metric
        (:meth:`service.store.storage.Storage.search`)."""
        k = check_k(k)
        check_collection(collection)
        q = np.asarray(vector, dtype=np.float64)
        if q.ndim != 1 or q.size == 0 or not np.all(np.isfinite(q)):
            raise invalid("the query vector must be a non-empty 1-D finite array")
        try:
            return self.index.query(collection, kind, self.index.calibrated(collection, kind, q), k)
        except ValueError as exc:
            raise StorageError("dimension_mismatch", str(exc), 422) from exc
