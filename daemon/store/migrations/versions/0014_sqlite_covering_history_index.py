"""On SQLite, a break's history from the index alone.

PostgreSQL's ix_measurements_history holds the columns a history reads
(INCLUDE); SQLite has no INCLUDE, so its history read fetched a table row per
measurement, one break's rows spread over the whole file (a page each). This
index has those columns in its key on SQLite: one break's history, and the
refresh of its summary after each scan, read one range of it. Nothing on
PostgreSQL.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-21
"""

from __future__ import annotations

from alembic import op

revision = "0014"
down_revision = "0013"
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
    if op.get_bind().dialect.name == "sqlite":
        op.create_index(
            "ix_measurements_history_covering",
            "measurements",
            ["break_id", "method", "scan_time", *HISTORY_COLUMNS],
        )


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        op.drop_index("ix_measurements_history_covering", table_name="measurements")
