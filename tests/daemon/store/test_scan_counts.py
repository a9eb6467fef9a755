"""The scans' counts by target and status (scancounts.py): kept by the database's triggers
through every kind of write, filled by migration 0013, on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

from sqlalchemy import text
from test_store_identity import crack

from crackwatch.daemon.store import (
    KeptScan,
    head_revision,
    mark_scan,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.migrate import downgrade
from crackwatch.daemon.store.scancounts import counted
from crackwatch.daemon.store.status import status

T0 = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
HOUR = dt.timedelta(hours=1)


def _scan(store: Store, target: str, hour: int) -> int:
    return record_scan(store, KeptScan(target, T0 + hour * HOUR, f"{hour}.ptx", "0" * 64, 9, None))


def _by_group(store: Store) -> dict[tuple[int, str], int]:
    """The counts the slow way: every scan read."""
    with store.connection() as conn:
        rows = conn.execute(
            text("SELECT target_id, status, COUNT(*) FROM scans GROUP BY target_id, status")
        )
        return {(int(t), str(s)): int(n) for t, s, n in rows}


def _kept(store: Store) -> dict[tuple[int, str], int]:
    with store.connection() as conn:
        return counted(conn)


def test_counts_follow_every_write(store: Store) -> None:
    ids = [_scan(store, "a", h) for h in range(4)] + [_scan(store, "b", h) for h in range(2)]
    assert _kept(store) == _by_group(store) == {(1, "kept"): 4, (2, "kept"): 2}
    mark_scan(store, ids[0], "failed", error="no panel")
    record_measurements(store, ids[1], [crack(0.0)])
    record_measurements(store, ids[4], [])
    assert _kept(store) == _by_group(store)
    with store.connection(write=True) as conn:  # a hand-made fix: a scan moved, one deleted
        conn.execute(text("UPDATE scans SET target_id = 2 WHERE id = :i"), {"i": ids[2]})
        conn.execute(text("DELETE FROM scans WHERE id = :i"), {"i": ids[3]})
    assert (
        _kept(store)
        == _by_group(store)
        == {
            (1, "failed"): 1,
            (1, "processed"): 1,
            (2, "kept"): 2,
            (2, "processed"): 1,
        }
    )
    rows = {r["target"]: r for r in status(store)}
    assert (rows["a"]["scans"], rows["a"]["processed"], rows["a"]["failed"]) == (2, 1, 1)
    assert (rows["b"]["scans"], rows["b"]["kept"], rows["b"]["processed"]) == (3, 2, 1)
    assert rows["b"]["last_scan"] is not None
    assert rows["b"]["last_scan"].startswith(str((T0 + 2 * HOUR).date()))


def test_migration_0013_counts_the_scans_there_and_the_chain_keeps_its_triggers(
    database: str | Path,
) -> None:
    store = open_store(database)
    upgrade(store, "0001")
    upgrade(store)  # every revision, not the fresh database's shortcut
    ids = [_scan(store, "a", h) for h in range(3)]
    assert _kept(store) == {(1, "kept"): 3}
    downgrade(store, "0012")
    mark_scan(store, ids[0], "failed", error="x")
    ids.append(_scan(store, "b", 0))
    assert upgrade(store) == head_revision()
    assert _kept(store) == _by_group(store) == {(1, "kept"): 2, (1, "failed"): 1, (2, "kept"): 1}
    record_measurements(store, ids[1], [crack(0.0)])
    _scan(store, "b", 1)
    assert _kept(store) == _by_group(store)
    store.close()
