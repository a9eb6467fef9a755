"""An index that holds what `status` counts of each target's scans.

`status` counts each target's scans by state and takes the latest time. Through the
(target_id, time) index every scan row is fetched (a target's rows are spread over the
whole table, one hourly scan among many targets'); (target_id, status, time) answers the
same GROUP BY from the index alone (benchmarks/RESULTS.md, bench_serve).

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-21
"""

from __future__ import annotations

from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_scans_target_status_time", "scans", ["target_id", "status", "time"])


def downgrade() -> None:
    op.drop_index("ix_scans_target_status_time", "scans")
