"""Each break's summary (latest figures and growth rate under a method), a row a break.

A page that lists every break reads one row a break instead of every measurement
(summaries.py keeps the rows). The rows of existing breaks are computed here, under
each target's method (the rule of methods.py over the target_methods counts), from
the measurements as `history.break_history` reads them and with the same trend
(`BreakSeries.trend`), so an upgraded store reads as one written since.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from crackwatch.daemon.store.history import series_of_rows
from crackwatch.daemon.store.models import UTCDateTime
from crackwatch.daemon.store.summaries import summary_values

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None

# One break's measurements under one method as history.py selects them, oldest first.
HISTORY = sa.text(
    "SELECT m.scan_time, m.scan_id, m.width_median_m, m.width_sigma_m, m.length_m, "
    "m.depth_m, m.change_m, m.change_sigma_m, m.method, "
    "COALESCE(r.width_median_m, m.width_median_m), COALESCE(r.width_sigma_m, m.width_sigma_m) "
    "FROM measurements m LEFT OUTER JOIN measurements r ON r.id = m.reference_id "
    "WHERE m.break_id = :break_id AND m.method = :method ORDER BY m.scan_time, m.scan_id"
)
# Each target's method: the one that measured most scans, the newest on a tie.
METHODS = sa.text(
    "SELECT target_id, method FROM target_methods ORDER BY target_id, scans, first_measurement_id"
)


def _summaries_table() -> sa.Table:
    return sa.table(
        "break_summaries",
        sa.column("break_id", sa.Integer),
        sa.column("method", sa.String),
        sa.column("measurements", sa.Integer),
        sa.column("last_scan_id", sa.Integer),
        sa.column("last_time", UTCDateTime()),
        *(
            sa.column(name, sa.Float)
            for name in (
                "width_mm",
                "width_sigma_mm",
                "length_mm",
                "depth_mm",
                "rate_mm_per_day",
                "rate_se_mm_per_day",
                "rate_ci95_low_mm_per_day",
                "rate_ci95_high_mm_per_day",
                "rate_sigma_mm_per_day",
            )
        ),
    )


def upgrade() -> None:
    op.create_table(
        "break_summaries",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("break_id", sa.Integer, sa.ForeignKey("breaks.id"), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("measurements", sa.Integer, nullable=False),
        sa.Column("last_scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("last_time", sa.DateTime(timezone=True), nullable=False),
        sa.Column("width_mm", sa.Float, nullable=False),
        sa.Column("width_sigma_mm", sa.Float, nullable=False),
        sa.Column("length_mm", sa.Float, nullable=False),
        sa.Column("depth_mm", sa.Float, nullable=False),
        sa.Column("rate_mm_per_day", sa.Float),
        sa.Column("rate_se_mm_per_day", sa.Float),
        sa.Column("rate_ci95_low_mm_per_day", sa.Float),
        sa.Column("rate_ci95_high_mm_per_day", sa.Float),
        sa.Column("rate_sigma_mm_per_day", sa.Float),
        sa.UniqueConstraint("break_id", "method", name="uq_break_summaries_break_method"),
    )
    _backfill(op.get_bind())


def _backfill(conn: sa.Connection) -> None:
    """A summary for every break with measurements under its target's method."""
    # Ordered so that the last row of a target is its method.
    methods = dict(conn.execute(METHODS).all())
    table = _summaries_table()
    breaks = conn.execute(
        sa.text("SELECT b.id, b.target_id, t.name, b.label FROM breaks b "
                "JOIN targets t ON t.id = b.target_id ORDER BY b.id")
    ).all()  # fmt: skip
    for break_id, target_id, target, label in breaks:
        method = methods.get(target_id)
        if method is None:
            continue
        rows = conn.execute(HISTORY, {"break_id": break_id, "method": method}).all()
        values = summary_values(series_of_rows(target, label, rows, method))
        if values is not None:
            conn.execute(table.insert(), [{"break_id": break_id, **values}])


def downgrade() -> None:
    op.drop_table("break_summaries")
