"""Monitoring cycles as a recorded state machine.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-12
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "cycles",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("attempts", sa.Integer, nullable=False),
        sa.Column("error", sa.Text),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id")),
        sa.CheckConstraint(
            "state IN ('acquiring', 'kept', 'reconstructed', 'measured', 'recorded', 'failed')",
            name="ck_cycles_state",
        ),
    )
    op.create_index("ix_cycles_target_started", "cycles", ["target_id", "started_at"])
    op.create_index("ix_cycles_state", "cycles", ["state"])


def downgrade() -> None:
    op.drop_index("ix_cycles_state", "cycles")
    op.drop_index("ix_cycles_target_started", "cycles")
    op.drop_table("cycles")
