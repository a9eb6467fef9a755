"""Scanners, reconstructions, break identity and alerts.

- scanners, and scans.scanner_id and scans.settings (NULL for older scans);
- reconstructions, with scans.alpha moved there (one row per scan that had one);
- breaks.status, merged_into_id, split_from_id, and the latest centreline and
  median width cached on the break (filled from each break's latest
  measurement, so matching never reads the measurements again);
- alerts.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-20
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "scanners",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(200), nullable=False, unique=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "reconstructions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False, unique=True),
        sa.Column("alpha_m", sa.Float, nullable=False),
        sa.Column("n_points", sa.Integer),
        sa.Column("n_vertices", sa.Integer),
        sa.Column("n_faces", sa.Integer),
        sa.Column("seconds", sa.JSON),
        sa.Column("mesh_path", sa.String(1024)),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.execute(
        "INSERT INTO reconstructions (scan_id, alpha_m, created_at) "
        "SELECT id, alpha, created_at FROM scans WHERE alpha IS NOT NULL"
    )
    with op.batch_alter_table("scans") as batch:
        batch.add_column(sa.Column("scanner_id", sa.Integer))
        batch.add_column(sa.Column("settings", sa.JSON))
        batch.create_foreign_key("fk_scans_scanner_id", "scanners", ["scanner_id"], ["id"])
        batch.drop_column("alpha")

    with op.batch_alter_table("breaks") as batch:
        batch.add_column(
            sa.Column("status", sa.String(16), nullable=False, server_default="active")
        )
        batch.add_column(sa.Column("merged_into_id", sa.Integer))
        batch.add_column(sa.Column("split_from_id", sa.Integer))
        batch.add_column(sa.Column("centerline", sa.JSON))
        batch.add_column(sa.Column("width_m", sa.Float))
        batch.create_check_constraint("ck_breaks_status", "status IN ('active', 'merged')")
        batch.create_foreign_key("fk_breaks_merged_into_id", "breaks", ["merged_into_id"], ["id"])
        batch.create_foreign_key("fk_breaks_split_from_id", "breaks", ["split_from_id"], ["id"])
    # Each break's latest measurement by scan time (ties by scan id), as matching wants it.
    op.execute(
        """
        UPDATE breaks SET
            centerline = (SELECT m.centerline FROM measurements m JOIN scans s ON s.id = m.scan_id
                          WHERE m.break_id = breaks.id ORDER BY s.time DESC, s.id DESC LIMIT 1),
            width_m = (SELECT m.width_median_m FROM measurements m JOIN scans s ON s.id = m.scan_id
                       WHERE m.break_id = breaks.id ORDER BY s.time DESC, s.id DESC LIMIT 1)
        """
    )

    op.create_table(
        "alerts",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("break_id", sa.Integer, sa.ForeignKey("breaks.id"), nullable=False),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("last_scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("uncertainty", sa.Float, nullable=False),
        sa.Column("threshold", sa.Float, nullable=False),
        sa.Column("message", sa.Text, nullable=False),
        sa.Column("raised_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("acknowledged_at", sa.DateTime(timezone=True)),
        sa.CheckConstraint("kind IN ('width', 'rate', 'change')", name="ck_alerts_kind"),
    )
    op.create_index("ix_alerts_break_kind", "alerts", ["break_id", "kind"])
    op.create_index("ix_alerts_open", "alerts", ["acknowledged_at", "raised_at"])


def downgrade() -> None:
    op.drop_index("ix_alerts_open", "alerts")
    op.drop_index("ix_alerts_break_kind", "alerts")
    op.drop_table("alerts")
    with op.batch_alter_table("breaks") as batch:
        batch.drop_constraint("fk_breaks_split_from_id", type_="foreignkey")
        batch.drop_constraint("fk_breaks_merged_into_id", type_="foreignkey")
        batch.drop_constraint("ck_breaks_status", type_="check")
        for column in ("width_m", "centerline", "split_from_id", "merged_into_id", "status"):
            batch.drop_column(column)
    with op.batch_alter_table("scans") as batch:
        batch.add_column(sa.Column("alpha", sa.Float))
        batch.drop_constraint("fk_scans_scanner_id", type_="foreignkey")
        batch.drop_column("settings")
        batch.drop_column("scanner_id")
    op.execute(
        "UPDATE scans SET alpha = "
        "(SELECT alpha_m FROM reconstructions r WHERE r.scan_id = scans.id)"
    )
    op.drop_table("reconstructions")
    op.drop_table("scanners")
