"""Alert tiers (warning, alarm) and target- and scanner-level health alerts.

- alerts.level: "warning" or "alarm"; the alerts raised before tiers existed
  had one threshold, the alarm, and become alarms. alerts.escalated_at: when a
  warning became an alarm.
- alerts.break_id, scan_id, last_scan_id may be NULL (a target's or a
  scanner's alert: no scan for N intervals, scanner unreachable, few points,
  surface fit failed); alerts.scanner_id names the scanner of the scanner's
  kinds; alerts.cleared_at, when a health alert's condition ended. The kinds
  allowed grow by the health kinds; an index finds a target's open alert of a kind.
- targets.interval_s and no_scan_intervals: the schedule the daemon runs a
  target on, so that the store alone tells a target that has delivered nothing
  for N intervals.

Downgrading deletes the health alerts (revision 0008 has no place for them; they
are raised again by the daemon when their condition holds) and keeps the tiers'
alerts as they are, without their level.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

_OLD_KINDS = "kind IN ('width', 'rate', 'change')"
_NEW_KINDS = (
    "kind IN ('width', 'rate', 'change', 'no_scan', 'unreachable', 'few_points', 'fit_failed')"
)


def upgrade() -> None:
    with op.batch_alter_table("targets") as batch:
        batch.add_column(sa.Column("interval_s", sa.Float))
        batch.add_column(sa.Column("no_scan_intervals", sa.Float))
    with op.batch_alter_table("alerts") as batch:
        batch.add_column(sa.Column("level", sa.String(16), nullable=False, server_default="alarm"))
        batch.add_column(sa.Column("escalated_at", sa.DateTime(timezone=True)))
        batch.add_column(sa.Column("cleared_at", sa.DateTime(timezone=True)))
        batch.add_column(
            sa.Column(
                "scanner_id",
                sa.Integer,
                sa.ForeignKey("scanners.id", name="fk_alerts_scanner_id"),
            )
        )
        for column in ("break_id", "scan_id", "last_scan_id"):
            batch.alter_column(column, existing_type=sa.Integer, nullable=True)
        batch.drop_constraint("ck_alerts_kind", type_="check")
        batch.create_check_constraint("ck_alerts_kind", _NEW_KINDS)
        batch.create_check_constraint("ck_alerts_level", "level IN ('warning', 'alarm')")
    with op.batch_alter_table("alerts") as batch:
        batch.alter_column("level", existing_type=sa.String(16), server_default=None)
    op.create_index("ix_alerts_target_kind", "alerts", ["target_id", "kind"])


def downgrade() -> None:
    op.drop_index("ix_alerts_target_kind", "alerts")
    op.execute("DELETE FROM alerts WHERE break_id IS NULL")
    with op.batch_alter_table("alerts") as batch:
        batch.drop_constraint("ck_alerts_level", type_="check")
        batch.drop_constraint("ck_alerts_kind", type_="check")
        batch.create_check_constraint("ck_alerts_kind", _OLD_KINDS)
        batch.drop_constraint("fk_alerts_scanner_id", type_="foreignkey")
        for column in ("scanner_id", "cleared_at", "escalated_at", "level"):
            batch.drop_column(column)
        for column in ("break_id", "scan_id", "last_scan_id"):
            batch.alter_column(column, existing_type=sa.Integer, nullable=False)
    with op.batch_alter_table("targets") as batch:
        batch.drop_column("no_scan_intervals")
        batch.drop_column("interval_s")
