"""Row writes of the store, as functions on an open write :class:`~sqlalchemy.orm.Session`.

Written here: ``blobs``, ``meshes`` (insert, delete, status), ``descriptor_configs``,
``collection_state`` (its counters, in the transaction of every mesh insert and delete and every
descriptor write), ``descriptors``, ``spectra``, and the job rows the store creates (a queued job
per upload or requeue, a done job per result stored outside the queue). The repositories
(:mod:`~service.store.meshes`, :mod:`~service.store.jobs`, :mod:`~service.store.descriptors`) and
the job queue write those rows through these functions inside their own transactions, so one
completion or one upload is still one transaction.

Written elsewhere, each by one module: a job's state transitions (claim, lease, retry, failure,
completion) by the queue, :mod:`service.jobs.queue` (a completion's results through
:func:`write_results`); calibrations, and the ``generation`` a changed one advances, by
:mod:`service.store.calibrations`; bulk loads by :mod:`service.store.bulk` (driver
``executemany``, counters through :func:`bump_collection`); pgvector's ``vectors`` schema by
:mod:`service.store.embeddings`.

Each collection's row in ``collection_state`` carries change counters (``seq``, ``generation``)
and ``n_meshes``, the number of its meshes.

In a process with the pgvector backend, on PostgreSQL with the ``vectors`` schema,
:func:`write_results` also writes the descriptors' embeddings in the same transaction
(:mod:`service.store.embeddings`; a process with another backend deletes them instead).
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterable
from datetime import datetime
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import Engine, and_, delete, exists, func, insert, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from service.store.db import read_session, write_session
from service.store.embeddings import write_embeddings
from service.store.models import (
    DONE,
    FAILED,
    QUEUED,
    RUNNING,
    Blob,
    CollectionState,
    DescriptorConfigRow,
    DescriptorRow,
    Job,
    Mesh,
    SpectrumRow,
    utcnow,
)

T = TypeVar("T")


def new_id() -> str:
    """A new uuid4 hex id."""
    return uuid.uuid4().hex


def retry_conflicts(fn: Callable[[], T], attempts: int = 5) -> T:
    """Run the transaction ``fn``, retrying a few times when it loses a race.

    A unique-constraint race between two writers (PostgreSQL) or a transient lock error
    surfaces as ``IntegrityError`` / ``OperationalError``; the transaction is simply run again.
    """
    for i in range(attempts):
        try:
            return fn()
        except (IntegrityError, OperationalError):
            if i == attempts - 1:
                raise
            time.sleep(0.05 * (i + 1))
    raise AssertionError("unreachable")


# -- configs and collections -----------------------------------------------------------------
def ensure_config(engine: Engine, config_hash: str, version: str, config_json: str) -> None:
    """Record a descriptor configuration (idempotent, its own transaction)."""

    def tx() -> None:
        with write_session(engine) as s:
            if s.get(DescriptorConfigRow, config_hash) is None:
                s.add(
                    DescriptorConfigRow(
                        config_hash=config_hash, version=version, config_json=config_json
                    )
                )

    retry_conflicts(tx)


def ensure_collection(s: Session, collection: str) -> None:
    """Create the counter row of ``collection`` if missing (inside a write)."""
    if s.get(CollectionState, collection) is None:
        s.add(
            CollectionState(
                collection=collection, seq=0, generation=0, n_meshes=0, updated_at=utcnow()
            )
        )
        s.flush()


def bump_collection(
    s: Session, collection: str, *, deleted: bool = False, added_meshes: int = 0
) -> int:
    """Advance ``collection``'s change counters inside a write; returns the new ``seq``.

    ``deleted`` also advances ``generation``; ``added_meshes`` (negative for removals) moves the
    mesh counter. The counter row stays locked until the transaction commits, so ``seq`` values
    are handed out in commit order.
    """
    ensure_collection(s, collection)
    values: dict[str, Any] = {"seq": CollectionState.seq + 1, "updated_at": utcnow()}
    if deleted:
        values["generation"] = CollectionState.generation + 1
    if added_meshes:
        values["n_meshes"] = CollectionState.n_meshes + added_meshes
    s.execute(
        update(CollectionState).where(CollectionState.collection == collection).values(**values)
    )
    return int(
        s.execute(
            select(CollectionState.seq).where(CollectionState.collection == collection)
        ).scalar_one()
    )


def count_meshes(s: Session, collection: str | None = None) -> int:
    """Number of meshes of ``collection`` (every collection when None), from the counters."""
    q = select(func.coalesce(func.sum(CollectionState.n_meshes), 0))
    if collection is not None:
        q = q.where(CollectionState.collection == collection)
    return int(s.execute(q).scalar_one())


# -- meshes ----------------------------------------------------------------------------------
def insert_mesh(
    s: Session,
    data: bytes,
    sha: str,
    fmt: str,
    name: str,
    label: str | None,
    collection: str,
    topology: dict[str, Any],
    status: str,
    now: datetime,
) -> Mesh:
    """Insert a mesh row (and its blob if new) inside a write, counting it in its collection;
    the row is flushed so its id is usable."""
    if s.get(Blob, sha) is None:
        s.add(Blob(sha256=sha, size_bytes=len(data), data=data, created_at=now))
    ensure_collection(s, collection)
    s.execute(
        update(CollectionState)
        .where(CollectionState.collection == collection)
        .values(n_meshes=CollectionState.n_meshes + 1)
    )
    mesh = Mesh(
        id=new_id(),
        name=name,
        label=label,
        collection=collection,
        sha256=sha,
        format=fmt,
        size_bytes=len(data),
        status=status,
        created_at=now,
        updated_at=now,
        **topology,
    )
    s.add(mesh)
    s.flush()
    return mesh


def delete_mesh_row(s: Session, mesh_id: str) -> bool:
    """Delete a mesh inside a write (its descriptors, spectra and jobs go by ``ON DELETE
    CASCADE``), its blob when no other mesh uses it, and count it out of its collection; False
    when there was no such mesh (a racing delete that committed first)."""
    found = s.execute(select(Mesh.sha256, Mesh.collection).where(Mesh.id == mesh_id)).first()
    if found is None:
        return False
    sha, collection = found
    # under PostgreSQL's READ COMMITTED a delete that committed since the read leaves nothing
    if s.execute(delete(Mesh).where(Mesh.id == mesh_id)).rowcount != 1:  # type: ignore[attr-defined]
        return False
    s.execute(delete(Blob).where(Blob.sha256 == sha, ~exists().where(Mesh.sha256 == sha)))
    bump_collection(s, collection, deleted=True, added_meshes=-1)
    return True


def set_mesh_status(s: Session, mesh_id: str, status: str, now: datetime) -> None:
    """Set the computation status of a mesh inside a write."""
    s.execute(update(Mesh).where(Mesh.id == mesh_id).values(status=status, updated_at=now))


def mesh_collection(s: Session, mesh_id: str) -> str:
    """The collection of an existing mesh."""
    return str(s.execute(select(Mesh.collection).where(Mesh.id == mesh_id)).scalar_one())


# -- descriptors and spectra -----------------------------------------------------------------
def upsert(s: Session, model: type, key: dict[str, Any], values: dict[str, Any]) -> None:
    """Insert ``key | values`` or, when a row with ``key`` exists, update it with ``values``."""
    table = model.__table__  # type: ignore[attr-defined]
    dialect = s.get_bind().dialect.name
    if dialect in ("sqlite", "postgresql"):
        # both dialects spell the upsert alike: INSERT ... ON CONFLICT (key) DO UPDATE
        if dialect == "sqlite":
            from sqlalchemy.dialects import sqlite as dialect_module
        else:
            from sqlalchemy.dialects import postgresql as dialect_module  # type: ignore[no-redef]
        stmt = dialect_module.insert(table).values(**key, **values)
        s.execute(stmt.on_conflict_do_update(index_elements=list(key), set_=values))
        return
    cond = and_(*(table.c[k] == v for k, v in key.items()))
    if s.execute(update(table).where(cond).values(**values)).rowcount == 0:  # type: ignore[attr-defined]
        s.execute(insert(table).values(**key, **values))


def prepare_vectors(vectors: dict[str, Any], owner: str) -> dict[str, np.ndarray]:
    """Descriptor vectors as contiguous little-endian float32 arrays; ``ValueError`` naming
    ``owner`` (a mesh id or name) for an empty or non-finite one."""
    prepared: dict[str, np.ndarray] = {}
    for kind, vec in vectors.items():
        v = np.ascontiguousarray(np.asarray(vec, dtype="<f4").ravel())
        if v.size == 0 or not np.all(np.isfinite(v)):
            raise ValueError(f"descriptor {kind!r} of {owner} is empty or has non-finite values")
        prepared[str(kind)] = v
    return prepared


def spectrum_text(spectrum: dict[str, Any]) -> str:
    """The stored JSON text of ``Descriptor.spectrum_json()``."""
    return json.dumps(spectrum, separators=(",", ":"), allow_nan=False)


def write_results(
    s: Session,
    mesh_id: str,
    config_hash: str,
    collection: str,
    vectors: dict[str, np.ndarray],
    spectrum_text: str,
    now: datetime,
) -> None:
    """Upsert the descriptors and spectrum of ``mesh_id`` under ``config_hash`` inside a write
    transaction, stamping the descriptors with a fresh sequence number of ``collection``.

    ``vectors`` maps kind -> contiguous little-endian float32 (dim,) array, already checked
    (:func:`prepare_vectors`); ``spectrum_text`` is the JSON text of
    ``Descriptor.spectrum_json()`` (:func:`spectrum_text`). Where the database keeps pgvector
    embeddings, those of the descriptors written are upserted too (a recomputed descriptor's
    embedding is replaced; a new space is created with its HNSW index).
    """
    seq = bump_collection(s, collection)
    for kind, v in vectors.items():
        upsert(
            s,
            DescriptorRow,
            {"mesh_id": mesh_id, "kind": kind, "config_hash": config_hash},
            {
                "collection": collection,
                "dim": int(v.size),
                "vector": v.tobytes(),
                "seq": seq,
                "created_at": now,
                "updated_at": now,
            },
        )
    write_embeddings(s.connection(), mesh_id, config_hash, collection, vectors)
    upsert(
        s,
        SpectrumRow,
        {"mesh_id": mesh_id, "config_hash": config_hash},
        {"data": spectrum_text, "created_at": now, "updated_at": now},
    )


# -- job rows --------------------------------------------------------------------------------
def new_job(mesh_id: str, config_hash: str, status: str, now: datetime) -> Job:
    """A new job row (not yet added) of ``mesh_id`` under ``config_hash``, no attempt made."""
    return Job(
        id=new_id(),
        mesh_id=mesh_id,
        config_hash=config_hash,
        status=status,
        attempts=0,
        created_at=now,
        updated_at=now,
    )


def enqueue(s: Session, mesh_id: str, config_hash: str) -> str:
    """Add a queued job for ``mesh_id`` inside a write transaction; returns its id."""
    job = new_job(mesh_id, config_hash, QUEUED, utcnow())
    s.add(job)
    return job.id


def requeue(s: Session, mesh_id: str, config_hash: str) -> str:
    """Queue a new job for an existing mesh inside a write and mark the mesh queued."""
    job_id = enqueue(s, mesh_id, config_hash)
    set_mesh_status(s, mesh_id, QUEUED, utcnow())
    return job_id


def record_done_job(s: Session, mesh_id: str, config_hash: str, now: datetime) -> tuple[str, bool]:
    """Record a computation done outside the queue inside a write: queued jobs of the mesh
    under ``config_hash`` are closed as done (their result is stored now) and a ``done`` job is
    added. Returns its id and whether a worker is still running a job of the mesh (then the
    mesh's status is left to that job)."""
    same = (Job.mesh_id == mesh_id, Job.config_hash == config_hash)
    s.execute(
        update(Job)
        .where(*same, Job.status == QUEUED)
        .values(status=DONE, updated_at=now, finished_at=now)
    )
    running = s.execute(select(Job.id).where(*same, Job.status == RUNNING)).first() is not None
    job = new_job(mesh_id, config_hash, DONE, now)
    job.attempts, job.started_at, job.finished_at = 1, now, now
    s.add(job)
    return job.id, running


def count_by_status(engine: Engine, mesh_ids: Iterable[str] | None = None) -> dict[str, int]:
    """Number of jobs per status (all four keys present)."""
    q = select(Job.status, func.count()).group_by(Job.status)
    if mesh_ids is not None:
        q = q.where(Job.mesh_id.in_(list(mesh_ids)))
    with read_session(engine) as s:
        counts = {str(k): int(v) for k, v in s.execute(q).all()}
    return {st: counts.get(st, 0) for st in (QUEUED, RUNNING, DONE, FAILED)}
