"""Registration of each scan to its target's reference scan, and the "moved" health alert.

- target_references: a target's reference scans (its first registered scan, then one per
  `crackwatch target rebase`), each with its frame in the target's registered frame.
- scan_registrations: per scan, its rigid transform to the reference scan, the move's
  size, the fit's residual, overlap and restart spread, and why it did not register.
- alerts.kind allows "moved" (the scanner moved beyond its tolerance since its reference).

Scans processed before this revision have no registration: their breaks were matched in
the scanner's frame, which is the registered frame of a scanner that never moved. The
first scan processed after it becomes its target's first reference.

Downgrading drops both tables and deletes the "moved" alerts (revision 0011 has no place
for them).

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0012"
down_revision = "0011"
branch_labels = None
depends_on = None

_OLD_KINDS = (
    "kind IN ('width', 'rate', 'change', 'no_scan', 'unreachable', 'few_points', 'fit_failed')"
)
_NEW_KINDS = (
    "kind IN ('width', 'rate', 'change', 'no_scan', 'unreachable', 'few_points', 'fit_failed', "
    "'moved')"
)


def upgrade() -> None:
    op.create_table(
        "target_references",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("frame", sa.JSON, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_target_references_target_id", "target_references", ["target_id"])
    op.create_table(
        "scan_registrations",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False, unique=True),
        sa.Column(
            "reference_id", sa.Integer, sa.ForeignKey("target_references.id"), nullable=False
        ),
        sa.Column("transform", sa.JSON),
        sa.Column("translation_m", sa.Float),
        sa.Column("rotation_rad", sa.Float),
        sa.Column("residual_m", sa.Float),
        sa.Column("overlap", sa.Float),
        sa.Column("spread_m", sa.Float),
        sa.Column("problem", sa.Text),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    with op.batch_alter_table("alerts") as batch:
        batch.drop_constraint("ck_alerts_kind", type_="check")
        batch.create_check_constraint("ck_alerts_kind", _NEW_KINDS)


def downgrade() -> None:
    op.execute("DELETE FROM alerts WHERE kind = 'moved'")
    with op.batch_alter_table("alerts") as batch:
        batch.drop_constraint("ck_alerts_kind", type_="check")
        batch.create_check_constraint("ck_alerts_kind", _OLD_KINDS)
    op.drop_table("scan_registrations")
    op.drop_index("ix_target_references_target_id", "target_references")
    op.drop_table("target_references")
