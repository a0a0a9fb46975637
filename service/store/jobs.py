"""The job rows as the store reads them: one job, the counts per status, and requeueing the
meshes that lack descriptors of the current configuration.

The queue itself (claiming, leases, completion) is :mod:`service.jobs.queue`; here only what an
API request or a command asks of the jobs.
"""

from __future__ import annotations

from sqlalchemy import Engine, select

from service.limits import is_valid_id
from service.store.db import read_session, write_session
from service.store.models import QUEUED, RUNNING, DescriptorRow, Job, Mesh
from service.store.records import JobRecord, job_record
from service.store.rows import count_by_status, requeue, retry_conflicts

__all__ = ["JobRepository"]


class JobRepository:
    """The jobs of the database of ``engine``, under the configuration ``config_hash``."""

    def __init__(self, engine: Engine, config_hash: str) -> None:
        self.engine = engine
        self.config_hash = config_hash

    def get(self, job_id: str) -> JobRecord | None:
        """The job with this id; None if absent or malformed."""
        if not is_valid_id(job_id):
            return None
        with read_session(self.engine) as s:
            job = s.get(Job, job_id)
            return None if job is None else job_record(job)

    def counts(self) -> dict[str, int]:
        """Number of jobs per status (all four keys present)."""
        return count_by_status(self.engine)

    def requeue_missing(self, collection: str | None = None) -> int:
        """Queue a job for every mesh (of ``collection``, or all) that has no descriptors under
        the current configuration and no queued or running job; returns how many."""
        have = select(DescriptorRow.mesh_id).where(DescriptorRow.config_hash == self.config_hash)
        pending = select(Job.mesh_id).where(
            Job.config_hash == self.config_hash, Job.status.in_((QUEUED, RUNNING))
        )

        def tx() -> int:
            with write_session(self.engine) as s:
                q = select(Mesh.id).where(Mesh.id.not_in(have), Mesh.id.not_in(pending))
                if collection is not None:
                    q = q.where(Mesh.collection == collection)
                ids = list(s.execute(q).scalars())
                for mesh_id in ids:
                    requeue(s, mesh_id, self.config_hash)
                return len(ids)

        return retry_conflicts(tx)
