"""Repairs stored with each mesh: ``meshes.repairs``, the loader's record of what it changed in
the file's mesh (JSON object, name -> count; NULL for meshes stored before it was kept).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("meshes") as batch:
        batch.add_column(sa.Column("repairs", sa.Text(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("meshes") as batch:
        batch.drop_column("repairs")
