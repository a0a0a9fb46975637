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

The queue writes job rows only; the mesh, descriptor and spectrum rows of a claim or a completion
are written by the store (:mod:`service.store.rows`) inside the queue's one transaction. The row
helpers once defined here (``write_results``, ``enqueue``, ``new_id``, ...) are still importable
from this module.

Times are taken from the clock of the process doing the write (UTC); machines sharing one
database must keep their clocks in sync to well within ``lease_seconds``.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import Engine, and_, func, or_, select, update
from sqlalchemy.orm import Session

from service.error_codes import PERMANENT
from service.store.db import read_session, write_session
from service.store.models import (
    DONE,
    FAILED,
    QUEUED,
    RUNNING,
    Blob,
    DescriptorConfigRow,
    Job,
    Mesh,
    utcnow,
)
from service.store.rows import (
    bump_collection,
    count_by_status,
    enqueue,
    ensure_collection,
    ensure_config,
    mesh_collection,
    new_id,
    prepare_vectors,
    retry_conflicts,
    set_mesh_status,
    spectrum_text,
    write_results,
)

__all__ = [
    "MAX_ERROR_CHARS",
    "PERMANENT_ERRORS",
    "ClaimedJob",
    "bump_collection",
    "claim_next",
    "complete_job",
    "count_by_status",
    "enqueue",
    "ensure_collection",
    "ensure_config",
    "extend_lease",
    "fail_attempt",
    "fail_exhausted",
    "new_id",
    "release_job",
    "retry_conflicts",
    "write_results",
]

#: Error codes of failures that will not go away by retrying (bad input, a solver failure,
#: deterministic limits): every code of :mod:`service.error_codes` but a crash and a timeout.
PERMANENT_ERRORS = PERMANENT

#: Longest error message stored.
MAX_ERROR_CHARS = 4000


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
                    set_mesh_status(s, mesh_id, FAILED, now)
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
                set_mesh_status(s, row.mesh_id, RUNNING, now)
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


# -- finishing -------------------------------------------------------------------------------
def _end_lease(s: Session, job: ClaimedJob, now: datetime, **values: Any) -> bool:
    """Clear the lease of ``job`` and set ``values`` on it, if it is still running under our
    lease token; True when the row was updated."""
    res = s.execute(
        update(Job)
        .where(Job.id == job.id, Job.lease_token == job.token, Job.status == RUNNING)
        .values(lease_owner=None, lease_token=None, lease_expires_at=None, updated_at=now, **values)
    )
    return bool(res.rowcount == 1)  # type: ignore[attr-defined]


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
    prepared = prepare_vectors(vectors, f"mesh {job.mesh_id}")
    text = spectrum_text(spectrum)

    def tx() -> str | None:
        now = utcnow()
        with write_session(engine) as s:
            if not _end_lease(
                s, job, now, status=DONE, error_code=None, error_message=None, finished_at=now
            ):
                return None
            collection = mesh_collection(s, job.mesh_id)
            write_results(s, job.mesh_id, job.config_hash, collection, prepared, text, now)
            set_mesh_status(s, job.mesh_id, DONE, now)
            return collection

    collection = retry_conflicts(tx)
    if collection is None:
        return False
    from service.store.calibrations import refresh_after_write

    refresh_after_write(engine, job.config_hash, collection)
    return True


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
            set_mesh_status(s, job.mesh_id, status, now)
            return status

    return retry_conflicts(tx)


def release_job(engine: Engine, job: ClaimedJob) -> bool:
    """Give ``job`` back to the queue without counting the attempt (worker shutting down)."""

    def tx() -> bool:
        now = utcnow()
        with write_session(engine) as s:
            if not _end_lease(s, job, now, status=QUEUED, attempts=Job.attempts - 1):
                return False
            set_mesh_status(s, job.mesh_id, QUEUED, now)
            return True

    return retry_conflicts(tx)
