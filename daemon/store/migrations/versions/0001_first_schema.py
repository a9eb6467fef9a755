"""The first schema: targets, scans, breaks, measurements (as created before migrations).

Databases made by the first release's `create_all` have exactly these tables
and no alembic_version; `migrate.upgrade` stamps them with this revision.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "targets",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
    )
    op.create_table(
        "scans",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("time", sa.DateTime(timezone=True), nullable=False),
        sa.Column("path", sa.String(1024), nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("step_rad", sa.Float),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("error", sa.Text),
        sa.Column("alpha", sa.Float),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("target_id", "time", name="uq_scans_target_time"),
        sa.CheckConstraint("status IN ('kept', 'processed', 'failed')", name="ck_scans_status"),
    )
    op.create_index("ix_scans_status_time", "scans", ["status", "time"])
    op.create_table(
        "breaks",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("number", sa.Integer, nullable=False),
        sa.Column("label", sa.String(16), nullable=False),
        sa.Column("first_seen", sa.DateTime(timezone=True), nullable=False),
        sa.Column("last_seen", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("target_id", "label", name="uq_breaks_target_label"),
        sa.UniqueConstraint("target_id", "number", name="uq_breaks_target_number"),
    )
    op.create_table(
        "measurements",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("break_id", sa.Integer, sa.ForeignKey("breaks.id"), nullable=False),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("width_median_m", sa.Float, nullable=False),
        sa.Column("width_mean_m", sa.Float, nullable=False),
        sa.Column("width_max_m", sa.Float, nullable=False),
        sa.Column("width_sigma_m", sa.Float, nullable=False),
        sa.Column("length_m", sa.Float, nullable=False),
        sa.Column("depth_m", sa.Float, nullable=False),
        sa.Column("n_points", sa.Integer, nullable=False),
        sa.Column("centerline", sa.JSON, nullable=False),
        sa.Column("width_profile_m", sa.JSON, nullable=False),
        sa.UniqueConstraint("break_id", "scan_id", name="uq_measurements_break_scan"),
    )
    op.create_index("ix_measurements_scan", "measurements", ["scan_id"])


def downgrade() -> None:
    op.drop_table("measurements")
    op.drop_table("breaks")
    op.drop_table("scans")
    op.drop_table("targets")
