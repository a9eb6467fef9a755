"""`crackwatch db copy --to URL`: a SQLite installation moved to PostgreSQL, verified row by row."""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import text
from test_store_identity import crack

from crackwatch.daemon.cli import main
from crackwatch.daemon.store import (
    AlertThresholds,
    KeptScan,
    ScanReconstruction,
    check_alerts,
    history,
    mark_scan,
    open_store,
    record_measurements,
    record_reconstruction,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.alerts import open_alerts
from crackwatch.daemon.store.copy import copy_store
from crackwatch.daemon.store.cycles import advance_cycle, start_cycle
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.models import Base
from crackwatch.daemon.store.results import DepthMap, record_scan_result, scan_result
from crackwatch.daemon.store.scancounts import DERIVED, counted
from crackwatch.daemon.store.status import status
from crackwatch.drivers.errors import StoreError

T0 = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)


def _scan(store: Store, target: str, day: int, breaks) -> list[str]:
    when = T0 + day * DAY
    settings = {"step_mrad": 7.0, "quality": "high"}
    kept = KeptScan(target, when, f"scans/{target}/{day}.ptx", f"{day:064}", 1000, 7e-3)
    scan_id = record_scan(
        store, dataclasses.replace(kept, scanner="HDS7000 #42", settings=settings)
    )
    record_reconstruction(
        store, scan_id, ScanReconstruction(0.011, n_points=1000, seconds={"reconstruct": 1.5})
    )
    labels = record_measurements(store, scan_id, breaks)
    depth = DepthMap(np.where(np.eye(3, 4) > 0, np.nan, 0.001 * day))
    result = {
        "scan": {"rows": 3, "columns": 4},
        "breaks": [{"id": f"B{i + 1}"} for i in range(len(labels))],
    }
    record_scan_result(store, scan_id, result, labels, depth)
    check_alerts(store, scan_id, AlertThresholds(width_mm=1.0))
    cycle = start_cycle(store, target)
    advance_cycle(store, cycle, "recorded", scan_id=scan_id, attempts=1)
    return labels


def installation(state: Path) -> Store:
    """A SQLite store with a bit of everything: merges, splits, alerts, a failed scan."""
    store = open_store(state)
    upgrade(store)
    a, b = crack(0.0), crack(0.1)
    c, d, cd = crack(0.2, 0.0, 0.12), crack(0.2, 0.16, 0.25), crack(0.2005, 0.0, 0.25)
    _scan(store, "site/a", 0, [a, b, c, d])
    _scan(store, "site/a", 1, [b, cd])  # B3 and B4 merge
    _scan(store, "site/a", 2, [c, d])  # and split again
    _scan(store, "site/b", 0, [a])
    failed = record_scan(
        store, KeptScan("site/b", T0 + DAY, "scans/site/b/1.ptx", "f" * 64, 10, None)
    )
    mark_scan(store, failed, "failed", error="GeometryError: no panel")
    return store


def _dump(store: Store) -> dict[str, Any]:
    """Every table's rows in id order; the scans' counts (made by each database's own
    triggers, in its own order) as the counts they hold."""
    with store.engine.connect() as conn:
        return {
            t.name: counted(conn)
            if t.info.get(DERIVED)
            else [tuple(r) for r in conn.execute(t.select().order_by(*t.primary_key))]
            for t in Base.metadata.sorted_tables
        }


def test_copy_to_postgresql_keeps_every_row(pg_database, tmp_path: Path) -> None:
    source = installation(tmp_path / "state")
    destination = open_store(pg_database())
    report = copy_store(source, destination)
    assert report.rows["measurements"] == 9 and report.rows["breaks"] == 6
    assert report.rows["alerts"] > 0 and report.rows["cycles"] == 4
    assert report.rows["scan_results"] == 4
    kept = scan_result(destination, 2)
    assert kept is not None and kept.labels == ["B2", "B3"]
    assert np.isnan(kept.depth_map.depth_m).sum() == 3
    # The same rows, read back through the models on each backend.
    before, after = _dump(source), _dump(destination)
    assert before["target_scan_counts"]  # the scans' counts, made by the copy's triggers
    for table in before:
        if isinstance(before[table], dict):
            assert after[table] == before[table], table
            continue
        assert len(after[table]) == len(before[table])
        for x, y in zip(before[table], after[table], strict=True):
            assert len(x) == len(y)
            for u, v in zip(x, y, strict=True):
                if hasattr(u, "shape"):
                    assert (u == v).all()
                else:
                    assert u == v, (table, x, y)
    assert history(destination) == history(source)
    assert status(destination) == status(source)
    assert open_alerts(destination) == open_alerts(source)
    # The daemon carries on in the copy: labels continue, new ids do not collide.
    when = T0 + 5 * DAY
    scan_id = record_scan(
        destination, KeptScan("site/a", when, "scans/site/a/5.ptx", "e" * 64, 1, None)
    )
    assert scan_id == max(r[0] for r in before["scans"]) + 1
    assert record_measurements(destination, scan_id, [crack(0.0), crack(0.3)]) == ["B1", "B6"]
    start_cycle(destination, "site/c")
    # Copying again into a database with data is refused, and changes nothing.
    with pytest.raises(StoreError, match="already holds"):
        copy_store(source, destination)
    source.close()
    destination.close()


def test_a_difference_after_the_copy_is_found_and_nothing_kept(
    pg_database, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from crackwatch.daemon.store import copy as copy_module

    source = installation(tmp_path / "state")
    destination = open_store(pg_database())
    real = copy_module._copy_table

    def lossy(src, dst, table):  # a copy that rounds one width, as a lossy driver might
        n = real(src, dst, table)
        if table.name == "measurements":
            dst.execute(text("UPDATE measurements SET width_median_m = 0.0021 WHERE id = 2"))
        return n

    monkeypatch.setattr(copy_module, "_copy_table", lossy)
    with pytest.raises(StoreError, match=r"measurements id 2 differs .* in width_median_m"):
        copy_store(source, destination)
    with destination.engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM measurements")).scalar() == 0
        assert conn.execute(text("SELECT count(*) FROM targets")).scalar() == 0
    source.close()
    destination.close()


def test_db_copy_command(pg_database, tmp_path: Path, capsys) -> None:
    installation(tmp_path / "state").close()
    url = pg_database().replace("crackwatch@", "crackwatch:hunter2@", 1)
    code = main(["db", "copy", "--state-dir", str(tmp_path / "state"), "--to", url])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "measurements: 9 row(s) copied and verified" in out
    assert "hunter2" not in out + err and "crackwatch:***@" in out
    code = main(["db", "copy", "--state-dir", str(tmp_path / "state"), "--to", url])
    out, err = capsys.readouterr()
    assert code == 2 and "already holds" in err and "hunter2" not in err
    code = main(["db", "copy", "--state-dir", str(tmp_path / "state"), "--to", str(tmp_path)])
    assert code == 2 and "must be a database URL" in capsys.readouterr().err
