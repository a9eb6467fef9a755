"""Each break's stored summary (summaries.py): kept equal to its history by every writer.

Recording (as the daemon does: measurements and summaries in one transaction), a bare
`record_measurements` (the row goes, the reader computes it), migration 0011 from 0010
with data, two methods on a target, `db copy`. On SQLite and PostgreSQL.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select
from summarycheck import assert_summaries_match
from test_store_identity import crack

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    AlertThresholds,
    KeptScan,
    check_alerts,
    head_revision,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.copy import copy_store
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.history import break_history
from crackwatch.daemon.store.migrate import downgrade
from crackwatch.daemon.store.models import BreakSummaryRow
from crackwatch.daemon.store.summaries import break_summaries, refresh_missing, refresh_scan

T0 = dt.datetime(2026, 12, 1, 10, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)


def widened(b: MeasuredBreak, day: int, rate_m_per_day: float) -> MeasuredBreak:
    """`b` widened by `rate_m_per_day` a day, with a little deterministic noise."""
    noise = 2e-5 * np.sin(3.0 * day + b.centerline_m[0, 1] * 50)
    return dataclasses.replace(b, width_profile_m=b.width_profile_m + rate_m_per_day * day + noise)


def record(
    store: Store,
    target: str,
    day: int,
    breaks: list[MeasuredBreak],
    method: str = METHOD_VERSION,
    summaries: bool = True,
) -> int:
    """A scan of `target` on `day` measured by `method`, as the daemon records it (with
    `summaries`) or as a bare `record_measurements`; its id."""
    kept = KeptScan(target, T0 + day * DAY, f"{target}/{day}.ptx", f"{day:064}", 10, None)
    scan_id = record_scan(store, kept)
    measure(store, scan_id, breaks, method, summaries)
    return scan_id


def measure(
    store: Store, scan_id: int, breaks: list[MeasuredBreak], method: str, summaries: bool = True
) -> None:
    with store.session(write=True) as session:
        record_measurements(session, scan_id, breaks, method=method)
        if summaries:
            refresh_scan(session, scan_id, method)


def fill(store: Store, days: int = 6) -> list[int]:
    a, b = crack(0.0), crack(0.1)
    ids = []
    for day in range(days):
        ids.append(record(store, "site/a", day, [widened(a, day, 1e-4), widened(b, day, 0.0)]))
        if day % 2 == 0:
            ids.append(record(store, "site/b", day, [widened(a, day, 5e-5)]))
    return ids


def _rows(store: Store) -> int:
    with store.session() as s:
        return int(s.scalar(select(func.count()).select_from(BreakSummaryRow)) or 0)


def test_recording_keeps_every_summary_equal_to_its_history(store: Store) -> None:
    fill(store)
    assert assert_summaries_match(store) == 3
    figures = {(f.target, f.label): f for f in break_summaries(store)}
    assert sorted(figures) == [("site/a", "B1"), ("site/a", "B2"), ("site/b", "B1")]
    series = break_history(store, "site/a", "B1")
    b1 = figures[("site/a", "B1")]
    assert b1.rate.n == 6 and b1.width_mm == pytest.approx(series.width_mm[-1])
    # B1 of site/a widens 0.1 mm a day; B2 stays.
    assert b1.rate.rate_mm_per_day == pytest.approx(0.1, abs=0.01)
    assert abs(figures[("site/a", "B2")].rate.rate_mm_per_day) < 0.01
    assert [f.label for f in break_summaries(store, "site/a", "B2")] == ["B2"]


def test_a_bare_record_leaves_no_stale_row_and_the_reader_computes_it(store: Store) -> None:
    fill(store, days=3)
    before = {(f.target, f.label): f for f in break_summaries(store)}
    a, b = crack(0.0), crack(0.1)
    record(store, "site/a", 3, [widened(a, 3, 1e-3), widened(b, 3, 0.0)], summaries=False)
    # The rows of the breaks measured went with the new measurements, the other stays.
    assert _rows(store) == 1
    after = {(f.target, f.label): f for f in break_summaries(store)}
    assert after[("site/a", "B1")].rate.n == 4
    assert after[("site/a", "B1")].width_mm > before[("site/a", "B1")].width_mm + 0.5
    assert after[("site/b", "B1")] == before[("site/b", "B1")]
    assert refresh_missing(store, ["site/a"]) == 2
    assert assert_summaries_match(store) == 3
    assert {(f.target, f.label): f for f in break_summaries(store)} == after


def test_the_open_alert_level_comes_with_the_break(store: Store) -> None:
    ids = fill(store, days=3)
    check_alerts(store, ids[-2], AlertThresholds(width_mm=1.0))
    levels = {(f.target, f.label): f.alert_level for f in break_summaries(store)}
    assert levels == {("site/a", "B1"): "alarm", ("site/a", "B2"): "alarm", ("site/b", "B1"): None}


def test_a_target_reads_its_methods_rows(store: Store) -> None:
    """A target measured by an old method and then by a newer one over every scan reads the
    newer's rows; a newer that measured only some scans is not read yet."""
    old = "0.old"
    a = crack(0.0)
    ids = [record(store, "t", day, [widened(a, day, 1e-4)], method=old) for day in range(4)]
    for scan_id in ids[:2]:
        measure(store, scan_id, [crack(0.0)], METHOD_VERSION)
    (only,) = break_summaries(store, "t")
    assert only.method == old and only.rate.n == 4
    for scan_id in ids[2:]:
        measure(store, scan_id, [crack(0.0)], METHOD_VERSION)
    (only,) = break_summaries(store, "t")
    assert only.method == METHOD_VERSION and only.rate.n == 4
    assert only.rate.rate_mm_per_day == pytest.approx(0.0, abs=1e-9)
    assert assert_summaries_match(store) == 2


def test_migration_0011_backfills_a_store_at_0010(database: str | Path) -> None:
    store = open_store(database)
    upgrade(store)
    old = "0.old"
    fill(store)
    for day in range(2):
        record(store, "site/c", day, [widened(crack(0.0), day, 2e-4)], method=old)
    expected = {(f.target, f.label): f for f in break_summaries(store)}
    assert downgrade(store, "0010") == "0010"
    assert upgrade(store) == head_revision()
    assert _rows(store) == 4
    assert assert_summaries_match(store) == 4
    assert {(f.target, f.label): f for f in break_summaries(store)} == expected
    store.close()


def test_db_copy_keeps_the_summaries(pg_database, tmp_path: Path) -> None:
    source = open_store(tmp_path / "state")
    upgrade(source)
    fill(source)
    destination = open_store(pg_database())
    copy_store(source, destination)
    assert assert_summaries_match(destination) == 3
    assert break_summaries(destination) == break_summaries(source)
    source.close()
    destination.close()


def test_migration_0011_frozen_summary_is_the_applications_at_that_revision() -> None:
    """The migration's frozen copy of the summary against the application's (history and
    trends as they stand): series with outliers, with changes not measured, one and two
    rows, times as SQLite text and as datetimes."""
    import importlib.util

    from crackwatch.daemon.store import migrations
    from crackwatch.daemon.store.history import series_of_rows
    from crackwatch.daemon.store.summaries import summary_values

    path = Path(migrations.__file__).parent / "versions" / "0011_break_summaries.py"
    spec = importlib.util.spec_from_file_location("migration_0011", path)
    assert spec is not None and spec.loader is not None
    frozen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(frozen)
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 40, 400):
        for case in ("plain", "outliers", "unmeasured", "text"):
            hours = np.sort(rng.choice(20 * n, n, replace=False))
            times: list[object] = [T0 + dt.timedelta(hours=int(h)) for h in hours]
            width = 2e-3 + 1e-6 * hours + rng.normal(0, 2e-5, n)
            change = width - width[0]
            if case == "outliers":
                change[rng.integers(0, n, max(1, n // 10))] += 5e-4
            changes: list[float | None] = change.tolist()
            if case == "unmeasured":
                changes = [None if k % 3 == 1 else c for k, c in enumerate(changes)]
            if case == "text":
                times = [t.strftime("%Y-%m-%d %H:%M:%S.%f") for t in times]  # type: ignore[attr-defined]
            rows = [
                (t, k + 1, w, 1e-4, 0.2, 0.004, c, None if c is None else 7e-5, "4", width[0], 1e-4)
                for k, (t, w, c) in enumerate(zip(times, width.tolist(), changes, strict=True))
            ]
            expected = summary_values(series_of_rows("t", "B1", rows, "4"))
            assert frozen.frozen_summary_values(rows, "4") == expected, (n, case)
