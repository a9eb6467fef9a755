"""When a daemon first scheduled each target, so that one that never delivers a scan is told.

"No scan for N intervals" counted from a target's last scan; a target that never
delivered one had nothing to count from. targets.scheduled_at is the time a
daemon first put it on a schedule (set_schedule keeps the first); NULL for the
targets of older stores until a daemon schedules them again.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0015"
down_revision = "0014"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("targets", sa.Column("scheduled_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("targets") as batch:
        batch.drop_column("scheduled_at")
