"""Calibrations: one diagonal metric per (collection, kind, config hash), measured on the
collection's stored descriptors (``service.store.calibrated_metric``), versioned.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-22
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "calibrations",
        sa.Column("collection", sa.String(100), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("n_meshes", sa.Integer(), nullable=False),
        sa.Column("frozen", sa.Boolean(), nullable=False),
        sa.Column("method", sa.String(64), nullable=False),
        sa.Column("data", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["config_hash"],
            ["descriptor_configs.config_hash"],
            name="fk_calibrations_config_hash_descriptor_configs",
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("collection", "kind", "config_hash", name="pk_calibrations"),
    )


def downgrade() -> None:
    op.drop_table("calibrations")
