"""The meshes of the store: upload (with its queued job), read, list, delete.

Equal bytes in one collection are one mesh; the bytes themselves are kept once per sha256 across
collections (table ``blobs``). Each public method is one short transaction; the row writes are
:mod:`service.store.rows`.
"""

from __future__ import annotations

import hashlib
from typing import cast

from sqlalchemy import Engine, ScalarSelect, func, select
from sqlalchemy.orm import Session

from service.limits import is_valid_id
from service.store.db import read_session, write_session
from service.store.models import QUEUED, Blob, Job, Mesh, utcnow
from service.store.records import (
    MeshRecord,
    NewMesh,
    check_page,
    mesh_record,
)
from service.store.rows import count_meshes, delete_mesh_row, enqueue, insert_mesh, retry_conflicts

__all__ = ["MeshRepository", "latest_job_ids", "stored_mesh"]


def latest_job_id() -> ScalarSelect[str]:
    """The id of the latest job of the mesh of the enclosing query (a correlated subquery)."""
    return (
        select(Job.id)
        .where(Job.mesh_id == Mesh.id)
        .order_by(Job.created_at.desc(), Job.id.desc())
        .limit(1)
        .correlate(Mesh)
        .scalar_subquery()
    )


def latest_job_ids(s: Session, mesh_ids: list[str]) -> dict[str, str]:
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


def stored_mesh(s: Session, collection: str, sha: str) -> tuple[Mesh, str | None] | None:
    """The mesh of ``collection`` with the bytes of sha256 ``sha`` and its latest job id."""
    found = s.execute(
        select(Mesh, latest_job_id()).where(Mesh.collection == collection, Mesh.sha256 == sha)
    ).first()
    return None if found is None else (found[0], found[1])


def insert_new(s: Session, new: NewMesh, sha: str, status: str) -> Mesh:
    """Insert the mesh row of ``new`` (bytes of sha256 ``sha``) with ``status``."""
    return insert_mesh(
        s,
        new.data,
        sha,
        new.format,
        new.name,
        new.label,
        new.collection,
        new.topology,
        status,
        utcnow(),
    )


class MeshRepository:
    """The meshes of the database of ``engine``; new uploads queue a job under ``config_hash``."""

    def __init__(self, engine: Engine, config_hash: str) -> None:
        self.engine = engine
        self.config_hash = config_hash

    def add(self, new: NewMesh) -> tuple[MeshRecord, str, bool]:
        """Store an uploaded mesh (:func:`~service.store.records.check_mesh_input`) and queue
        its computation, in one transaction; an equal upload to the same collection returns the
        stored record and its job, ``created=False``
        (:meth:`service.store.storage.Storage.add_mesh`)."""
        sha = hashlib.sha256(new.data).hexdigest()

        def tx() -> tuple[MeshRecord, str, bool]:
            with write_session(self.engine) as s:
                found = stored_mesh(s, new.collection, sha)
                if found is not None:
                    mesh, job_id = found
                    # a bulk-loaded mesh has no job: its id is then None, as the record says
                    return mesh_record(mesh, job_id), cast(str, job_id), False
                mesh = insert_new(s, new, sha, QUEUED)
                job_id = enqueue(s, mesh.id, self.config_hash)
                return mesh_record(mesh, job_id), job_id, True

        return retry_conflicts(tx)

    def get(self, mesh_id: str) -> MeshRecord | None:
        """The mesh with this id; None if absent or if ``mesh_id`` is not a valid id."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            found = s.execute(select(Mesh, latest_job_id()).where(Mesh.id == mesh_id)).first()
            return None if found is None else mesh_record(found[0], found[1])

    def data(self, mesh_id: str) -> bytes | None:
        """The uploaded bytes of a mesh, or None."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            data = s.execute(
                select(Blob.data).join(Mesh, Mesh.sha256 == Blob.sha256).where(Mesh.id == mesh_id)
            ).scalar_one_or_none()
            return None if data is None else bytes(data)

    def page(
        self, collection: str | None, label: str | None, offset: int, limit: int
    ) -> tuple[list[MeshRecord], int]:
        """A page of meshes (oldest first) and the total count matching the filters; without
        a label filter the total is read from the collections' mesh counters."""
        check_page(offset, limit)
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
            latest = latest_job_ids(s, [m.id for m in page])
        return [mesh_record(m, latest.get(m.id)) for m in page], total

    def delete(self, mesh_id: str) -> bool:
        """Delete a mesh with its descriptors, spectra and jobs, and its bytes when no other
        mesh uses them. False if there was no such mesh."""
        if not is_valid_id(mesh_id):
            return False

        def tx() -> bool:
            with write_session(self.engine) as s:
                return delete_mesh_row(s, mesh_id)

        return retry_conflicts(tx)
