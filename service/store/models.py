"""SQLAlchemy 2.0 models of the phasedna database.

Tables
------
blobs               uploaded mesh bytes, content-addressed by sha256 (shared by equal uploads)
meshes              one row per mesh in a collection (metadata, topology, status)
descriptor_configs  every ``DescriptorConfig`` that produced stored data, keyed by its hash
descriptors         one float32 vector per (mesh, kind, config hash)
spectra             the spectrum JSON per (mesh, config hash)
jobs                the work queue: one computation of one mesh under one config
collection_state    per collection change counters (read by the nearest-neighbour cache) and
                    mesh count
calibrations        the calibrated metric per (collection, kind, config hash), versioned

The schema is created and changed only by the migrations in ``service/alembic/versions``; a test
checks that these models and the migrations agree.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from service import limits

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

#: Job and mesh states.
QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"
_STATUS_SQL = "status IN ('queued', 'running', 'done', 'failed')"

ID_LEN = limits.ID_LEN  # uuid4 hex
SHA_LEN = limits.SHA_LEN  # sha256 hex
NAME_LEN = limits.NAME_MAX_LEN
COLLECTION_LEN = limits.COLLECTION_MAX_LEN


def utcnow() -> datetime:
    """Current time, timezone-aware UTC."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timestamp stored as naive UTC and returned as timezone-aware UTC.

    Storing naive UTC keeps SQLite's textual timestamps comparable with ``<`` in SQL (lease
    expiry) and behaves the same on PostgreSQL ``timestamp without time zone``.
    """

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: pass a timezone-aware UTC datetime")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: Any, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        t: datetime = datetime.fromisoformat(value) if isinstance(value, str) else value
        return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Blob(Base):
    __tablename__ = "blobs"

    sha256: Mapped[str] = mapped_column(String(SHA_LEN), primary_key=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class DescriptorConfigRow(Base):
    __tablename__ = "descriptor_configs"

    config_hash: Mapped[str] = mapped_column(String(SHA_LEN), primary_key=True)
    version: Mapped[str] = mapped_column(String(32))
    config_json: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class CollectionState(Base):
    """Change counters of one collection.

    ``seq`` grows by one with every descriptor write (the written rows carry the new value), and
    ``generation`` with every delete, so a cache can fetch only rows newer than what it holds,
    or rebuild after deletes. ``n_meshes`` is the number of meshes of the collection, kept in the
    same transaction as every insert and delete (the total of an unfiltered listing).
    """

    __tablename__ = "collection_state"

    collection: Mapped[str] = mapped_column(String(COLLECTION_LEN), primary_key=True)
    seq: Mapped[int] = mapped_column(BigInteger, default=0)
    generation: Mapped[int] = mapped_column(BigInteger, default=0)
    n_meshes: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Mesh(Base):
    __tablename__ = "meshes"
    __table_args__ = (
        UniqueConstraint("collection", "sha256"),
        Index(None, "collection", "label"),
        # pages of the listing, oldest first, with and without a collection filter
        Index(None, "collection", "created_at", "id"),
        Index(None, "created_at", "id"),
        Index(None, "sha256"),
        CheckConstraint(_STATUS_SQL, name="status"),
    )

    id: Mapped[str] = mapped_column(String(ID_LEN), primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LEN))
    label: Mapped[str | None] = mapped_column(String(NAME_LEN))
    collection: Mapped[str] = mapped_column(String(COLLECTION_LEN))
    sha256: Mapped[str] = mapped_column(ForeignKey("blobs.sha256", ondelete="RESTRICT"))
    format: Mapped[str] = mapped_column(String(8))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    n_vertices: Mapped[int] = mapped_column(Integer)
    n_faces: Mapped[int] = mapped_column(Integer)
    genus: Mapped[int] = mapped_column(Integer)
    n_boundaries: Mapped[int] = mapped_column(Integer)
    n_components: Mapped[int] = mapped_column(Integer)
    euler_characteristic: Mapped[int] = mapped_column(Integer)
    area: Mapped[float] = mapped_column(Float)
    #: What the loader repaired in the file's mesh: JSON object name -> count (NULL: not kept).
    repairs: Mapped[str | None] = mapped_column(Text)
    status: Mapped[str] = mapped_column(String(16), default=QUEUED)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class DescriptorRow(Base):
    __tablename__ = "descriptors"
    __table_args__ = (
        UniqueConstraint("mesh_id", "kind", "config_hash"),
        Index(None, "collection", "kind", "config_hash", "seq"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    mesh_id: Mapped[str] = mapped_column(ForeignKey("meshes.id", ondelete="CASCADE"))
    #: Copy of the mesh's collection (immutable), so a collection's matrix is one indexed scan.
    collection: Mapped[str] = mapped_column(String(COLLECTION_LEN))
    kind: Mapped[str] = mapped_column(String(32))
    config_hash: Mapped[str] = mapped_column(
        ForeignKey("descriptor_configs.config_hash", ondelete="RESTRICT")
    )
    dim: Mapped[int] = mapped_column(Integer)
    #: Little-endian float32 values, ``dim * 4`` bytes.
    vector: Mapped[bytes] = mapped_column(LargeBinary)
    seq: Mapped[int] = mapped_column(BigInteger)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class SpectrumRow(Base):
    __tablename__ = "spectra"
    __table_args__ = (UniqueConstraint("mesh_id", "config_hash"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    mesh_id: Mapped[str] = mapped_column(ForeignKey("meshes.id", ondelete="CASCADE"))
    config_hash: Mapped[str] = mapped_column(
        ForeignKey("descriptor_configs.config_hash", ondelete="RESTRICT")
    )
    #: ``Descriptor.spectrum_json()`` serialised as JSON text.
    data: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        Index(None, "status", "lease_expires_at"),
        Index(None, "mesh_id"),
        CheckConstraint(_STATUS_SQL, name="status"),
    )

    id: Mapped[str] = mapped_column(String(ID_LEN), primary_key=True)
    mesh_id: Mapped[str] = mapped_column(ForeignKey("meshes.id", ondelete="CASCADE"))
    config_hash: Mapped[str] = mapped_column(
        ForeignKey("descriptor_configs.config_hash", ondelete="RESTRICT")
    )
    status: Mapped[str] = mapped_column(String(16), default=QUEUED)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    #: Worker holding the job (``host:pid:n``) and the token of its current claim.
    lease_owner: Mapped[str | None] = mapped_column(String(128))
    lease_token: Mapped[str | None] = mapped_column(String(ID_LEN))
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    error_code: Mapped[str | None] = mapped_column(String(64))
    error_message: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime())
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime())


class CalibrationRow(Base):
    """The calibrated metric of one (collection, kind, config hash)
    (:class:`service.store.calibrated_metric.Calibration`; ``data`` its JSON). ``version`` grows by
    one with every recomputation."""

    __tablename__ = "calibrations"

    collection: Mapped[str] = mapped_column(String(COLLECTION_LEN), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), primary_key=True)
    config_hash: Mapped[str] = mapped_column(
        ForeignKey("descriptor_configs.config_hash", ondelete="RESTRICT"), primary_key=True
    )
    version: Mapped[int] = mapped_column(Integer)
    n_meshes: Mapped[int] = mapped_column(Integer)
    frozen: Mapped[bool] = mapped_column(Boolean)
    method: Mapped[str] = mapped_column(String(64))
    data: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
