"""pgvector: descriptor vectors in PostgreSQL for a shared HNSW index (a no-op as a migration).

The ``vectors`` schema (``vectors.spaces``, ``vectors.embeddings`` with one ``vector`` per
descriptor row, a partial HNSW index per space) is created by the start-up of the pgvector
neighbour backend (:func:`service.store.embeddings.create_schema`, after the check that the
server's extension runs) and only then: a migration run for the exact or graph backends never
needs the ``vector`` extension, so a server without it, or with a pgvector library that cannot
run on its CPU, migrates and serves them. Choosing pgvector later creates the schema and
backfills the embeddings. Databases upgraded by an earlier version of this revision, which
created the schema wherever the extension was available, keep it (``0005`` brings it to the
current shape).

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


def upgrade() -> None:
    pass


def downgrade() -> None:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        return
    op.execute("DROP SCHEMA IF EXISTS vectors CASCADE")
