"""pgvector spaces lose their ``seq`` column: embeddings are written in the descriptors' own
transaction, so no query-time sync counter is kept (PostgreSQL with ``0004`` only; a no-op
elsewhere).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-20
"""

from __future__ import annotations

from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def _has_spaces() -> bool:
    bind = op.get_bind()
    if bind.dialect.name != "postgresql":
        return False
    return bind.exec_driver_sql("SELECT to_regclass('vectors.spaces')").scalar() is not None


def upgrade() -> None:
    if _has_spaces():
        op.execute("ALTER TABLE vectors.spaces DROP COLUMN IF EXISTS seq")


def downgrade() -> None:
    if _has_spaces():
        op.execute(
            "ALTER TABLE vectors.spaces ADD COLUMN IF NOT EXISTS seq bigint NOT NULL DEFAULT -1"
        )
