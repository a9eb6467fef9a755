"""The history's fast paths against slow, obvious oracles, on SQLite and PostgreSQL.

- measurements.scan_time is its scan's time, as written and as migration 0008 fills it;
- the method counts record_measurements keeps (target_methods, targets.measured_scans)
  are what counting the measurements gives, through reprocessing and empty scans;
- break_history and break_series (packed by the server on PostgreSQL) return what
  `history` returns row by row;
- a break's history reads ix_measurements_history on PostgreSQL, not the scans;
- pgbinary's packed columns read what a row-by-row fetch reads, and are refused
  where they cannot be read (a NULL, a misaligned length).
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest
from sqlalchemy import BigInteger, DateTime, Float, cast, false, func, literal_column, select, text
from sqlalchemy.orm import aliased

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.crosssection import collapse
from crackwatch.daemon.store import (
    KeptScan,
    break_history,
    break_series,
    history,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import Break, BreakLevel, Measurement, ScanRecord, Target
from crackwatch.daemon.store.pgbinary import packed, unpacked
from crackwatch.drivers.errors import StoreError

KINDS_OF = ["time", "int", "float"]
T0 = dt.datetime(1999, 12, 31, 18, 0, tzinfo=dt.UTC)
HOUR = dt.timedelta(hours=1)


def crack(y_m: float, width_m: float, section: bool) -> MeasuredBreak:
    x = np.linspace(0.0, 0.2, 21)
    offsets = np.linspace(-0.004, 0.004, 81)
    depth = np.where(np.abs(offsets) < width_m / 2, 0.003, 0.0)
    return MeasuredBreak(
        centerline_m=np.column_stack([x, np.full_like(x, y_m), np.zeros_like(x)]),
        width_profile_m=np.full(21, width_m),
        width_sigma_m=1e-4,
        length_m=0.2,
        depth_m=0.003,
        n_points=300,
        cross_section=collapse(offsets, depth, 2e-4, 4e-3) if section else None,
    )


def fill(store: Store) -> None:
    """Two targets; scans across 2000-01-01 (PostgreSQL's epoch), some with no section
    (no change), one with no breaks, one scan measured again by a second method."""
    for i in range(6):
        for target in ("site/a", "site/b"):
            scan = record_scan(
                store, KeptScan(target, T0 + i * HOUR, f"{target}/{i}", f"{i:064}", 1, None)
            )
            breaks = [] if (target, i) == ("site/b", 2) else [
                crack(0.0, 0.002 + 1e-5 * i, section=i != 1),
                crack(0.05, 0.003, section=True),
            ]  # fmt: skip
            record_measurements(store, scan, breaks, method="1")
            if target == "site/a" and i >= 4:
                record_measurements(store, scan, breaks[:1], method="9")


def counted_methods(store: Store) -> dict[str, tuple[str, int, int, tuple[str, ...]]]:
    """The oracle: each target's method chosen by counting its measurements."""
    with store.session() as session:
        rows = session.execute(
            select(
                Target.name,
                Measurement.method,
                func.count(func.distinct(Measurement.scan_id)),
                func.min(Measurement.id),
            )
            .join(Break, Break.id == Measurement.break_id)
            .join(Target, Target.id == Break.target_id)
            .group_by(Target.name, Measurement.method)
        ).all()
        totals = dict(
            session.execute(
                select(Target.name, func.count(func.distinct(Measurement.scan_id)))
                .join(Break, Break.id == Measurement.break_id)
                .join(Target, Target.id == Break.target_id)
                .group_by(Target.name)
            ).all()
        )
    out = {}
    for name in {r[0] for r in rows}:
        methods = [(m, n, first) for t, m, n, first in rows if t == name]
        method, scans, _ = max(methods, key=lambda m: (m[1], m[2]))
        newest = tuple(m for m, _, _ in sorted(methods, key=lambda m: -m[2]))
        out[name] = (method, scans, totals[name], newest)
    return out


def kept_methods(store: Store) -> dict[str, tuple[str, int, int, tuple[str, ...]]]:
    return {
        name: (c.method, c.scans, c.measured_scans, c.methods)
        for name, c in active_methods(store).items()
    }


def test_scan_time_and_method_counts_match_the_rows(store: Store) -> None:
    fill(store)
    with store.session() as session:
        pairs = session.execute(
            select(Measurement.scan_time, ScanRecord.time).join(
                ScanRecord, ScanRecord.id == Measurement.scan_id
            )
        ).all()
    assert len(pairs) == 2 * 6 * 2 - 2 + 2
    assert all(a == b for a, b in pairs)
    assert kept_methods(store) == counted_methods(store)
    assert kept_methods(store)["site/a"] == ("1", 6, 6, ("9", "1"))
    assert kept_methods(store)["site/b"] == ("1", 5, 5, ("1",))


def test_migration_0008_fills_what_recording_keeps(new_database) -> None:  # type: ignore[no-untyped-def]
    database = new_database()
    store = open_store(database)
    try:
        upgrade(store, "0007")
        with store.connection(write=True) as conn:
            conn.execute(text("INSERT INTO targets (name) VALUES ('site/a'), ('x')"))
            conn.execute(
                text(
                    "INSERT INTO scans (target_id, time, path, sha256, n_points, status, "
                    "created_at) VALUES (1, :t, 'p', 's', 1, 'processed', :t)"
                ),
                [{"t": T0 + i * HOUR} for i in range(3)],
            )
            conn.execute(
                text(
                    "INSERT INTO breaks (target_id, number, label, first_seen, last_seen, "
                    "status) VALUES (1, 1, 'B1', :t, :t, 'active')"
                ),
                {"t": T0},
            )
            conn.execute(
                text(
                    "INSERT INTO measurements (break_id, scan_id, width_median_m, width_mean_m,"
                    " width_max_m, width_sigma_m, length_m, depth_m, n_points, centerline,"
                    " width_profile_m, method) VALUES (1, :s, 0.002, 0.002, 0.002, 1e-4, 0.2,"
                    " 0.004, 300, :line, :line, :m)"
                ),
                [
                    {"s": s, "m": m, "line": b""}
                    for s, m in ((1, "1"), (2, "1"), (3, "1"), (3, "2"))
                ],
            )
        upgrade(store)
        with store.session() as session:
            times = session.execute(
                select(Measurement.scan_id, Measurement.scan_time).order_by(Measurement.id)
            ).all()
        assert times == [(1, T0), (2, T0 + HOUR), (3, T0 + 2 * HOUR), (3, T0 + 2 * HOUR)]
        assert kept_methods(store) == counted_methods(store) == {"site/a": ("1", 3, 3, ("2", "1"))}
        # Recording after the migration carries the counts on.
        scan = record_scan(store, KeptScan("site/a", T0 + 5 * HOUR, "q", "0" * 64, 1, None))
        record_measurements(store, scan, [crack(0.0, 0.002, section=False)], method="2")
        assert kept_methods(store) == counted_methods(store) == {"site/a": ("1", 3, 4, ("2", "1"))}
    finally:
        store.close()


def test_break_history_is_the_history_records(store: Store) -> None:
    fill(store)
    for target, label, method in (
        ("site/a", "B1", "1"),
        ("site/a", "B1", "9"),
        ("site/b", "B2", "1"),
    ):
        series = break_history(store, target, label, method=method)
        rows = history(store, target=target, break_label=label, method=method)
        assert len(series) == len(rows) > 0
        assert series.datetimes() == [r.time for r in rows]
        assert series.scan_id.tolist() == [r.scan_id for r in rows]
        for name in ("width_mm", "width_sigma_mm", "length_mm", "depth_mm"):
            assert getattr(series, name) == pytest.approx([getattr(r, name) for r in rows])
        for name in ("change_mm", "change_sigma_mm"):
            expected = [math.nan if getattr(r, name) is None else getattr(r, name) for r in rows]
            assert getattr(series, name) == pytest.approx(expected, nan_ok=True)
        reference = aliased(Measurement)
        with store.session() as session:
            # The break's width level where it has one, else its reference's width.
            widths = session.scalars(
                select(
                    func.coalesce(
                        BreakLevel.level_m, reference.width_median_m, Measurement.width_median_m
                    )
                )
                .select_from(Measurement)
                .outerjoin(reference, reference.id == Measurement.reference_id)
                .outerjoin(
                    BreakLevel,
                    (BreakLevel.break_id == Measurement.break_id)
                    & (BreakLevel.method == Measurement.method),
                )
                .join(Break, Break.id == Measurement.break_id)
                .join(Target, Target.id == Break.target_id)
                .where(Target.name == target, Break.label == label, Measurement.method == method)
                .order_by(Measurement.scan_time)
            ).all()
        assert series.reference_width_mm == pytest.approx([w * 1e3 for w in widths])
    assert np.isnan(break_history(store, "site/a", "B1", method="1").change_mm[1])
    window = break_history(store, "site/a", "B2", since=T0 + HOUR, until=T0 + 3 * HOUR)
    assert window.datetimes() == [T0 + HOUR, T0 + 2 * HOUR]
    assert len(break_history(store, "site/a", "B2", since=T0 + 10 * HOUR)) == 0


def test_break_series_are_each_breaks_history(store: Store) -> None:
    fill(store)
    every = break_series(store)
    assert [(s.target, s.break_label, s.method) for s in every] == [
        ("site/a", "B1", "1"),
        ("site/a", "B2", "1"),
        ("site/b", "B1", "1"),
        ("site/b", "B2", "1"),
    ]
    for series in [*every, *break_series(store, target="site/a", method="9")]:
        one = break_history(store, series.target, series.break_label, method=series.method)
        rows = history(
            store, target=series.target, break_label=series.break_label, method=series.method
        )
        assert series.datetimes() == one.datetimes() == [r.time for r in rows]
        for name in ("scan_id", "width_mm", "width_sigma_mm", "length_mm", "depth_mm"):
            assert getattr(series, name) == pytest.approx(getattr(one, name))
        for name in ("change_mm", "change_sigma_mm", "reference_width_mm"):
            assert getattr(series, name) == pytest.approx(getattr(one, name), nan_ok=True)
    window = break_series(store, target="site/b", since=T0 + 3 * HOUR)
    assert [len(s) for s in window] == [3, 3]
    assert break_series(store, target="nowhere") == []


def test_history_reads_the_history_index_only(pg_database) -> None:  # type: ignore[no-untyped-def]
    store = open_store(pg_database())
    try:
        upgrade(store)
        fill(store)
        with store.connection(write=True) as conn:
            conn.execute(text("ANALYZE"))
            # A few rows make any plan cheap: the test asks which index serves the order.
            conn.execute(text("SET LOCAL enable_seqscan = off"))
            conn.execute(text("SET LOCAL enable_bitmapscan = off"))
            plan = "\n".join(
                r[0]
                for r in conn.execute(
                    text(
                        "EXPLAIN SELECT m.scan_time, m.scan_id, m.width_median_m, m.change_m "
                        "FROM measurements m "
                        "WHERE m.break_id = 1 AND m.method = '1' ORDER BY m.scan_time"
                    )
                )
            )
        # The index gives the rows in time order, with the columns: no sort, no table.
        assert "Index Only Scan using ix_measurements_history" in plan
        assert "Sort" not in plan
    finally:
        store.close()


def test_sqlite_reads_a_history_from_the_covering_index(tmp_path) -> None:  # type: ignore[no-untyped-def]
    store = open_store(tmp_path / "state")
    try:
        upgrade(store)
        fill(store)
        with store.connection(write=True) as conn:
            conn.execute(text("ANALYZE"))
            plan = " ".join(
                str(r[-1])
                for r in conn.execute(
                    text(
                        "EXPLAIN QUERY PLAN SELECT m.scan_time, m.scan_id, m.width_median_m, "
                        "m.width_sigma_m, m.length_m, m.depth_m, m.change_m, m.change_sigma_m, "
                        "m.reference_id FROM measurements m "
                        "WHERE m.break_id = 1 AND m.method = '1' ORDER BY m.scan_time"
                    )
                )
            )
        # The rows in time order from the index alone: no table row, no sort.
        assert "COVERING INDEX ix_measurements_history_covering" in plan
        assert "TEMP B-TREE" not in plan
    finally:
        store.close()


def test_packed_columns_read_what_a_fetch_reads(pg_database) -> None:  # type: ignore[no-untyped-def]
    store = open_store(pg_database())
    rows = text(
        "(VALUES ('1969-07-20 20:17:40.5+00', -3, 'NaN'), ('2000-01-01 00:00:00+00', 0, '-0'),"
        " ('2026-12-21 12:00:00.000001+05', 9007199254740993, '1.5e-300'),"
        " ('1999-12-31 23:59:59.999999+00', 7, 'Infinity')) AS v (t, i, x)"
    )
    t, i, x = (literal_column(f"v.{n}") for n in "tix")
    columns = [cast(t, DateTime(timezone=True)), cast(i, BigInteger), cast(x, Float)]
    try:
        with store.connection() as conn:
            values = conn.execute(
                select(*(packed(c, k) for c, k in zip(columns, KINDS_OF, strict=True))).select_from(
                    rows
                )
            ).one()
            time, ints, floats = unpacked(values, KINDS_OF)
            fetched = conn.execute(select(*columns).select_from(rows)).all()
            empty = conn.execute(
                select(*(packed(c, k) for c, k in zip(columns, KINDS_OF, strict=True)))
                .select_from(rows)
                .where(false())
            ).one()
            with_null = conn.execute(
                select(
                    packed(cast(i, BigInteger), "int"),
                    packed(func.nullif(cast(x, Float), 0.0), "float"),
                ).select_from(rows)
            ).one()
        expected = [
            np.datetime64(r[0].astimezone(dt.UTC).replace(tzinfo=None), "us") for r in fetched
        ]
        assert list(time) == expected
        assert ints.tolist() == [r[1] for r in fetched]
        assert floats.tolist() == pytest.approx([r[2] for r in fetched], nan_ok=True)
        assert math.copysign(1.0, floats[1]) == -1.0
        assert [len(a) for a in unpacked(empty, KINDS_OF)] == [0, 0, 0]
        with pytest.raises(StoreError, match="a NULL"):
            unpacked(with_null, ["int", "float"])
    finally:
        store.close()


def test_packed_columns_refuse_what_they_cannot_read() -> None:
    five = (5).to_bytes(8, "big")
    assert unpacked([five], ["int"])[0].tolist() == [5]
    with pytest.raises(StoreError, match="lengths differ"):
        unpacked([five, five * 2], ["int", "int"])
    with pytest.raises(StoreError, match="whole 8-byte"):
        unpacked([five[:4]], ["int"])
    with pytest.raises(StoreError, match="2 value"):
        unpacked([five, five], ["int"])
    with pytest.raises(ValueError, match="kind"):
        packed(literal_column("1"), "text")
