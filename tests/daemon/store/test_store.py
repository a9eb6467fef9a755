"""The store on real SQLite files: recording, break naming, history, trends, concurrency."""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf
from sqlalchemy import event, func, select, text

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.crosssection import collapse
from crackwatch.daemon.store import (
    DB_FILENAME,
    HistoryRow,
    KeptScan,
    Store,
    break_series,
    growth_rates,
    history,
    mark_scan,
    open_store,
    record_measurements,
    record_scan,
    scans_to_process,
    upgrade,
)
from crackwatch.daemon.store.identity import match_breaks, mean_distance_to_polyline
from crackwatch.daemon.store.models import Break, Measurement, Reconstruction, ScanRecord
from crackwatch.daemon.store.packing import pack_sections, unpack_section
from crackwatch.daemon.store.status import status
from crackwatch.drivers.errors import InputError, StoreError

T0 = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)


def crack(
    y_m: float, width_m: float = 0.002, x0_m: float = 0.0, x1_m: float = 0.2
) -> MeasuredBreak:
    """A straight break along x at height y on the plane z = 0."""
    x = np.linspace(x0_m, x1_m, 21)
    centreline = np.column_stack([x, np.full_like(x, y_m), np.zeros_like(x)])
    return MeasuredBreak(
        centerline_m=centreline,
        width_profile_m=np.full(21, width_m),
        width_sigma_m=1e-4,
        length_m=x1_m - x0_m,
        depth_m=0.004,
        n_points=300,
    )


def add_scan(store: Store, day: float, target: str = "panel-a") -> int:
    when = T0 + day * DAY
    return record_scan(
        store, KeptScan(target, when, f"scans/{target}/{day}.ptx", f"{day:064}", 1000, 7e-3)
    )


def test_record_scan_is_idempotent(store: Store) -> None:
    first = record_scan(store, KeptScan("panel-a", T0, "scans/a.ptx", "ab" * 32, 1000, 7e-3))
    again = record_scan(store, KeptScan("panel-a", T0, "scans/a.ptx", "ab" * 32, 1000, 7e-3))
    other = record_scan(store, KeptScan("panel-a", T0 + DAY, "scans/b.ptx", "cd" * 32, 1000, None))
    assert again == first
    assert other != first
    with store.session() as s:
        assert s.scalar(select(func.count()).select_from(ScanRecord)) == 2
        assert s.get(ScanRecord, first).status == "kept"
    with pytest.raises(InputError, match="already has scan"):
        record_scan(store, KeptScan("panel-a", T0, "scans/a.ptx", "ef" * 32, 1000, 7e-3))
    with pytest.raises(InputError, match="timezone-aware"):
        record_scan(store, KeptScan("panel-a", T0.replace(tzinfo=None), "x.ptx", "0" * 64, 1, None))


def test_scans_to_process_and_mark_scan(store: Store) -> None:
    late = add_scan(store, 2)
    early = add_scan(store, 0)
    middle = add_scan(store, 1, target="panel-b")
    done = add_scan(store, 3)
    mark_scan(store, done, "processed", alpha=0.012)
    assert scans_to_process(store) == [
        (early, "panel-a", "scans/panel-a/0.ptx"),
        (middle, "panel-b", "scans/panel-b/1.ptx"),
        (late, "panel-a", "scans/panel-a/2.ptx"),
    ]
    mark_scan(store, middle, "failed", error="GeometryError: too few points")
    assert [s[0] for s in scans_to_process(store)] == [early, late]
    with store.session() as s:
        failed, processed = s.get(ScanRecord, middle), s.get(ScanRecord, done)
        assert (failed.status, failed.error) == ("failed", "GeometryError: too few points")
        assert processed.status == "processed"
        recon = s.scalars(select(Reconstruction)).one()
        assert (recon.scan_id, recon.alpha_m, recon.n_faces) == (done, 0.012, None)
    with pytest.raises(InputError, match="status"):
        mark_scan(store, early, "done")
    with pytest.raises(InputError, match="no scan with id 999"):
        mark_scan(store, 999, "failed")


def test_breaks_keep_their_labels_across_scans(store: Store) -> None:
    labels = []
    # A break whose centreline moves 1-2 mm between scans, a second appearing,
    # the first vanishing for a scan and coming back, a third appearing meanwhile.
    sequence = [
        [crack(0.0)],
        [crack(0.001)],
        [crack(0.10), crack(0.0015)],
        [crack(0.10), crack(0.20)],
        [crack(0.002), crack(0.101), crack(0.201)],
    ]
    scan_ids = []
    for day, breaks in enumerate(sequence):
        scan_ids.append(add_scan(store, day))
        labels.append(record_measurements(store, scan_ids[-1], breaks))
    assert labels == [["B1"], ["B1"], ["B2", "B1"], ["B2", "B3"], ["B1", "B2", "B3"]]
    assert scans_to_process(store) == []

    with store.session() as s:
        seen = {
            b.label: (b.first_seen, b.last_seen)
            for b in s.scalars(select(Break).where(Break.target_id == 1))
        }
        assert seen == {
            "B1": (T0, T0 + 4 * DAY),
            "B2": (T0 + 2 * DAY, T0 + 4 * DAY),
            "B3": (T0 + 3 * DAY, T0 + 4 * DAY),
        }
        stored = s.scalars(select(Measurement).where(Measurement.scan_id == scan_ids[1])).one()
        np.testing.assert_allclose(stored.centerline, crack(0.001).centerline_m)
        assert stored.width_median_m == pytest.approx(0.002)

    # Another target starts its own numbering, even with the same geometry.
    other = add_scan(store, 0, target="panel-b")
    assert record_measurements(store, other, [crack(0.0)]) == ["B1"]


def test_a_far_break_is_new_and_labels_are_never_reused(store: Store) -> None:
    record_measurements(store, add_scan(store, 0), [crack(0.0), crack(0.1)])
    # B1 and B2 are absent; a break 30 mm from B1 (beyond the 5 mm buffer) is new.
    assert record_measurements(store, add_scan(store, 1), [crack(0.03)]) == ["B3"]
    # A wide break widens the buffer: 8 mm off a 10 mm wide break still matches.
    assert record_measurements(store, add_scan(store, 2), [crack(0.3, width_m=0.010)]) == ["B4"]
    assert record_measurements(store, add_scan(store, 3), [crack(0.308)]) == ["B4"]
    # The same 8 mm off a 2 mm wide break is a new break.
    assert record_measurements(store, add_scan(store, 4), [crack(0.008)]) == ["B5"]


def test_a_drifting_break_is_followed_by_its_latest_centreline(store: Store) -> None:
    # 3 mm per scan: 12 mm from where it started by the end, always 3 mm from the last.
    labels = [
        record_measurements(store, add_scan(store, day), [crack(0.003 * day)]) for day in range(5)
    ]
    assert labels == [["B1"]] * 5
    # Recovery can process an older scan last; it joins the break and moves first_seen.
    assert record_measurements(store, add_scan(store, -1), [crack(0.012)]) == ["B1"]
    with store.session() as s:
        b1 = s.scalars(select(Break)).one()
        assert (b1.first_seen, b1.last_seen) == (T0 - DAY, T0 + 4 * DAY)


def test_matching_prefers_the_closest_and_splits_the_other() -> None:
    known = [crack(0.0).centerline_m]
    new = [crack(0.003).centerline_m, crack(0.001).centerline_m]
    # Both cover all of B1; the closer one continues it, the other is a split-off.
    m = match_breaks(new, [0.002, 0.002], known, [0.002])
    assert (m.continues, m.split_from, m.merged) == ((None, 0), (0, None), ())
    assert match_breaks([], [], known, [0.002]).continues == ()
    assert match_breaks(new, [0.002, 0.002], [], []).continues == (None, None)


def test_matching_agrees_with_all_pairs_coverage() -> None:
    # match_breaks pads, batches and skips pairs by bounding box; a plain
    # all-pairs greedy on the coverage rule must agree on the continuations.
    rng = np.random.default_rng(7)
    for _ in range(100):
        new = [rng.normal(scale=0.01, size=(rng.integers(1, 8), 3)).cumsum(0) for _ in range(4)]
        known = [rng.normal(scale=0.01, size=(rng.integers(1, 8), 3)).cumsum(0) for _ in range(3)]
        new_w, known_w = rng.uniform(0, 0.02, 4), rng.uniform(0, 0.02, 3)

        def cover(p: np.ndarray, q: np.ndarray, b: float) -> float:
            return float(np.mean([mean_distance_to_polyline(x[None], q) <= b for x in p]))

        def length(c: np.ndarray) -> float:
            return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())

        links = []
        for i, p in enumerate(new):
            for j, q in enumerate(known):
                b = max(0.005, new_w[i], known_w[j])
                cn, ck = cover(p, q, b), cover(q, p, b)
                if cn >= 0.5 or ck >= 0.5:
                    shared = 0.5 * (cn * length(p) + ck * length(q))
                    links.append((-shared, mean_distance_to_polyline(p, q), i, j))
        expected: list[int | None] = [None] * 4
        for *_, i, j in sorted(links):
            if expected[i] is None and j not in expected:
                expected[i] = j
        got = match_breaks(new, list(new_w), known, list(known_w))
        assert list(got.continues) == expected
        linked = {(i, j) for *_, i, j in links}
        for i, j in enumerate(got.split_from):
            assert j is None or (got.continues[i] is None and (i, j) in linked)


def test_mean_distance_to_polyline_by_hand() -> None:
    polyline = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    points = np.array([[0.5, 0.2, 0.0], [2.0, 0.5, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.5, 0.3]])
    # Nearest: inside the first segment; beside the second; past the first end; above the second.
    assert mean_distance_to_polyline(points, polyline) == pytest.approx((0.2 + 1.0 + 1.0 + 0.3) / 4)
    single = np.array([[0.0, 0.0, 1.0]])
    assert mean_distance_to_polyline(points[:1], single) == pytest.approx(
        math.sqrt(0.25 + 0.04 + 1)
    )


def test_record_measurements_refuses_bad_input_and_repeats(store: Store) -> None:
    scan = add_scan(store, 0)
    bad = crack(0.0)
    object.__setattr__(bad, "centerline_m", np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="break 1 of scan"):
        record_measurements(store, scan, [crack(0.1), bad])
    assert scans_to_process(store) == [(scan, "panel-a", "scans/panel-a/0.ptx")]
    assert record_measurements(store, scan, [crack(0.0)]) == ["B1"]
    with pytest.raises(InputError, match="already has 1 measurements"):
        record_measurements(store, scan, [crack(0.0)])
    with pytest.raises(InputError, match="no scan with id 42"):
        record_measurements(store, 42, [crack(0.0)])
    with store.session() as s:
        assert s.scalar(select(func.count()).select_from(Break)) == 1


def test_a_driver_error_in_recording_is_a_store_error_and_rolls_back(
    store: Store, tmp_path: Path
) -> None:
    # The hot statements go straight to the driver's cursor; its errors must still
    # come back as StoreError, with the whole scan's recording undone.
    scan = add_scan(store, 0)
    if store.shared:
        with store.connection(write=True) as conn:
            conn.execute(
                text(
                    "CREATE FUNCTION refuse() RETURNS trigger LANGUAGE plpgsql AS "
                    "$$ BEGIN RAISE EXCEPTION 'measurements refused'; END $$"
                )
            )
            conn.execute(
                text(
                    "CREATE TRIGGER refuse BEFORE INSERT ON measurements "
                    "FOR EACH ROW EXECUTE FUNCTION refuse()"
                )
            )
        with pytest.raises(StoreError, match="measurements refused"):
            record_measurements(store, scan, [crack(0.0)])
        with store.connection(write=True) as conn:
            conn.execute(text("DROP TRIGGER refuse ON measurements"))
    else:
        raw = sqlite3.connect(tmp_path / "state" / DB_FILENAME)
        raw.execute(
            "CREATE TRIGGER refuse BEFORE INSERT ON measurements"
            " BEGIN SELECT RAISE(ABORT, 'measurements refused'); END"
        )
        raw.commit()
        with pytest.raises(StoreError, match="measurements refused"):
            record_measurements(store, scan, [crack(0.0)])
        raw.execute("DROP TRIGGER refuse")
        raw.commit()
        raw.close()
    assert scans_to_process(store) == [(scan, "panel-a", "scans/panel-a/0.ptx")]
    with store.session() as s:
        assert s.scalar(select(func.count()).select_from(Break)) == 0
    assert record_measurements(store, scan, [crack(0.0)]) == ["B1"]


def _fill_history(store: Store) -> None:
    for day in range(4):
        scan = add_scan(store, day)
        record_measurements(store, scan, [crack(0.1, 0.003), crack(0.0, 0.002 + day * 1e-4)])
    record_measurements(store, add_scan(store, 1.5, target="panel-b"), [crack(0.0)])


def test_history_order_and_filters(store: Store) -> None:
    _fill_history(store)
    rows = history(store)
    assert [(r.target, r.break_label, r.time) for r in rows[:5]] == [
        ("panel-a", "B1", T0),
        ("panel-a", "B2", T0),
        ("panel-a", "B1", T0 + DAY),
        ("panel-a", "B2", T0 + DAY),
        ("panel-b", "B1", T0 + 1.5 * DAY),
    ]
    assert len(rows) == 9
    assert {r.target for r in history(store, target="panel-b")} == {"panel-b"}
    b2 = history(store, target="panel-a", break_label="B2")
    assert [r.width_mm for r in b2] == pytest.approx([2.0, 2.1, 2.2, 2.3])
    # The window is since <= time < until, given in any zone.
    east = dt.timezone(dt.timedelta(hours=5))
    window = history(store, target="panel-a", since=(T0 + DAY).astimezone(east), until=T0 + 3 * DAY)
    assert sorted({r.time for r in window}) == [T0 + DAY, T0 + 2 * DAY]
    assert history(store, target="nowhere") == []
    with pytest.raises(InputError, match="since"):
        history(store, since=T0.replace(tzinfo=None))


def test_history_is_a_single_select(store: Store) -> None:
    _fill_history(store)
    statements: list[str] = []
    event.listen(
        store.engine, "before_cursor_execute", lambda *a: statements.append(a[2].lstrip().upper())
    )
    assert len(history(store)) == 9
    # One for each target's method (methods.py), one for the rows.
    assert sum(s.startswith("SELECT") for s in statements) == 2


def test_history_json_record_layout(store: Store) -> None:
    _fill_history(store)
    record = history(store, break_label="B2", target="panel-a")[1].to_json()
    assert list(record) == [
        "target",
        "break",
        "time",
        "scan",
        "width_mm",
        "width_sigma_mm",
        "length_mm",
        "depth_mm",
        "change_mm",
        "change_sigma_mm",
        "method",
        "scan_width_mm",
        "scan_width_sigma_mm",
    ]
    assert record == {
        "target": "panel-a",
        "break": "B2",
        "time": "2026-12-13T10:00:00+00:00",
        "scan": 2,
        "width_mm": 2.1,
        "width_sigma_mm": 0.1,
        "length_mm": 200.0,
        "depth_mm": 4.0,
        # These breaks carry no cross-section: no change is measured.
        "change_mm": None,
        "change_sigma_mm": None,
        "method": METHOD_VERSION,
        # With no change, the scan's own width is the record's.
        "scan_width_mm": 2.1,
        "scan_width_sigma_mm": 0.1,
    }


def test_growth_rate_matches_hand_regression(store: Store) -> None:
    days = [0.0, 1.0, 2.0, 4.0]
    widths_mm = [5.0, 5.2, 5.3, 5.9]
    for day, w in zip(days, widths_mm, strict=True):
        record_measurements(store, add_scan(store, day), [crack(0.0, width_m=w * 1e-3)])
    trend = growth_rates(history(store))[("panel-a", "B1")]
    # By hand: mean t 1.75 d, mean w 5.35 mm; Sxx 8.75, Sxy 1.95, Syy 0.45.
    rate = 1.95 / 8.75
    se = math.sqrt((0.45 - 1.95 * 1.95 / 8.75) / (4 - 2) / 8.75)
    assert trend.rate_mm_per_day == pytest.approx(rate, rel=1e-9)
    assert trend.rate_se_mm_per_day == pytest.approx(se, rel=1e-9)
    assert trend.n == 4
    assert trend.change_mm == pytest.approx(0.9)


def test_growth_rate_with_few_measurements() -> None:
    def row(day: float, width_mm: float, label: str) -> HistoryRow:
        return HistoryRow("p", label, T0 + day * DAY, 1, width_mm, 0.1, 100.0, 4.0)

    trends = growth_rates([row(2, 3.0, "B1"), row(0, 2.0, "B1"), row(5, 7.0, "B2")])
    assert trends[("p", "B1")].rate_mm_per_day == pytest.approx(0.5)
    assert trends[("p", "B1")].rate_se_mm_per_day is None
    assert trends[("p", "B1")].change_mm == pytest.approx(1.0)
    assert trends[("p", "B2")].rate_mm_per_day is None
    assert trends[("p", "B2")].n == 1


def test_sqlite_settings(sqlite_store: Store, tmp_path: Path) -> None:
    store = sqlite_store
    with store.session() as s:
        assert s.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert s.execute(text("PRAGMA busy_timeout")).scalar() == 5000
        assert s.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert s.execute(text("PRAGMA synchronous")).scalar() == 1  # NORMAL
    with pytest.raises(StoreError, match=DB_FILENAME), store.session(write=True) as s:
        s.execute(
            text(
                "INSERT INTO breaks (target_id, number, label, first_seen, last_seen) "
                "VALUES (99, 1, 'B1', '2026-01-01', '2026-01-01')"
            )
        )
    raw = sqlite3.connect(tmp_path / "state" / DB_FILENAME)
    try:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    finally:
        raw.close()


def _hold_write_lock(tmp_path: Path) -> sqlite3.Connection:
    # Released from a timer thread in one test.
    conn = sqlite3.connect(
        tmp_path / "state" / DB_FILENAME, isolation_level=None, check_same_thread=False
    )
    conn.execute("BEGIN EXCLUSIVE")
    conn.execute("INSERT INTO targets (name) VALUES ('uncommitted')")
    return conn


def test_reader_is_not_blocked_by_an_open_write(sqlite_store: Store, tmp_path: Path) -> None:
    store = sqlite_store
    _fill_history(store)
    writer = _hold_write_lock(tmp_path)
    try:
        start = time.monotonic()
        rows = history(store)
        assert time.monotonic() - start < 1.0
        assert len(rows) == 9
        assert scans_to_process(store) == []
    finally:
        writer.rollback()
        writer.close()


def test_writer_waits_for_the_lock(sqlite_store: Store, tmp_path: Path) -> None:
    store = sqlite_store
    writer = _hold_write_lock(tmp_path)
    releaser = threading.Timer(0.5, writer.rollback)
    releaser.start()
    try:
        start = time.monotonic()
        scan = add_scan(store, 0)
        waited = time.monotonic() - start
    finally:
        releaser.join()
        writer.close()
    assert 0.4 < waited < 5.0
    assert scans_to_process(store)[0][0] == scan


def test_times_come_back_aware_utc(store: Store, tmp_path: Path) -> None:
    paris = dt.timezone(dt.timedelta(hours=1))
    local = dt.datetime(2026, 12, 12, 11, 30, 15, 250000, tzinfo=paris)
    scan = record_scan(store, KeptScan("panel-a", local, "a.ptx", "0" * 64, 10, None))
    record_measurements(store, scan, [crack(0.0)])
    with store.session() as s:
        back = s.get(ScanRecord, scan)
        assert back.time == local
        assert back.time.utcoffset() == dt.timedelta(0)
        assert back.created_at.tzinfo is not None
    assert history(store)[0].time.tzinfo == dt.UTC
    assert history(store)[0].to_json()["time"] == "2026-12-12T10:30:15.250000+00:00"
    # The arrays read the time their own way on each backend: the same microsecond.
    (series,) = break_series(store)
    assert series.time.tolist() == [dt.datetime(2026, 12, 12, 10, 30, 15, 250000)]
    if store.shared:
        return
    # Kept as UTC text in the file, so SQL ordering and comparisons hold.
    raw = sqlite3.connect(tmp_path / "state" / DB_FILENAME)
    try:
        assert raw.execute("SELECT time FROM scans").fetchone()[0].startswith("2026-12-12 10:30:15")
    finally:
        raw.close()


def test_store_error_for_a_state_dir_under_a_file(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(StoreError, match=str(blocker / "state")):
        open_store(blocker / "state")


def test_store_error_for_a_corrupt_database(tmp_path: Path) -> None:
    state = tmp_path / "state"
    state.mkdir()
    (state / DB_FILENAME).write_bytes(b"this is no sqlite file " * 200)
    with pytest.raises(StoreError, match=str(state / DB_FILENAME)):
        open_store(state)


def test_reader_queries_while_the_daemon_writes(database: str | Path) -> None:
    # Two stores on one database, as `crackwatch history` next to a running daemon.
    writer = open_store(database)
    upgrade(writer)
    reader = open_store(database)
    errors: list[BaseException] = []
    n_scans = 40

    def daemon() -> None:
        try:
            for day in range(n_scans):
                scan = add_scan(writer, day)
                record_measurements(writer, scan, [crack(0.0), crack(0.1), crack(0.2)])
        except BaseException as exc:  # reported by the main thread
            errors.append(exc)

    thread = threading.Thread(target=daemon)
    thread.start()
    counts = []
    while thread.is_alive() or not counts:
        rows = history(reader)
        # A scan's measurements appear together or not at all.
        assert len(rows) % 3 == 0
        assert {r.break_label for r in rows} <= {"B1", "B2", "B3"}
        counts.append(len(rows))
        status_rows = status(reader)
        assert len(status_rows) <= 1
    thread.join()
    assert errors == []
    assert counts == sorted(counts)
    assert len(history(reader)) == 3 * n_scans
    # The reader saw the writer's progress, not only the end.
    assert len(set(counts)) > 2
    writer.close()
    reader.close()
    reader.close()


def sectioned(width_m: float, seed: int) -> MeasuredBreak:
    """A break with the binned section of a blurred rectangle `width_m` wide, 4 mm deep."""
    rng = np.random.default_rng(seed)
    sigma = 0.9e-3
    x = rng.uniform(-8e-3, 8e-3, 4000)
    edge = sigma * 2**0.5
    depth = 2e-3 * (erf((x + width_m / 2) / edge) - erf((x - width_m / 2) / edge))
    depth = depth + rng.normal(0.0, 0.2e-3, len(x))
    section = collapse(x, depth, sigma, 8e-3, rng.uniform(0.0, 0.2, len(x)))
    return dataclasses.replace(crack(0.1, width_m), cross_section=section)


def test_sections_are_packed_and_changes_measured_against_the_reference(store: Store) -> None:
    first = sectioned(4e-3, 1)
    packed = pack_sections([first.cross_section, None])
    assert packed[1] is None
    back = unpack_section(packed[0])
    np.testing.assert_allclose(back.offset_m, first.cross_section.offset_m, atol=1e-7)
    np.testing.assert_allclose(back.depth_m, first.cross_section.depth_m, atol=1e-7)
    assert back.count.tolist() == first.cross_section.count.tolist()
    assert back.sigma_m == pytest.approx(0.9e-3)

    record_measurements(store, add_scan(store, 0), [first])
    record_measurements(store, add_scan(store, 1), [sectioned(4.4e-3, 2)])
    record_measurements(store, add_scan(store, 2), [sectioned(4.8e-3, 3)])
    rows = history(store)
    assert rows[0].change_mm == 0.0
    for row, truth in zip(rows[1:], (0.4, 0.8), strict=True):
        assert abs(row.change_mm - truth) < max(3 * row.change_sigma_mm, 0.1)
    with store.session() as s:
        ms = s.scalars(select(Measurement).order_by(Measurement.id)).all()
        assert [m.reference_id for m in ms] == [None, ms[0].id, ms[0].id]
        assert ms[0].cross_section is not None and ms[0].cross_section.parts == ()
