"""Listing indexes: pages of ``GET /v1/meshes`` (ordered by created_at, id) read from an index,
with or without a collection filter, instead of sorting the whole table.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

from __future__ import annotations

from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_meshes_created_at_id", "meshes", ["created_at", "id"])
    op.create_index(
        "ix_meshes_collection_created_at_id", "meshes", ["collection", "created_at", "id"]
    )
    op.drop_index("ix_meshes_collection_created_at", table_name="meshes")


def downgrade() -> None:
    op.create_index("ix_meshes_collection_created_at", "meshes", ["collection", "created_at"])
    op.drop_index("ix_meshes_collection_created_at_id", table_name="meshes")
    op.drop_index("ix_meshes_created_at_id", table_name="meshes")
