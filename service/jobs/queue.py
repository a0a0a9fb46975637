"""The job queue: claiming with a lease, heartbeats, completion and failure.

A job is one computation of one mesh under one descriptor configuration. Its life:

``queued`` --claim--> ``running`` --complete--> ``done``
                              \\--fail (attempts left)--> ``queued``
                              \\--fail (none left / permanent)--> ``failed``

Claiming is a compare-and-set that works on SQLite and PostgreSQL alike: pick a candidate, then
``UPDATE jobs SET status='running', attempts=attempts+1, lease_token=<new> ... WHERE id=:id AND
attempts=:seen AND (status='queued' OR (status='running' AND lease_expires_at < :now))``; the
claim holds only if that statement changed exactly one row. A worker extends its lease while it
computes; if it dies, the lease runs out and the job becomes claimable again (the lost attempt
counts). Every later write of the job checks ``lease_token``, so a worker whose lease was taken
over writes nothing, and descriptor writes are upserts keyed by (mesh, kind, config hash), so a
job finishing twice cannot leave duplicates.

Times are taken from the clock of the process doing the write (UTC); machines sharing one
database must keep their clocks in sync to well within ``lease_seconds``.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import Engine, and_, func, insert, or_, select, update
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from service.error_codes import PERMANENT
from service.store.db import read_session, write_session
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

#: Error codes of failures that will not go away by retrying (bad input, a solver failure,
#: deterministic limits): every code of :mod:`service.error_codes` but a crash and a timeout.
PERMANENT_ERRORS = PERMANENT

#: Longest error message stored.
MAX_ERROR_CHARS = 4000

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


# -- small shared writes ---------------------------------------------------------------------
def ensure_config(engine: Engine, config_hash: str, version: str, config_json: str) -> None:
    """Record a descriptor configuration (idempotent)."""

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
    """Create the change-counter row of ``collection`` if missing (inside a write)."""
    if s.get(CollectionState, collection) is None:
        s.add(CollectionState(collection=collection, seq=0, generation=0, updated_at=utcnow()))
        s.flush()


def bump_collection(s: Session, collection: str, *, deleted: bool = False) -> int:
    """Advance ``collection``'s change counters inside a write; returns the new ``seq``.

    The counter row stays locked until the transaction commits, so ``seq`` values are handed out
    in commit order.
    """
    ensure_collection(s, collection)
    values: dict[str, Any] = {"seq": CollectionState.seq + 1, "updated_at": utcnow()}
    if deleted:
        values["generation"] = CollectionState.generation + 1
    s.execute(
        update(CollectionState).where(CollectionState.collection == collection).values(**values)
    )
    return int(
        s.execute(
            select(CollectionState.seq).where(CollectionState.collection == collection)
        ).scalar_one()
    )


def _upsert(s: Session, model: type, key: dict[str, Any], values: dict[str, Any]) -> None:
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

    ``vectors`` maps kind -> contiguous little-endian float32 (dim,) array, already checked;
    ``spectrum_text`` is the JSON text of ``Descriptor.spectrum_json()``.
    """
    seq = bump_collection(s, collection)
    for kind, v in vectors.items():
        _upsert(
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
    _upsert(
        s,
        SpectrumRow,
        {"mesh_id": mesh_id, "config_hash": config_hash},
        {"data": spectrum_text, "created_at": now, "updated_at": now},
    )


# -- claiming --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClaimedJob:
    """A job held by one worker under one lease token, with everything needed to compute it."""

    id: str
    mesh_id: str
    config_hash: str
    config_json: str
    attempts: int
    token: str
    owner: str
    name: str
    format: str
    data: bytes


def _claimable(now: datetime) -> Any:
    return or_(
        Job.status == QUEUED,
        and_(Job.status == RUNNING, Job.lease_expires_at < now),
    )


def fail_exhausted(engine: Engine, max_attempts: int) -> int:
    """Fail jobs that can no longer be attempted; returns how many.

    These are running jobs whose lease expired on their last attempt (the worker died every time)
    and queued jobs that already used ``max_attempts`` (the limit was lowered).
    """
    now = utcnow()
    cond = and_(
        Job.attempts >= max_attempts,
        _claimable(now),
    )

    with read_session(engine) as s:  # cheap check first: idle workers poll this
        if s.execute(select(Job.id).where(cond).limit(1)).first() is None:
            return 0

    def tx() -> int:
        with write_session(engine) as s:
            rows = s.execute(select(Job.id, Job.mesh_id, Job.status).where(cond)).all()
            for job_id, mesh_id, status in rows:
                if status == RUNNING:
                    code = "worker_lost"
                    msg = (
                        "the worker computing this job stopped (no heartbeat before its lease "
                        f"expired) on attempt {max_attempts} of {max_attempts}; the mesh may "
                        "crash or exhaust the computing process"
                    )
                else:
                    code = "attempts_exhausted"
                    msg = f"the job already used {max_attempts} attempts (the limit)"
                res = s.execute(
                    update(Job)
                    .where(Job.id == job_id, cond)
                    .values(
                        status=FAILED,
                        error_code=code,
                        error_message=msg,
                        lease_owner=None,
                        lease_token=None,
                        lease_expires_at=None,
                        updated_at=now,
                        finished_at=now,
                    )
                )
                if res.rowcount == 1:  # type: ignore[attr-defined]
                    _set_mesh_status(s, mesh_id, FAILED, now)
            return len(rows)

    return retry_conflicts(tx)


def claim_next(
    engine: Engine, owner: str, lease_seconds: float, max_attempts: int
) -> ClaimedJob | None:
    """Claim the oldest claimable job for ``owner``; None when there is none.

    Claimable: queued, or running with an expired lease, and fewer than ``max_attempts`` used.
    The claim increments ``attempts`` and sets a fresh ``lease_token``.
    """
    fail_exhausted(engine, max_attempts)
    for _ in range(20):
        now = utcnow()
        with read_session(engine) as s:  # idle polling stays read-only
            if s.execute(select(Job.id).where(_claimable(now)).limit(1)).first() is None:
                return None

        def tx(now: datetime = now) -> ClaimedJob | None | bool:
            with write_session(engine) as s:
                cand = s.execute(
                    select(Job.id, Job.attempts)
                    .where(_claimable(now), Job.attempts < max_attempts)
                    .order_by(Job.created_at, Job.id)
                    .limit(1)
                    # PostgreSQL: claimers skip the rows others are claiming (SQLite, which
                    # serialises writers anyway, renders no locking clause)
                    .with_for_update(skip_locked=True)
                ).first()
                if cand is None:
                    return None
                job_id, seen = cand
                token = new_id()
                res = s.execute(
                    update(Job)
                    .where(Job.id == job_id, Job.attempts == seen, _claimable(now))
                    .values(
                        status=RUNNING,
                        attempts=Job.attempts + 1,
                        lease_owner=owner,
                        lease_token=token,
                        lease_expires_at=now + timedelta(seconds=lease_seconds),
                        started_at=func.coalesce(Job.started_at, now),
                        updated_at=now,
                    )
                )
                if res.rowcount != 1:  # type: ignore[attr-defined]
                    return False  # another worker won this job: try the next one
                row = s.execute(
                    select(
                        Job.mesh_id,
                        Job.config_hash,
                        DescriptorConfigRow.config_json,
                        Mesh.name,
                        Mesh.format,
                        Blob.data,
                    )
                    .join(Mesh, Mesh.id == Job.mesh_id)
                    .join(Blob, Blob.sha256 == Mesh.sha256)
                    .join(DescriptorConfigRow, DescriptorConfigRow.config_hash == Job.config_hash)
                    .where(Job.id == job_id)
                ).one()
                _set_mesh_status(s, row.mesh_id, RUNNING, now)
                return ClaimedJob(
                    id=job_id,
                    mesh_id=row.mesh_id,
                    config_hash=row.config_hash,
                    config_json=row.config_json,
                    attempts=int(seen) + 1,
                    token=token,
                    owner=owner,
                    name=row.name,
                    format=row.format,
                    data=bytes(row.data),
                )

        got = retry_conflicts(tx)
        if got is False:
            continue
        return got  # type: ignore[return-value]
    return None


def extend_lease(engine: Engine, job: ClaimedJob, lease_seconds: float) -> bool:
    """Heartbeat: push the lease of ``job`` forward. False if the lease is no longer ours
    (taken over after expiry, or the job was deleted)."""
    now = utcnow()

    def tx() -> bool:
        with write_session(engine) as s:
            res = s.execute(
                update(Job)
                .where(Job.id == job.id, Job.lease_token == job.token, Job.status == RUNNING)
                .values(lease_expires_at=now + timedelta(seconds=lease_seconds), updated_at=now)
            )
            return bool(res.rowcount == 1)  # type: ignore[attr-defined]

    return retry_conflicts(tx)


def _set_mesh_status(s: Session, mesh_id: str, status: str, now: datetime) -> None:
    s.execute(update(Mesh).where(Mesh.id == mesh_id).values(status=status, updated_at=now))


# -- finishing -------------------------------------------------------------------------------
def _end_lease(s: Session, job: ClaimedJob, now: datetime, **values: Any) -> bool:
    """Clear the lease of ``job`` and set ``values`` on it, if it is still running under our
    lease token; True when the row was updated."""
    res = s.execute(
        update(Job)
        .where(Job.id == job.id, Job.lease_token == job.token, Job.status == RUNNING)
        .values(lease_owner=None, lease_token=None, lease_expires_at=None, updated_at=now, **values)
    )
    return res.rowcount == 1  # type: ignore[attr-defined]


def complete_job(
    engine: Engine,
    job: ClaimedJob,
    vectors: dict[str, np.ndarray],
    spectrum: dict[str, Any],
) -> bool:
    """Store the results of ``job`` and mark it (and its mesh) done, in one transaction.

    Parameters
    ----------
    vectors : dict kind -> (dim,) float array
        One descriptor vector per kind (stored as little-endian float32).
    spectrum : dict
        ``Descriptor.spectrum_json()``.

    Returns
    -------
    bool
        False, with nothing written, if the lease was lost (another worker took the job over or
        the mesh was deleted).
    """
    prepared = {}
    for kind, vec in vectors.items():
        v = np.ascontiguousarray(np.asarray(vec, dtype="<f4").ravel())
        if not np.all(np.isfinite(v)):
            raise ValueError(f"descriptor {kind!r} of mesh {job.mesh_id} has non-finite values")
        prepared[kind] = v
    spectrum_text = json.dumps(spectrum, separators=(",", ":"), allow_nan=False)

    def tx() -> bool:
        now = utcnow()
        with write_session(engine) as s:
            if not _end_lease(
                s, job, now, status=DONE, error_code=None, error_message=None, finished_at=now
            ):
                return False
            collection = s.execute(
                select(Mesh.collection).where(Mesh.id == job.mesh_id)
            ).scalar_one()
            write_results(s, job.mesh_id, job.config_hash, collection, prepared, spectrum_text, now)
            _set_mesh_status(s, job.mesh_id, DONE, now)
            return True

    return retry_conflicts(tx)


def fail_attempt(
    engine: Engine,
    job: ClaimedJob,
    code: str,
    message: str,
    max_attempts: int,
    permanent: bool | None = None,
) -> str | None:
    """Record a failed attempt of ``job``.

    The job goes back to ``queued`` while attempts remain and the error is not permanent
    (default: ``code in PERMANENT_ERRORS``), else it ends ``failed``. The error code and message
    are stored either way. Returns the new status, or None if the lease was no longer ours.
    """
    if permanent is None:
        permanent = code in PERMANENT_ERRORS
    message = message[:MAX_ERROR_CHARS]

    def tx() -> str | None:
        now = utcnow()
        with write_session(engine) as s:
            attempts = s.execute(
                select(Job.attempts).where(
                    Job.id == job.id, Job.lease_token == job.token, Job.status == RUNNING
                )
            ).scalar_one_or_none()
            if attempts is None:
                return None
            status = FAILED if permanent or attempts >= max_attempts else QUEUED
            s.execute(
                update(Job)
                .where(Job.id == job.id, Job.lease_token == job.token)
                .values(
                    status=status,
                    error_code=code,
                    error_message=message,
                    lease_owner=None,
                    lease_token=None,
                    lease_expires_at=None,
                    updated_at=now,
                    finished_at=now if status == FAILED else None,
                )
            )
            _set_mesh_status(s, job.mesh_id, status, now)
            return status

    return retry_conflicts(tx)


def release_job(engine: Engine, job: ClaimedJob) -> bool:
    """Give ``job`` back to the queue without counting the attempt (worker shutting down)."""

    def tx() -> bool:
        now = utcnow()
        with write_session(engine) as s:
            if not _end_lease(s, job, now, status=QUEUED, attempts=Job.attempts - 1):
                return False
            _set_mesh_status(s, job.mesh_id, QUEUED, now)
            return True

    return retry_conflicts(tx)


def enqueue(s: Session, mesh_id: str, config_hash: str) -> str:
    """Add a queued job for ``mesh_id`` inside a write transaction; returns its id."""
    now = utcnow()
    job_id = new_id()
    s.add(
        Job(
            id=job_id,
            mesh_id=mesh_id,
            config_hash=config_hash,
            status=QUEUED,
            attempts=0,
            created_at=now,
            updated_at=now,
        )
    )
    return job_id


def count_by_status(engine: Engine, mesh_ids: Iterable[str] | None = None) -> dict[str, int]:
    """Number of jobs per status (all four keys present)."""
    q = select(Job.status, func.count()).group_by(Job.status)
    if mesh_ids is not None:
        q = q.where(Job.mesh_id.in_(list(mesh_ids)))
    with read_session(engine) as s:
        counts = {str(k): int(v) for k, v in s.execute(q).all()}
    return {st: counts.get(st, 0) for st in (QUEUED, RUNNING, DONE, FAILED)}
