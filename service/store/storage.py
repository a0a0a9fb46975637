"""Storage: meshes, descriptors, spectra, jobs and nearest neighbours behind one object.

>>> from service.settings import Settings
>>> st = Storage(Settings(database_url="sqlite://", workers=0), migrate=True)
>>> st.list_meshes()
([], 0)

:class:`Storage` opens the database named by the settings and checks that its schema is current;
only ``migrate=True`` (the start-up of ``phasedna migrate``, ``serve``, ``index`` and ``worker``)
runs the migrations, and ``read_only=True`` (``phasedna query``) opens it for reading only. With
the pgvector backend every open first checks that the server's extension runs
(:class:`~service.store.pgvector_probe.PgvectorUnavailable` otherwise, one line). Each
public method is one short transaction, so a ``Storage`` can be shared by the threads of one
process; every process (API server, each worker) makes its own. The rows themselves are written
by :mod:`service.store.rows`.

Errors the API maps to responses are :class:`StorageError` with a stable ``code`` and an HTTP
``status``: ``not_found`` (404), ``not_ready`` (409: descriptors not computed yet or the job
failed), ``unknown_kind`` (422), ``dimension_mismatch`` (422), ``invalid_request`` (422).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import delete, exists, func, select, update
from sqlalchemy.orm import Session

from service.ingest.topology import TOPOLOGY_KEYS, topology_dict
from service.limits import (
    COLLECTION_RULE,
    MAX_NEIGHBORS,
    MAX_PAGE,
    NAME_MAX_LEN,
    is_valid_collection,
    is_valid_id,
)
from service.retrieval.backends import make_neighbor_index
from service.retrieval.calibration import Calibration
from service.retrieval.neighbors import Neighbor
from service.settings import Settings, load_config
from service.store.calibrations import (
    refresh_after_write,
    refresh_calibrations,
    stored_calibrations,
)
from service.store.db import (
    SchemaError,
    check_schema,
    make_engine,
    open_pgvector,
    read_session,
    upgrade_database,
    write_session,
)
from service.store.models import (
    DONE,
    FAILED,
    QUEUED,
    RUNNING,
    Blob,
    CollectionState,
    DescriptorRow,
    Job,
    Mesh,
    SpectrumRow,
    utcnow,
)
from service.store.rows import (
    bump_collection,
    count_by_status,
    count_meshes,
    enqueue,
    ensure_config,
    insert_mesh,
    new_id,
    prepare_vectors,
    retry_conflicts,
    spectrum_text,
    write_results,
)

__all__ = [
    "JobRecord",
    "MeshRecord",
    "Neighbor",
    "SchemaError",
    "Storage",
    "StorageError",
    "TOPOLOGY_KEYS",
]

FORMATS = ("obj", "ply", "stl", "off", "medit", "gmsh", "vtk")
#: Kept names of :data:`service.limits.MAX_NEIGHBORS` and :data:`service.limits.MAX_PAGE`.
MAX_K = MAX_NEIGHBORS
MAX_LIST = MAX_PAGE


class StorageError(Exception):
    """A request the storage cannot serve.

    Attributes
    ----------
    code : str
        Stable machine-readable code (see the module docstring).
    message : str
        What went wrong and what to do.
    status : int
        Suggested HTTP status.
    """

    def __init__(self, code: str, message: str, status: int) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = status

    def __repr__(self) -> str:
        return f"StorageError({self.code!r}, {self.message!r}, {self.status})"


@dataclass(frozen=True)
class MeshRecord:
    """A stored mesh (metadata only; the bytes are in :meth:`Storage.get_mesh_bytes`)."""

    id: str
    name: str
    label: str | None
    collection: str
    sha256: str
    format: str
    size_bytes: int
    created_at: str
    status: str
    topology: dict[str, Any]
    job_id: str | None
    #: What the loader repaired (name -> count, :data:`service.ingest.topology_repair.REPAIR_NAMES`).
    repairs: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class JobRecord:
    """A computation job."""

    id: str
    mesh_id: str
    status: str
    attempts: int
    error_code: str | None
    error_message: str | None
    created_at: str
    updated_at: str


def _iso(t: datetime) -> str:
    return t.isoformat()


def _latest_job_id() -> Any:
    return (
        select(Job.id)
        .where(Job.mesh_id == Mesh.id)
        .order_by(Job.created_at.desc(), Job.id.desc())
        .limit(1)
        .correlate(Mesh)
        .scalar_subquery()
    )


def _latest_job_ids(s: Session, mesh_ids: list[str]) -> dict[str, str]:
    """Mesh id -> id of its latest job, for the meshes of one page (one indexed query)."""
    if not mesh_ids:
        return {}
    got = s.execute(
        select(Job.mesh_id, Job.id)
        .where(Job.mesh_id.in_(mesh_ids))
        .order_by(Job.mesh_id, Job.created_at.desc(), Job.id.desc())
    ).all()
    latest: dict[str, str] = {}
    for mesh_id, job_id in got:
        latest.setdefault(mesh_id, job_id)
    return latest


def _mesh_record(m: Mesh, job_id: str | None) -> MeshRecord:
    return MeshRecord(
        id=m.id,
        name=m.name,
        label=m.label,
        collection=m.collection,
        sha256=m.sha256,
        format=m.format,
        size_bytes=int(m.size_bytes),
        created_at=_iso(m.created_at),
        status=m.status,
        topology=topology_dict(m),
        job_id=job_id,
        repairs=json.loads(m.repairs) if m.repairs else {},
    )


def _job_record(j: Job) -> JobRecord:
    return JobRecord(
        id=j.id,
        mesh_id=j.mesh_id,
        status=j.status,
        attempts=int(j.attempts),
        error_code=j.error_code,
        error_message=j.error_message,
        created_at=_iso(j.created_at),
        updated_at=_iso(j.updated_at),
    )


def _check_text(field: str, value: Any, limit: int, optional: bool = False) -> str | None:
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value.strip():
        raise StorageError("invalid_request", f"{field} must be a non-empty string", 422)
    if len(value) > limit:
        raise StorageError(
            "invalid_request", f"{field} must be at most {limit} characters (got {len(value)})", 422
        )
    bad = next((i for i, c in enumerate(value) if not c.isprintable()), None)
    if bad is not None:
        raise StorageError(
            "invalid_request",
            f"{field} contains the control or non-printable character U+{ord(value[bad]):04X} "
            f"at position {bad}; use printable characters only",
            422,
        )
    return value


def check_collection(collection: Any) -> str:
    """Validate a collection name (:data:`service.limits.COLLECTION_RULE`)."""
    if not is_valid_collection(collection):
        raise StorageError(
            "invalid_request", f"collection {collection!r} is not valid: use {COLLECTION_RULE}", 422
        )
    return str(collection)


def _check_topology(topology: Any) -> dict[str, Any]:
    if not isinstance(topology, dict):
        raise StorageError("invalid_request", "topology must be a dict", 422)
    missing = [k for k in TOPOLOGY_KEYS if k not in topology]
    if missing:
        raise StorageError(
            "invalid_request", f"topology lacks {missing}; give SurfaceMesh.topology()", 422
        )
    out: dict[str, Any] = {k: int(topology[k]) for k in TOPOLOGY_KEYS if k != "area"}
    area = float(topology["area"])
    if not np.isfinite(area) or area <= 0:
        raise StorageError("invalid_request", f"topology area {area} must be positive", 422)
    out["area"] = area
    repairs = topology.get("repairs") or {}
    if not isinstance(repairs, dict) or not all(
        isinstance(k, str) and isinstance(n, int) and n >= 0 for k, n in repairs.items()
    ):
        raise StorageError(
            "invalid_request", f"topology repairs must map names to counts, got {repairs!r}", 422
        )
    if "repairs" in topology:
        out["repairs"] = json.dumps(repairs)
    return out


def _check_mesh_input(
    data: Any, fmt: Any, name: Any, label: Any, collection: Any, topology: Any
) -> tuple[bytes, str, str | None, str, dict[str, Any]]:
    """Validate the arguments describing a new mesh (as :meth:`Storage.add_mesh` takes them).

    Returns ``(data, name, label, collection, topology)`` normalised; raises
    :class:`StorageError` ``invalid_request`` (422) naming the bad argument.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) == 0:
        raise StorageError("invalid_request", "mesh data must be non-empty bytes", 422)
    data = bytes(data)
    if fmt not in FORMATS:
        raise StorageError("invalid_request", f"format {fmt!r} is not one of {FORMATS}", 422)
    name = _check_text("name", name, NAME_MAX_LEN)
    label = _check_text("label", label, NAME_MAX_LEN, optional=True)
    collection = check_collection(collection)
    topo = _check_topology(topology)
    return data, name, label, collection, topo  # type: ignore[return-value]


class Storage:
    """Database access for the service.

    Parameters
    ----------
    settings : Settings
        ``database_url`` selects the database; ``descriptor_config`` the configuration whose
        descriptors are served (default: ``DescriptorConfig()``); ``max_attempts`` bounds retries.
    migrate : bool
        Bring the schema to the newest migration first (start-up only). Without it a database
        behind the code is refused with :class:`SchemaError`, naming ``phasedna migrate``.
    read_only : bool
        Open the database for reading only (no migration, no configuration row written); every
        write method then fails in the database.
    """

    def __init__(
        self, settings: Settings, *, migrate: bool = False, read_only: bool = False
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
        self.index = make_neighbor_index(
            self.engine,
            self.config_hash,
            settings.neighbor_backend,
            index_dir=settings.index_dir,
            ef_search=settings.hnsw_ef_search,
        )

    def close(self) -> None:
        """Release the database connections."""
        self.index.close()
        self.engine.dispose()

    def __enter__(self) -> Storage:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- meshes ------------------------------------------------------------------------------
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
        fmt : {"obj", "ply", "stl", "off"}
            Sniffed format.
        name, label, collection : str
            Display name, optional class label, collection name.
        topology : dict
            ``SurfaceMesh.topology()`` of the parsed mesh.

        Returns
        -------
        (MeshRecord, job_id, created)
        """
        data, name, label, collection, topo = _check_mesh_input(
            data, fmt, name, label, collection, topology
        )
        sha = hashlib.sha256(data).hexdigest()

        def tx() -> tuple[MeshRecord, str, bool]:
            now = utcnow()
            with write_session(self.engine) as s:
                found = s.execute(
                    select(Mesh, _latest_job_id()).where(
                        Mesh.collection == collection, Mesh.sha256 == sha
                    )
                ).first()
                if found is not None:
                    mesh, job_id = found
                    return _mesh_record(mesh, job_id), job_id, False
                mesh = insert_mesh(s, data, sha, fmt, name, label, collection, topo, QUEUED, now)
                job_id = enqueue(s, mesh.id, self.config_hash)
                return _mesh_record(mesh, job_id), job_id, True

        return retry_conflicts(tx)

    def get_mesh(self, mesh_id: str) -> MeshRecord | None:
        """The mesh with this id; None if absent or if ``mesh_id`` is not a valid id."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            found = s.execute(select(Mesh, _latest_job_id()).where(Mesh.id == mesh_id)).first()
            return None if found is None else _mesh_record(found[0], found[1])

    def get_mesh_bytes(self, mesh_id: str) -> bytes | None:
        """The uploaded bytes of a mesh, or None."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            data = s.execute(
                select(Blob.data).join(Mesh, Mesh.sha256 == Blob.sha256).where(Mesh.id == mesh_id)
            ).scalar_one_or_none()
            return None if data is None else bytes(data)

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
        if not isinstance(offset, int) or offset < 0:
            raise StorageError("invalid_request", f"offset {offset!r} must be >= 0", 422)
        if not isinstance(limit, int) or not 1 <= limit <= MAX_LIST:
            raise StorageError(
                "invalid_request", f"limit {limit!r} must be between 1 and {MAX_LIST}", 422
            )
        conds = []
        if collection is not None:
            conds.append(Mesh.collection == collection)
        if label is not None:
            conds.append(Mesh.label == label)
        with read_session(self.engine) as s:
            if label is None:
                total = count_meshes(s, collection)
            else:
                total = int(
                    s.execute(select(func.count()).select_from(Mesh).where(*conds)).scalar_one()
                )
            # the page alone first: a per-row subquery here would also run for every row the
            # offset skips (PostgreSQL computes the select list below the limit)
            page = (
                s.execute(
                    select(Mesh)
                    .where(*conds)
                    .order_by(Mesh.created_at, Mesh.id)
                    .offset(offset)
                    .limit(limit)
                )
                .scalars()
                .all()
            )
            latest = _latest_job_ids(s, [m.id for m in page])
        return [_mesh_record(m, latest.get(m.id)) for m in page], total

    def collections(self) -> list[tuple[str, int]]:
        """Every collection that holds meshes, with its number of meshes, by name."""
        with read_session(self.engine) as s:
            rows = s.execute(
                select(CollectionState.collection, CollectionState.n_meshes)
                .where(CollectionState.n_meshes > 0)
                .order_by(CollectionState.collection)
            ).all()
        return [(str(name), int(n)) for name, n in rows]

    def delete_mesh(self, mesh_id: str) -> bool:
        """Delete a mesh with its descriptors, spectra and jobs, and its bytes when no other
        mesh uses them. False if there was no such mesh."""
        if not is_valid_id(mesh_id):
            return False

        def tx() -> bool:
            with write_session(self.engine) as s:
                found = s.execute(
                    select(Mesh.sha256, Mesh.collection).where(Mesh.id == mesh_id)
                ).first()
                if found is None:
                    return False
                sha, collection = found
                # descriptors, spectra and jobs go by ON DELETE CASCADE; a racing delete that
                # committed first (PostgreSQL's READ COMMITTED) leaves nothing to delete here
                if s.execute(delete(Mesh).where(Mesh.id == mesh_id)).rowcount != 1:  # type: ignore[attr-defined]
                    return False
                s.execute(
                    delete(Blob).where(Blob.sha256 == sha, ~exists().where(Mesh.sha256 == sha))
                )
                bump_collection(s, collection, deleted=True, added_meshes=-1)
                return True

        return retry_conflicts(tx)

    # -- jobs ----------------------------------------------------------------------------------
    def get_job(self, job_id: str) -> JobRecord | None:
        """The job with this id; None if absent or malformed."""
        if not is_valid_id(job_id):
            return None
        with read_session(self.engine) as s:
            job = s.get(Job, job_id)
            return None if job is None else _job_record(job)

    def job_counts(self) -> dict[str, int]:
        """Number of jobs per status: ``{"queued": .., "running": .., "done": .., "failed": ..}``."""
        return count_by_status(self.engine)

    def requeue_missing(self, collection: str | None = None) -> int:
        """Queue a job for every mesh that has no descriptors under the current configuration
        and no queued or running job (e.g. after the configuration changed, or to retry failed
        meshes). Returns the number of jobs queued."""
        have = select(DescriptorRow.mesh_id).where(DescriptorRow.config_hash == self.config_hash)
        pending = select(Job.mesh_id).where(
            Job.config_hash == self.config_hash, Job.status.in_(("queued", "running"))
        )

        def tx() -> int:
            with write_session(self.engine) as s:
                q = select(Mesh.id).where(Mesh.id.not_in(have), Mesh.id.not_in(pending))
                if collection is not None:
                    q = q.where(Mesh.collection == collection)
                ids = list(s.execute(q).scalars())
                for mesh_id in ids:
                    enqueue(s, mesh_id, self.config_hash)
                    s.execute(
                        update(Mesh)
                        .where(Mesh.id == mesh_id)
                        .values(status=QUEUED, updated_at=utcnow())
                    )
                return len(ids)

        return retry_conflicts(tx)

    # -- descriptors ---------------------------------------------------------------------------
    def get_descriptor(self, mesh_id: str, kind: str) -> tuple[np.ndarray, str] | None:
        """The float32 vector of ``kind`` for ``mesh_id`` under the current configuration, and
        that configuration's hash; None if not (yet) computed."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            row = s.execute(
                select(DescriptorRow.vector, DescriptorRow.dim).where(
                    DescriptorRow.mesh_id == mesh_id,
                    DescriptorRow.kind == kind,
                    DescriptorRow.config_hash == self.config_hash,
                )
            ).first()
        if row is None:
            return None
        vec = np.frombuffer(bytes(row[0]), dtype="<f4").astype(np.float32)
        if vec.size != int(row[1]):
            raise RuntimeError(f"descriptor {kind!r} of {mesh_id} is corrupt")
        return vec, self.config_hash

    def descriptor_kinds(self, mesh_id: str) -> list[str]:
        """Kinds stored for ``mesh_id`` under the current configuration (sorted)."""
        if not is_valid_id(mesh_id):
            return []
        with read_session(self.engine) as s:
            return sorted(
                s.execute(
                    select(DescriptorRow.kind).where(
                        DescriptorRow.mesh_id == mesh_id,
                        DescriptorRow.config_hash == self.config_hash,
                    )
                ).scalars()
            )

    def get_spectrum(self, mesh_id: str) -> dict[str, Any] | None:
        """``Descriptor.spectrum_json()`` of ``mesh_id`` under the current configuration."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            text = s.execute(
                select(SpectrumRow.data).where(
                    SpectrumRow.mesh_id == mesh_id, SpectrumRow.config_hash == self.config_hash
                )
            ).scalar_one_or_none()
        return None if text is None else json.loads(text)

    # -- nearest neighbours ------------------------------------------------------------------
    def _check_k(self, k: Any) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_K:
            raise StorageError("invalid_request", f"k={k!r} must be between 1 and {MAX_K}", 422)
        return int(k)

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
        k = self._check_k(k)
        mesh = record if record is not None and record.id == mesh_id else self.get_mesh(mesh_id)
        if mesh is None:
            raise StorageError("not_found", f"no mesh with id {mesh_id!r}", 404)
        vec = self.index.vector_of(mesh.collection, kind, mesh.id)
        if vec is None:
            self._raise_missing(mesh, kind)
        return self.index.query(mesh.collection, kind, vec, k, exclude=mesh.id)  # type: ignore[arg-type]

    def _raise_missing(self, mesh: MeshRecord, kind: str) -> None:
        kinds = self.descriptor_kinds(mesh.id)
        if kinds:
            raise StorageError(
                "unknown_kind", f"unknown descriptor kind {kind!r}; available: {kinds}", 422
            )
        if mesh.status == FAILED:
            job = self.get_job(mesh.job_id) if mesh.job_id else None
            why = f" ({job.error_code}: {job.error_message})" if job else ""
            raise StorageError(
                "not_ready", f"mesh {mesh.id} has no descriptors: its job failed{why}", 409
            )
        if mesh.status == DONE:
            raise StorageError(
                "not_ready",
                f"mesh {mesh.id} has no descriptors under the current configuration; "
                "queue it again (requeue_missing)",
                409,
            )
        raise StorageError(
            "not_ready",
            f"descriptors of mesh {mesh.id} are not computed yet (status {mesh.status}); "
            "retry when its job is done",
            409,
        )

    def search(self, vector: Any, k: int, kind: str, collection: str = "default") -> list[Neighbor]:
        """The ``k`` meshes of ``collection`` nearest to a query ``vector`` of ``kind``.

        Raises
        ------
        StorageError
            ``invalid_request`` (bad k, vector not 1-D finite), ``dimension_mismatch``.
        """
        k = self._check_k(k)
        check_collection(collection)
        q = np.asarray(vector, dtype=np.float64)
        if q.ndim != 1 or q.size == 0 or not np.all(np.isfinite(q)):
            raise StorageError(
                "invalid_request", "the query vector must be a non-empty 1-D finite array", 422
            )
        try:
            # a raw descriptor, searched in the collection's calibrated metric
            return self.index.query(collection, kind, self.index.calibrated(collection, kind, q), k)
        except ValueError as exc:
            raise StorageError("dimension_mismatch", str(exc), 422) from exc

    def count_descriptors(self, collection: str, kind: str) -> int:
        """How many meshes of ``collection`` have a ``kind`` descriptor of the current
        configuration (what a search there can find)."""
        check_collection(collection)
        with read_session(self.engine) as s:
            return int(
                s.execute(
                    select(func.count())
                    .select_from(DescriptorRow)
                    .where(
                        DescriptorRow.collection == collection,
                        DescriptorRow.kind == kind,
                        DescriptorRow.config_hash == self.config_hash,
                    )
                ).scalar_one()
            )

    # -- batch indexing: results computed outside the queue -----------------------------------
    def indexed_sha256s(self, collection: str) -> set[str]:
        """sha256 of the meshes of ``collection`` whose descriptors of every kind of the current
        configuration are stored (what a batch re-run can skip)."""
        check_collection(collection)
        n_kinds = len(tuple(self.config.kinds))
        with read_session(self.engine) as s:
            rows = s.execute(
                select(Mesh.sha256)
                .join(DescriptorRow, DescriptorRow.mesh_id == Mesh.id)
                .where(
                    Mesh.collection == collection,
                    DescriptorRow.config_hash == self.config_hash,
                )
                .group_by(Mesh.id, Mesh.sha256)
                .having(func.count(func.distinct(DescriptorRow.kind)) >= n_kinds)
            ).scalars()
            return set(rows)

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
        data, name, label, collection, topo = _check_mesh_input(
            data, fmt, name, label, collection, topology
        )
        missing = sorted(set(self.config.kinds) - set(vectors))
        if missing:
            raise StorageError(
                "invalid_request", f"vectors lack the kinds {missing} of the configuration", 422
            )
        try:
            prepared = prepare_vectors(vectors, repr(name))
        except ValueError as exc:
            raise StorageError("invalid_request", str(exc), 422) from exc
        text = spectrum_text(spectrum)
        sha = hashlib.sha256(data).hexdigest()

        def tx() -> tuple[MeshRecord, bool]:
            now = utcnow()
            with write_session(self.engine) as s:
                mesh = s.execute(
                    select(Mesh).where(Mesh.collection == collection, Mesh.sha256 == sha)
                ).scalar_one_or_none()
                created = mesh is None
                if mesh is None:
                    mesh = insert_mesh(s, data, sha, fmt, name, label, collection, topo, DONE, now)
                mesh_id = mesh.id
                s.execute(
                    update(Job)
                    .where(
                        Job.mesh_id == mesh_id,
                        Job.config_hash == self.config_hash,
                        Job.status == QUEUED,
                    )
                    .values(status=DONE, updated_at=now, finished_at=now)
                )
                running = s.execute(
                    select(Job.id).where(
                        Job.mesh_id == mesh_id,
                        Job.config_hash == self.config_hash,
                        Job.status == RUNNING,
                    )
                ).first()
                job_id = new_id()
                s.add(
                    Job(
                        id=job_id,
                        mesh_id=mesh_id,
                        config_hash=self.config_hash,
                        status=DONE,
                        attempts=1,
                        created_at=now,
                        updated_at=now,
                        started_at=now,
                        finished_at=now,
                    )
                )
                write_results(s, mesh_id, self.config_hash, collection, prepared, text, now)
                if running is None:
                    mesh.status = DONE
                    mesh.updated_at = now
                s.flush()
                return _mesh_record(mesh, job_id), created

        out = retry_conflicts(tx)
        refresh_after_write(self.engine, self.config_hash, collection, self.config)
        return out

    # -- calibrations (service.retrieval.calibration) ---------------------------------------
    def calibrations(self, collection: str) -> list[Calibration]:
        """The calibration searched for each calibrated kind of ``collection`` (the identity
        where none is stored yet)."""
        check_collection(collection)
        return stored_calibrations(self.engine, self.config, self.config_hash, collection)

    def calibrate(self, collection: str) -> list[Calibration]:
        """Measure the calibrations of ``collection`` again from its stored descriptors, frozen
        ones too, and freeze them (``phasedna calibrate``); indexes rebuild on their next
        query."""
        check_collection(collection)
        out = retry_conflicts(
            lambda: refresh_calibrations(
                self.engine, self.config, self.config_hash, collection, force=True
            )
        )
        self.index.invalidate()
        return out
