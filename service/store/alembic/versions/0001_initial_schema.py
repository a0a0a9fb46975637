"""Initial schema: blobs, meshes, descriptor configs, descriptors, spectra, jobs, collection state.

Revision ID: 0001
Revises:
Create Date: 2025-01-01
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

_STATUS = "status IN ('queued', 'running', 'done', 'failed')"


def upgrade() -> None:
    op.create_table(
        "blobs",
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("sha256", name="pk_blobs"),
    )
    op.create_table(
        "descriptor_configs",
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("version", sa.String(32), nullable=False),
        sa.Column("config_json", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("config_hash", name="pk_descriptor_configs"),
    )
    op.create_table(
        "collection_state",
        sa.Column("collection", sa.String(100), nullable=False),
        sa.Column("seq", sa.BigInteger(), nullable=False),
        sa.Column("generation", sa.BigInteger(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("collection", name="pk_collection_state"),
    )
    op.create_table(
        "meshes",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("name", sa.String(255), nullable=False),
        sa.Column("label", sa.String(255), nullable=True),
        sa.Column("collection", sa.String(100), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("format", sa.String(8), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("n_vertices", sa.Integer(), nullable=False),
        sa.Column("n_faces", sa.Integer(), nullable=False),
        sa.Column("genus", sa.Integer(), nullable=False),
        sa.Column("n_boundaries", sa.Integer(), nullable=False),
        sa.Column("n_components", sa.Integer(), nullable=False),
        sa.Column("euler_characteristic", sa.Integer(), nullable=False),
        sa.Column("area", sa.Float(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_meshes"),
        sa.UniqueConstraint("collection", "sha256", name="uq_meshes_collection_sha256"),
        sa.ForeignKeyConstraint(
            ["sha256"], ["blobs.sha256"], name="fk_meshes_sha256_blobs", ondelete="RESTRICT"
        ),
        sa.CheckConstraint(_STATUS, name=op.f("ck_meshes_status")),
    )
    op.create_index("ix_meshes_collection_label", "meshes", ["collection", "label"])
    op.create_index("ix_meshes_collection_created_at", "meshes", ["collection", "created_at"])
    op.create_index("ix_meshes_sha256", "meshes", ["sha256"])

    op.create_table(
        "descriptors",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("mesh_id", sa.String(32), nullable=False),
        sa.Column("collection", sa.String(100), nullable=False),
        sa.Column("kind", sa.String(32), nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("dim", sa.Integer(), nullable=False),
        sa.Column("vector", sa.LargeBinary(), nullable=False),
        sa.Column("seq", sa.BigInteger(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_descriptors"),
        sa.UniqueConstraint(
            "mesh_id", "kind", "config_hash", name="uq_descriptors_mesh_id_kind_config_hash"
        ),
        sa.ForeignKeyConstraint(
            ["mesh_id"], ["meshes.id"], name="fk_descriptors_mesh_id_meshes", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["config_hash"],
            ["descriptor_configs.config_hash"],
            name="fk_descriptors_config_hash_descriptor_configs",
            ondelete="RESTRICT",
        ),
    )
    op.create_index(
        "ix_descriptors_collection_kind_config_hash_seq",
        "descriptors",
        ["collection", "kind", "config_hash", "seq"],
    )

    op.create_table(
        "spectra",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("mesh_id", sa.String(32), nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("data", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_spectra"),
        sa.UniqueConstraint("mesh_id", "config_hash", name="uq_spectra_mesh_id_config_hash"),
        sa.ForeignKeyConstraint(
            ["mesh_id"], ["meshes.id"], name="fk_spectra_mesh_id_meshes", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["config_hash"],
            ["descriptor_configs.config_hash"],
            name="fk_spectra_config_hash_descriptor_configs",
            ondelete="RESTRICT",
        ),
    )

    op.create_table(
        "jobs",
        sa.Column("id", sa.String(32), nullable=False),
        sa.Column("mesh_id", sa.String(32), nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("lease_owner", sa.String(128), nullable=True),
        sa.Column("lease_token", sa.String(32), nullable=True),
        sa.Column("lease_expires_at", sa.DateTime(), nullable=True),
        sa.Column("error_code", sa.String(64), nullable=True),
        sa.Column("error_message", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("updated_at", sa.DateTime(), nullable=False),
        sa.Column("started_at", sa.DateTime(), nullable=True),
        sa.Column("finished_at", sa.DateTime(), nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_jobs"),
        sa.ForeignKeyConstraint(
            ["mesh_id"], ["meshes.id"], name="fk_jobs_mesh_id_meshes", ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["config_hash"],
            ["descriptor_configs.config_hash"],
            name="fk_jobs_config_hash_descriptor_configs",
            ondelete="RESTRICT",
        ),
        sa.CheckConstraint(_STATUS, name=op.f("ck_jobs_status")),
    )
    op.create_index("ix_jobs_status_lease_expires_at", "jobs", ["status", "lease_expires_at"])
    op.create_index("ix_jobs_mesh_id", "jobs", ["mesh_id"])


def downgrade() -> None:
    op.drop_index("ix_jobs_mesh_id", table_name="jobs")
    op.drop_index("ix_jobs_status_lease_expires_at", table_name="jobs")
    op.drop_table("jobs")
    op.drop_table("spectra")
    op.drop_index("ix_descriptors_collection_kind_config_hash_seq", table_name="descriptors")
    op.drop_table("descriptors")
    op.drop_index("ix_meshes_sha256", table_name="meshes")
    op.drop_index("ix_meshes_collection_created_at", table_name="meshes")
    op.drop_index("ix_meshes_collection_label", table_name="meshes")
    op.drop_table("meshes")
    op.drop_table("collection_state")
    op.drop_table("descriptor_configs")
    op.drop_table("blobs")
