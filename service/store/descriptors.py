"""The descriptors and spectra of the store: read one, list the kinds of a mesh, count a
collection's, and store results computed outside the job queue (batch indexing).

Descriptors are float32 vectors, one per (mesh, kind, config hash); the spectrum is one JSON
text per (mesh, config hash). Only the current configuration's are read. After a write the
collection's calibrations are measured again while they are not frozen
(:func:`service.store.calibrations.refresh_after_write`).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
from sqlalchemy import Engine, func, select

from service.limits import is_valid_id
from service.store.calibrations import refresh_after_write
from service.store.db import read_session, write_session
from service.store.meshes import insert_new, stored_mesh
from service.store.models import DONE, DescriptorRow, Mesh, SpectrumRow, utcnow
from service.store.records import (
    MeshRecord,
    NewMesh,
    check_collection,
    invalid,
    mesh_record,
)
from service.store.rows import (
    prepare_vectors,
    record_done_job,
    retry_conflicts,
    set_mesh_status,
    spectrum_text,
    write_results,
)
from solver import DescriptorConfig

__all__ = ["DescriptorRepository"]


class DescriptorRepository:
    """Descriptors and spectra of ``config`` in the database of ``engine``."""

    def __init__(self, engine: Engine, config: DescriptorConfig) -> None:
        self.engine = engine
        self.config = config
        self.config_hash: str = config.config_hash

    def _of_config(self, mesh_id: str) -> tuple[Any, Any]:
        """The conditions selecting ``mesh_id``'s descriptors of the current configuration."""
        return DescriptorRow.mesh_id == mesh_id, DescriptorRow.config_hash == self.config_hash

    def vector(self, mesh_id: str, kind: str) -> tuple[np.ndarray, str] | None:
        """The float32 vector of ``kind`` for ``mesh_id`` and the configuration's hash; None
        if not (yet) computed."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            row = s.execute(
                select(DescriptorRow.vector, DescriptorRow.dim).where(
                    *self._of_config(mesh_id), DescriptorRow.kind == kind
                )
            ).first()
        if row is None:
            return None
        vec = np.frombuffer(bytes(row[0]), dtype="<f4").astype(np.float32)
        if vec.size != int(row[1]):
            raise RuntimeError(f"descriptor {kind!r} of {mesh_id} is corrupt")
        return vec, self.config_hash

    def kinds(self, mesh_id: str) -> list[str]:
        """Kinds stored for ``mesh_id`` under the current configuration (sorted)."""
        if not is_valid_id(mesh_id):
            return []
        with read_session(self.engine) as s:
            got = s.execute(select(DescriptorRow.kind).where(*self._of_config(mesh_id)))
            return sorted(got.scalars())

    def spectrum(self, mesh_id: str) -> dict[str, Any] | None:
        """``Descriptor.spectrum_json()`` of ``mesh_id`` under the current configuration."""
        if not is_valid_id(mesh_id):
            return None
        with read_session(self.engine) as s:
            text = s.execute(
                select(SpectrumRow.data).where(
                    SpectrumRow.mesh_id == mesh_id, SpectrumRow.config_hash == self.config_hash
                )
            ).scalar_one_or_none()
        return None if text is None else dict(json.loads(text))

    def count(self, collection: str, kind: str) -> int:
        """How many meshes of ``collection`` have a ``kind`` descriptor of the configuration."""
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

    def indexed_sha256s(self, collection: str) -> set[str]:
        """sha256 of the meshes of ``collection`` whose descriptors of every kind of the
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
        self, new: NewMesh, vectors: dict[str, Any], spectrum: dict[str, Any]
    ) -> tuple[MeshRecord, bool]:
        """Store a mesh (:func:`~service.store.records.check_mesh_input`) with descriptors
        computed outside the job queue, in one transaction
        (:meth:`service.store.storage.Storage.store_computed`); returns its record and whether
        the mesh row was created."""
        missing = sorted(set(self.config.kinds) - set(vectors))
        if missing:
            raise invalid(f"vectors lack the kinds {missing} of the configuration")
        try:
            prepared = prepare_vectors(vectors, repr(new.name))
        except ValueError as exc:
            raise invalid(str(exc)) from exc
        text = spectrum_text(spectrum)
        sha = hashlib.sha256(new.data).hexdigest()

        def tx() -> tuple[MeshRecord, bool]:
            now = utcnow()
            with write_session(self.engine) as s:
                found = stored_mesh(s, new.collection, sha)
                mesh = insert_new(s, new, sha, DONE) if found is None else found[0]
                job_id, running = record_done_job(s, mesh.id, self.config_hash, now)
                write_results(s, mesh.id, self.config_hash, new.collection, prepared, text, now)
                if not running:
                    set_mesh_status(s, mesh.id, DONE, now)
                s.flush()
                return mesh_record(mesh, job_id), found is None

        out = retry_conflicts(tx)
        refresh_after_write(self.engine, self.config_hash, new.collection, self.config)
        return out
