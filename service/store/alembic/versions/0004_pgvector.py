"""pgvector: descriptor vectors in PostgreSQL for a shared HNSW index (PostgreSQL only; a no-op
on SQLite, and on a server without the ``vector`` extension).

Schema ``vectors``, apart from the portable tables of the models:

- ``vectors.spaces``: one row per (collection, kind, config hash) with its vector length and
  whether its index is built (its ``seq`` column, a sync counter of an earlier design, is
  dropped by ``0005``);
- ``vectors.embeddings``: one ``vector`` per descriptor row (no fixed dimension in the column),
  deleted with it (``ON DELETE CASCADE``). Each space gets its own partial HNSW index on the
  expression ``embedding::vector(dim)``.

The rows and indexes are written by the store with the descriptors
(:mod:`service.store.embeddings`), and backfilled after the migrations for descriptors written
before.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16
"""

from __future__ import annotations

from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def _has_vector_extension() -> bool:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        return False
    found = bind.exec_driver_sql(
        "SELECT 1 FROM pg_available_extensions WHERE name = 'vector'"
    ).first()
    return found is not None


def upgrade() -> None:
    if not _has_vector_extension():
        return
    op.execute("CREATE EXTENSION IF NOT EXISTS vector")
    op.execute("CREATE SCHEMA IF NOT EXISTS vectors")
    op.execute(
        """
        CREATE TABLE vectors.spaces (
            id serial PRIMARY KEY,
            collection varchar(100) NOT NULL,
            kind varchar(32) NOT NULL,
            config_hash varchar(64) NOT NULL,
            dim integer NOT NULL,
            seq bigint NOT NULL DEFAULT -1,
            indexed boolean NOT NULL DEFAULT false,
            CONSTRAINT uq_spaces_collection_kind_config_hash UNIQUE (collection, kind, config_hash)
        )
        """
    )
    op.execute(
        """
        CREATE TABLE vectors.embeddings (
            descriptor_id integer PRIMARY KEY
                REFERENCES descriptors (id) ON DELETE CASCADE,
            space_id integer NOT NULL REFERENCES vectors.spaces (id) ON DELETE CASCADE,
            embedding vector NOT NULL
        )
        """
    )


def downgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        return
    op.execute("DROP SCHEMA IF EXISTS vectors CASCADE")
