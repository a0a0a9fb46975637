"""Mesh counter per collection: ``collection_state.n_meshes``, the total of an unfiltered listing
read from one row instead of counting the collection's index.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("collection_state") as batch:
        batch.add_column(sa.Column("n_meshes", sa.BigInteger(), nullable=False, server_default="0"))
    # every collection holding meshes gets its row, then its count
    op.execute(
        "INSERT INTO collection_state (collection, seq, generation, n_meshes, updated_at) "
        "SELECT DISTINCT m.collection, 0, 0, 0, CURRENT_TIMESTAMP FROM meshes m "
        "WHERE NOT EXISTS (SELECT 1 FROM collection_state c WHERE c.collection = m.collection)"
    )
    op.execute(
        "UPDATE collection_state SET n_meshes = (SELECT COUNT(*) FROM meshes m "
        "WHERE m.collection = collection_state.collection)"
    )


def downgrade() -> None:
    with op.batch_alter_table("collection_state") as batch:
        batch.drop_column("n_meshes")
