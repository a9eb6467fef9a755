"""Each target's scans counted by status, kept by triggers on the scans table.

`status` counted every scan of every target on each read (the dashboard's
target health with it). target_scan_counts holds those counts, a row a
(target, status), filled here from the scans and kept from now on by triggers
(scancounts.py; the DDL is frozen here as this revision made it).

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0013"
down_revision = "0012"
branch_labels = None
depends_on = None

SQLITE_TRIGGERS = (
    """CREATE TRIGGER tr_scans_counted_insert AFTER INSERT ON scans BEGIN
    INSERT INTO target_scan_counts (target_id, status, scans)
    VALUES (NEW.target_id, NEW.status, 1)
    ON CONFLICT (target_id, status) DO UPDATE SET scans = scans + 1;
END""",
    """CREATE TRIGGER tr_scans_counted_delete AFTER DELETE ON scans BEGIN
    UPDATE target_scan_counts SET scans = scans - 1
    WHERE target_id = OLD.target_id AND status = OLD.status;
END""",
    """CREATE TRIGGER tr_scans_counted_update AFTER UPDATE OF status, target_id ON scans
WHEN OLD.status IS NOT NEW.status OR OLD.target_id IS NOT NEW.target_id BEGIN
    UPDATE target_scan_counts SET scans = scans - 1
    WHERE target_id = OLD.target_id AND status = OLD.status;
    INSERT INTO target_scan_counts (target_id, status, scans)
    VALUES (NEW.target_id, NEW.status, 1)
    ON CONFLICT (target_id, status) DO UPDATE SET scans = scans + 1;
END""",
)
POSTGRESQL_TRIGGERS = (
    """CREATE FUNCTION count_scans() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF TG_OP IN ('UPDATE', 'DELETE') THEN
        UPDATE target_scan_counts SET scans = scans - 1
        WHERE target_id = OLD.target_id AND status = OLD.status;
    END IF;
    IF TG_OP IN ('UPDATE', 'INSERT') THEN
        INSERT INTO target_scan_counts (target_id, status, scans)
        VALUES (NEW.target_id, NEW.status, 1)
        ON CONFLICT (target_id, status)
        DO UPDATE SET scans = target_scan_counts.scans + 1;
    END IF;
    RETURN NULL;
END $$""",
    """CREATE TRIGGER tr_scans_counted AFTER INSERT OR DELETE OR UPDATE OF status, target_id
ON scans FOR EACH ROW EXECUTE FUNCTION count_scans()""",
)


def upgrade() -> None:
    op.create_table(
        "target_scan_counts",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("target_id", sa.Integer, sa.ForeignKey("targets.id"), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("scans", sa.Integer, nullable=False),
        sa.UniqueConstraint("target_id", "status", name="uq_target_scan_counts_target_status"),
    )
    op.execute(
        "INSERT INTO target_scan_counts (target_id, status, scans) "
        "SELECT target_id, status, COUNT(*) FROM scans GROUP BY target_id, status "
        "ORDER BY target_id, status"
    )
    postgresql = op.get_bind().dialect.name == "postgresql"
    for statement in POSTGRESQL_TRIGGERS if postgresql else SQLITE_TRIGGERS:
        op.execute(statement)


def downgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER tr_scans_counted ON scans")
        op.execute("DROP FUNCTION count_scans()")
    else:
        for name in ("insert", "delete", "update"):
            op.execute(f"DROP TRIGGER tr_scans_counted_{name}")
    op.drop_table("target_scan_counts")
