"""Each target's scans counted by status, kept by the database itself as scans are written.

`status` (and the dashboard's target health) counted every scan of every
target on each read. The table target_scan_counts holds those counts, one row
a (target, status), kept by triggers on the scans table (an insert, a delete,
a change of status or target), so every writer keeps them right without
knowing of them: the daemon, recovery, reprocessing, `db copy`, a hand-made
fix. The triggers are created by migration 0013 and, for a database made
fresh from the models, by the DDL below (`install`, once the models' tables are made);
a change here needs a migration that recreates them.

`db copy` copies the scans and lets the destination's triggers count them
(the table is marked derived: copied by its triggers, verified row by row).

SQLite and PostgreSQL; one query (`counted`, what a copy is verified by).
"""

from __future__ import annotations

from sqlalchemy import DDL, Connection, MetaData, Table, event, text

DERIVED = "derived"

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


def install(metadata: MetaData, counts: Table) -> None:
    """Create the triggers whenever the models' tables are created (`create_all`: after all
    of them, the scans' and the counts' both there); mark `counts` derived."""
    for statement in SQLITE_TRIGGERS:
        event.listen(metadata, "after_create", DDL(statement).execute_if(dialect="sqlite"))
    for statement in POSTGRESQL_TRIGGERS:
        event.listen(metadata, "after_create", DDL(statement).execute_if(dialect="postgresql"))
    counts.info[DERIVED] = True


def counted(conn: Connection) -> dict[tuple[int, str], int]:
    """The counts held, by (target id, status), those of nought left out: what two
    databases with the same scans hold alike, whatever order their rows were made in."""
    rows = conn.execute(
        text("SELECT target_id, status, scans FROM target_scan_counts WHERE scans <> 0")
    )
    return {(int(t), str(s)): int(n) for t, s, n in rows}
