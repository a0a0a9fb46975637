"""Storage: one object in front of the store's repositories (meshes, jobs, descriptors and
spectra, collections and calibrations) and of the neighbour index a process gives it.

>>> from service.settings import Settings, load_config
>>> st = Storage(Settings(database_url="sqlite://", workers=0), migrate=True)
>>> st.list_meshes()
([], 0)

:class:`Storage` opens the database named by the settings and checks that its schema is current;
only ``migrate=True`` (the start-up of ``phasedna migrate``, ``serve``, ``index`` and ``worker``)
runs the migrations, and ``read_only=True`` (``phasedna query``) opens it for reading only. With
the pgvector backend every open first checks that the server's extension runs
(:class:`~service.store.pgvector_probe.PgvectorUnavailable` otherwise, one line). Each
public method is one short transaction, so a ``Storage`` can be shared by the threads of one
process; every process (API server, each worker) makes its own.

The searches (:meth:`Storage.neighbors`, :meth:`Storage.search`) ask the neighbour index passed
as ``index=`` (:func:`service.retrieval.backends.make_neighbor_index`, made for this store); a
store opened without one stores and reads but does not search. The repositories are
:mod:`~service.store.meshes`, :mod:`~service.store.jobs`, :mod:`~service.store.descriptors`,
:mod:`~service.store.collections`, the searches :mod:`~service.store.search`, the row writes
:mod:`~service.store.rows`; errors are :class:`~service.store.records.StorageError` (codes in
:mod:`service.store.records`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from service.settings import Settings, load_config
from service.store.calibrated_metric import Calibration
from service.store.collections import CollectionRepository
from service.store.db import SchemaError, check_schema, make_engine, open_pgvector, upgrade_database
from service.store.descriptors import DescriptorRepository
from service.store.jobs import JobRepository
from service.store.meshes import MeshRepository
from service.store.records import (
    FORMATS,
    TOPOLOGY_KEYS,
    JobRecord,
    MeshRecord,
    Neighbor,
    StorageError,
    check_collection,
    check_mesh_input,
)
from service.store.rows import ensure_config
from service.store.search import NeighborSearch, NoIndex, Search

__all__ = [
    "FORMATS",
    "IndexFactory",
    "JobRecord",
    "MeshRecord",
    "Neighbor",
    "SchemaError",
    "Storage",
    "StorageError",
    "TOPOLOGY_KEYS",
    "check_collection",
]

#: Makes the neighbour index of a store (given the store: its engine, configuration, settings).
IndexFactory = Callable[["Storage"], NeighborSearch]


class Storage:
    """Database access for the service.

    Parameters
    ----------
    settings : Settings
        ``database_url`` selects the database; ``descriptor_config`` the configuration whose
        descriptors are served (default: ``DescriptorConfig()``); ``neighbor_backend`` what the
        index factory builds.
    migrate : bool
        Bring the schema to the newest migration first (start-up only). Without it a database
        behind the code is refused with :class:`SchemaError`, naming ``phasedna migrate``.
    read_only : bool
        Open the database for reading only (no migration, no configuration row written); every
        write method then fails in the database.
    index : callable, optional
        Makes the neighbour index of this store once it is open
        (:func:`service.retrieval.backends.make_neighbor_index`); none: no search.
    """

    def __init__(
        self,
        settings: Settings,
        *,
        migrate: bool = False,
        read_only: bool = False,
        index: IndexFactory | None = None,
    ) -> None:
        if migrate and read_only:
            raise ValueError("a read-only Storage cannot migrate the database")
        self.settings = settings
        self.read_only = read_only
        self.engine = make_engine(settings.database_url, read_only=read_only)
        try:
            if migrate:
                upgrade_database(self.engine, neighbor_backend=settings.neighbor_backend)
            elif settings.neighbor_backend == "pgvector":
                open_pgvector(self.engine)  # the check, without migrating
            check_schema(self.engine)
        except BaseException:
            self.engine.dispose()
            raise
        self.config = load_config(settings)
        self.config_hash: str = self.config.config_hash
        if not read_only:
            ensure_config(
                self.engine, self.config_hash, str(self.config.version), self.config.to_json()
            )
        self.meshes = MeshRepository(self.engine, self.config_hash)
        self.jobs = JobRepository(self.engine, self.config_hash)
        self.descriptors = DescriptorRepository(self.engine, self.config)
        self.collection_rows = CollectionRepository(self.engine, self.config)
        self._search = Search(NoIndex(), self.meshes, self.descriptors, self.jobs)
        if index is not None:
            try:
                self._search.index = index(self)
            except BaseException:
                self.engine.dispose()
                raise

    @property
    def index(self) -> NeighborSearch:
        """The neighbour index the searches ask (:class:`~service.store.search.NoIndex` when
        the store was opened without one)."""
        return self._search.index

    @index.setter
    def index(self, index: NeighborSearch) -> None:
        self._search.index = index

    def close(self) -> None:
        """Release the index and the database connections."""
        self._search.index.close()
        self.engine.dispose()

    def __enter__(self) -> Storage:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- meshes (service.store.meshes) ---------------------------------------------------------
    def add_mesh(
        self,
        data: bytes,
        fmt: str,
        *,
        name: str,
        label: str | None = None,
        collection: str = "default",
        topology: dict[str, Any],
    ) -> tuple[MeshRecord, str, bool]:
        """Store an uploaded mesh and queue its computation, in one transaction.

        Equal bytes in the same collection are stored once: the existing record and its job are
        returned with ``created=False`` and no new job is queued. The bytes themselves are kept
        once per sha256 across collections.

        Parameters
        ----------
        data : bytes
            The file as uploaded (already validated by the loader).
        fmt : str
            Sniffed format (one of :data:`~service.store.records.FORMATS`).
        name, label, collection : str
            Display name, optional class label, collection name.
        topology : dict
            ``SurfaceMesh.topology()`` of the parsed mesh.

        Returns
        -------
        (MeshRecord, job_id, created)
        """
        return self.meshes.add(check_mesh_input(data, fmt, name, label, collection, topology))

    def get_mesh(self, mesh_id: str) -> MeshRecord | None:
        """The mesh with this id; None if absent or if ``mesh_id`` is not a valid id."""
        return self.meshes.get(mesh_id)

    def get_mesh_bytes(self, mesh_id: str) -> bytes | None:
        """The uploaded bytes of a mesh, or None."""
        return self.meshes.data(mesh_id)

    def list_meshes(
        self,
        collection: str | None = None,
        label: str | None = None,
        offset: int = 0,
        limit: int = 50,
    ) -> tuple[list[MeshRecord], int]:
        """A page of meshes (oldest first) and the total count matching the filters.

        Without a label filter the total is read from the collections' mesh counters.
        """
        return self.meshes.page(collection, label, offset, limit)

    def delete_mesh(self, mesh_id: str) -> bool:
        """Delete a mesh with its descriptors, spectra and jobs, and its bytes when no other
        mesh uses them. False if there was no such mesh."""
        return self.meshes.delete(mesh_id)

    # -- jobs (service.store.jobs) -------------------------------------------------------------
    def get_job(self, job_id: str) -> JobRecord | None:
        """The job with this id; None if absent or malformed."""
        return self.jobs.get(job_id)

    def job_counts(self) -> dict[str, int]:
        """Number of jobs per status: ``{"queued": .., "running": .., "done": .., "failed": ..}``."""
        return self.jobs.counts()

    def requeue_missing(self, collection: str | None = None) -> int:
        """Queue a job for every mesh that has no descriptors under the current configuration
        and no queued or running job (e.g. after the configuration changed, or to retry failed
        meshes). Returns the number of jobs queued."""
        return self.jobs.requeue_missing(collection)

    # -- descriptors and spectra (service.store.descriptors) -----------------------------------
    def get_descriptor(self, mesh_id: str, kind: str) -> tuple[np.ndarray, str] | None:
        """The float32 vector of ``kind`` for ``mesh_id`` under the current configuration, and
        that configuration's hash; None if not (yet) computed."""
        return self.descriptors.vector(mesh_id, kind)

    def descriptor_kinds(self, mesh_id: str) -> list[str]:
        """Kinds stored for ``mesh_id`` under the current configuration (sorted)."""
        return self.descriptors.kinds(mesh_id)

    def get_spectrum(self, mesh_id: str) -> dict[str, Any] | None:
        """``Descriptor.spectrum_json()`` of ``mesh_id`` under the current configuration."""
        return self.descriptors.spectrum(mesh_id)

    def count_descriptors(self, collection: str, kind: str) -> int:
        """How many meshes of ``collection`` have a ``kind`` descriptor of the current
        configuration (what a search there can find)."""
        return self.descriptors.count(collection, kind)

    def indexed_sha256s(self, collection: str) -> set[str]:
        """sha256 of the meshes of ``collection`` whose descriptors of every kind of the current
        configuration are stored (what a batch re-run can skip)."""
        return self.descriptors.indexed_sha256s(collection)

    def store_computed(
        self,
        data: bytes,
        fmt: str,
        *,
        name: str,
        label: str | None = None,
        collection: str = "default",
        topology: dict[str, Any],
        vectors: dict[str, Any],
        spectrum: dict[str, Any],
    ) -> tuple[MeshRecord, bool]:
        """Store a mesh together with descriptors computed outside the job queue (batch
        indexing), in one transaction.

        The mesh row is created as in :meth:`add_mesh` (or the existing row with the same bytes in
        ``collection`` is reused), its descriptors and spectrum under the current configuration
        are written (upserts, so storing twice leaves one row per kind), a ``done`` job records
        the computation, and queued jobs of the mesh under this configuration are closed as done
        since their result is now stored. A job a worker is running is left alone.

        Parameters
        ----------
        data, fmt, name, label, collection, topology
            As :meth:`add_mesh`.
        vectors : dict kind -> (dim,) float array
            ``Descriptor.vector(kind)`` for every kind of the configuration.
        spectrum : dict
            ``Descriptor.spectrum_json()``.

        Returns
        -------
        (MeshRecord, created)
            ``created`` is False when the mesh row already existed.
        """
        new = check_mesh_input(data, fmt, name, label, collection, topology)
        return self.descriptors.store_computed(new, vectors, spectrum)

    # -- nearest neighbours (service.store.search) ---------------------------------------------
    def neighbors(
        self, mesh_id: str, k: int, kind: str, record: MeshRecord | None = None
    ) -> list[Neighbor]:
        """The ``k`` meshes of the same collection nearest to ``mesh_id`` by ``kind`` descriptor
        (Euclidean), nearest first, the mesh itself excluded. ``record``: the mesh's record when
        the caller has just read it (saves reading it again; ignored if it is another mesh's).

        Raises
        ------
        StorageError
            ``not_found`` (no such mesh), ``not_ready`` (its descriptors are not computed, or
            its job failed), ``unknown_kind``, ``invalid_request`` (bad k).
        """
        return self._search.neighbors(mesh_id, k, kind, record)

    def search(self, vector: Any, k: int, kind: str, collection: str = "default") -> list[Neighbor]:
        """The ``k`` meshes of ``collection`` nearest to a query ``vector`` of ``kind``.

        Raises
        ------
        StorageError
            ``invalid_request`` (bad k, vector not 1-D finite), ``dimension_mismatch``.
        """
        return self._search.search(vector, k, kind, collection)

    # -- collections and calibrations (service.store.collections) ------------------------------
    def collections(self) -> list[tuple[str, int]]:
        """Every collection that holds meshes, with its number of meshes, by name."""
        return self.collection_rows.names()

    def calibrations(self, collection: str) -> list[Calibration]:
        """The calibration searched for each calibrated kind of ``collection`` (the identity
        where none is stored yet)."""
        return self.collection_rows.calibrations(collection)

    def calibrate(self, collection: str) -> list[Calibration]:
        """Measure the calibrations of ``collection`` again from its stored descriptors, frozen
        ones too, and freeze them (``phasedna calibrate``); indexes rebuild on their next
        query."""
        return self.collection_rows.calibrate(collection)
