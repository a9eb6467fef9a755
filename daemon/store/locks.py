"""Locks on a shared PostgreSQL database: the schema's, each target's, a target's breaks.

Two-key advisory locks, the first key naming what is locked:

- `SCHEMA`: a migration holds it for its transaction (`schema_lock`), so two
  `crackwatch db upgrade` (or starting daemons) never migrate at once: the
  second waits, then finds the schema current;
- `TARGET`: a daemon holds one per target it owns, by target id, on a
  connection of its own for as long as it runs (`try_target_lock`); the
  server drops it when that connection ends, a killed daemon's included.

`lock_scan_target` row-locks the target of a scan (SELECT ... FOR UPDATE) for
the transaction that numbers and matches its breaks, so two writers of one
target (a misconfigured pair of daemons, recovery beside a cycle) take turns
and the second sees the first's breaks; on SQLite the statement is a plain
read, the write transaction's BEGIN IMMEDIATE already serialising writers.

`lock_holder` says who holds a target's lock (the holding connection's
`application_name`, host and start), for the message a second daemon gets.
SQLite needs none of this: its file lock serialises writers (db.py), and
ownership on one host is a file lock (ownership.py).

This module takes and reads locks only; it decides nothing.
"""

from __future__ import annotations

from sqlalchemy import Connection, bindparam, select, text

from crackwatch.daemon.store.models import ScanRecord, Target

# pg_advisory_lock(int4, int4): the first key; crackwatch's own range, unlikely
# to meet another application's on the same database.
SCHEMA = 0x4357_0001
TARGET = 0x4357_0002


def schema_lock(conn: Connection) -> None:
    """Wait for the schema lock; it is released when the transaction ends."""
    conn.execute(text("SELECT pg_advisory_xact_lock(CAST(:k AS integer), 0)"), {"k": SCHEMA})


_SCAN_TARGET = (
    select(Target.id)
    .join(ScanRecord, ScanRecord.target_id == Target.id)
    .where(ScanRecord.id == bindparam("scan_id"))
    .with_for_update(of=Target)
)


def lock_scan_target(conn: Connection, scan_id: int) -> None:
    """Hold the row of a scan's target until the transaction ends (no row: nothing held)."""
    conn.execute(_SCAN_TARGET, {"scan_id": scan_id})


def try_target_lock(conn: Connection, target_id: int) -> bool:
    """Take the session lock of a target unless another connection holds it."""
    got = conn.execute(
        text("SELECT pg_try_advisory_lock(CAST(:k AS integer), CAST(:id AS integer))"),
        {"k": TARGET, "id": target_id},
    ).scalar_one()
    return bool(got)


def release_target_lock(conn: Connection, target_id: int) -> None:
    conn.execute(
        text("SELECT pg_advisory_unlock(CAST(:k AS integer), CAST(:id AS integer))"),
        {"k": TARGET, "id": target_id},
    )


def lock_holder(conn: Connection, target_id: int) -> str | None:
    """Who holds a target's lock: "name (client, connected at)", or None if nobody."""
    row = conn.execute(
        text(
            "SELECT a.application_name, a.client_addr, a.backend_start, a.pid "
            "FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
            "WHERE l.locktype = 'advisory' AND l.granted "
            "AND l.classid::bigint = :k AND l.objid::bigint = :id AND l.objsubid = 2"
        ),
        {"k": TARGET, "id": target_id},
    ).first()
    if row is None:
        return None
    name, client, started, pid = row
    where = "a local socket" if client is None else str(client)
    return f"{name or 'an unnamed client'} (server pid {pid}, from {where}, since {started})"
