"""A break's history by one index, and the methods' scan counts kept as rows are written.

- measurements.scan_time: the time of the measurement's scan (scans.time,
  which never changes once recorded), so that one break's history under one
  method is a range of the new index ix_measurements_history (break_id,
  method, scan_time) in time order, without reading the scans; on PostgreSQL
  the index also holds the columns the history reads (an index-only scan).
- target_methods: per target and method, the scans that method measured and
  its first measurement's id; targets.measured_scans: the scans any method
  measured. methods.py chose each target's method by counting the target's
  measurements on every read; these rows are what those counts were, kept up
  to date by record_measurements in the transaction that writes the rows.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

HISTORY_COLUMNS = (
    "scan_id",
    "width_median_m",
    "width_sigma_m",
    "length_m",
    "depth_m",
    "change_m",
    "change_sigma_m",
    "reference_id",
)


def upgrade() -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    with op.batch_alter_table("measurements") as batch:
        batch.add_column(sa.Column("scan_time", sa.DateTime(timezone=True)))
    if postgresql:
        op.execute(
            "UPDATE measurements SET scan_time = s.time FROM scans s "
            "WHERE s.id = measurements.scan_id"
        )
    else:
        op.execute(
            "UPDATE measurements SET scan_time = "
            "(SELECT s.time FROM scans s WHERE s.id = measurements.scan_id)"
        )
    with op.batch_alter_table("measurements") as batch:
        batch.alter_column("scan_time", existing_type=sa.DateTime(timezone=True), nullable=False)
    op.create_index(
        "ix_measurements_history",
        "measurements",
        ["break_id", "method", "scan_time"],
        postgresql_include=list(HISTORY_COLUMNS),
    )
    op.create_table(
        "target_methods",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("scans", sa.Integer, nullable=False),
        sa.Column("first_measurement_id", sa.Integer, nullable=False),
        sa.UniqueConstraint("target_id", "method", name="uq_target_methods_target_method"),
    )
    op.execute(
        "INSERT INTO target_methods (target_id, method, scans, first_measurement_id) "
        "SELECT b.target_id, m.method, COUNT(DISTINCT m.scan_id), MIN(m.id) "
        "FROM measurements m JOIN breaks b ON b.id = m.break_id "
        "GROUP BY b.target_id, m.method ORDER BY b.target_id, MIN(m.id)"
    )
    with op.batch_alter_table("targets") as batch:
        batch.add_column(
            sa.Column("measured_scans", sa.Integer, nullable=False, server_default="0")
        )
    op.execute(
        "UPDATE targets SET measured_scans = (SELECT COUNT(DISTINCT m.scan_id) "
        "FROM measurements m JOIN breaks b ON b.id = m.break_id WHERE b.target_id = targets.id)"
    )


def downgrade() -> None:
    with op.batch_alter_table("targets") as batch:
        batch.drop_column("measured_scans")
    op.drop_table("target_methods")
    op.drop_index("ix_measurements_history", table_name="measurements")
    with op.batch_alter_table("measurements") as batch:
        batch.drop_column("scan_time")
