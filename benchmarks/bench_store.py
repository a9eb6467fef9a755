"""Benchmark of the store on real SQLite files, the Python API next to raw sqlite3.

1. History: one break with 100,000 measurements (another break shares the
   scans, so the index has to pick the right rows): `break_history` (arrays)
   and `history` (one record per row) against the equivalent raw sqlite3
   SELECT on the same file. Best of 7 interleaved runs, with the spread.
2. Recording: a year of hourly scans of 20 breaks (175,200 measurements,
   40-point centrelines that wander by ~0.3 mm from scan to scan) through
   `record_scan` + `record_measurements` (with break matching), against a raw
   sqlite3 executemany that leaves the same rows: the same packed
   centrelines and width figures (built the way the store builds them), the
   measurements, the scans and the breaks' cached centreline (checked equal,
   table by table). Each regime against its own: a
   transaction per scan (the daemon commits each call) and one transaction
   (the API in one session); best of interleaved rounds. Bytes per
   measurement of the resulting database file.
3. check_alerts on the newest scan after 100 scans and after the year, with
   the robust rate over the whole series and with a 7-day window, next to
   the same computation from `break_history` and `crossings`.

Not a test: run it by hand,
`python benchmarks/bench_store.py [--history N] [--scans N] [--repeat N] [--keep DIR]`.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import shutil
import sqlite3
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    DB_FILENAME,
    AlertThresholds,
    KeptScan,
    Store,
    break_history,
    check_alerts,
    history,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.alerts import TrendSeries, crossings
from crackwatch.daemon.store.packing import pack_centrelines, pack_profiles
from crackwatch.daemon.store.scanbreaks import ScanBreaks

T0 = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
HOUR = dt.timedelta(hours=1)
N_BREAKS = 20
K_POINTS = 40


def best_of(fn: Callable[[], Any], runs: int = 5) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def sql_time(when: dt.datetime) -> str:
    """A time as the store keeps it on SQLite (UTC text)."""
    return when.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")


def fill_history(state: Path, n: int) -> None:
    """n scans of one target, each measuring B1 and B2 (setup, by raw inserts)."""
    store = open_store(state)
    upgrade(store)
    store.close()
    conn = sqlite3.connect(state / DB_FILENAME)
    line = json.dumps([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    with conn:
        conn.execute("INSERT INTO targets (id, name) VALUES (1, 'panel-a')")
        for number in (1, 2):
            conn.execute(
                "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, status)"
                " VALUES (?, 1, ?, ?, ?, ?, 'active')",
                (number, number, f"B{number}", sql_time(T0), sql_time(T0 + (n - 1) * HOUR)),
            )
        conn.executemany(
            "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, created_at)"
            " VALUES (?, 1, ?, ?, ?, 1000, 'processed', ?)",
            (
                (i + 1, sql_time(T0 + i * HOUR), f"s{i}.ptx", "0" * 64, sql_time(T0))
                for i in range(n)
            ),
        )
        rng = np.random.default_rng(1)
        widths = 0.002 + 1e-8 * np.arange(n) + rng.normal(0, 5e-5, n)
        conn.executemany(
            "INSERT INTO measurements (break_id, scan_id, width_median_m, width_mean_m,"
            " width_max_m, width_sigma_m, length_m, depth_m, n_points, centerline,"
            " width_profile_m, method, scan_time)"
            " VALUES (?, ?, ?, ?, ?, 1e-4, 0.2, 0.004, 300, ?, '[0.002]', ?, ?)",
            (
                (b, i + 1, float(w), float(w), float(w) * 1.2, line, METHOD_VERSION, stamp)
                for i, (w, stamp) in enumerate(
                    zip(widths.tolist(), (sql_time(T0 + i * HOUR) for i in range(n)), strict=True)
                )
                for b in (1, 2)
            ),
        )
        # The method counts record_measurements keeps (methods.py reads them).
        conn.execute(
            "INSERT INTO target_methods (target_id, method, scans, first_measurement_id)"
            " VALUES (1, ?, ?, 1)",
            (METHOD_VERSION, n),
        )
        conn.execute("UPDATE targets SET measured_scans = ? WHERE id = 1", (n,))
    conn.close()


RAW_HISTORY = """
SELECT m.scan_time, m.scan_id, m.width_median_m, m.width_sigma_m, m.length_m, m.depth_m
FROM measurements m
JOIN breaks b ON b.id = m.break_id
JOIN targets t ON t.id = b.target_id
WHERE t.name = ? AND b.label = ?
ORDER BY m.scan_time, m.scan_id
"""


def bench_history(root: Path, n: int) -> None:
    state = root / "history"
    t0 = time.perf_counter()
    fill_history(state, n)
    print(
        f"history: {n} measurements of B1 (and of B2) written in {time.perf_counter() - t0:.1f} s"
    )

    raw = sqlite3.connect(state / DB_FILENAME)
    store = open_store(state)
    runs: dict[str, Callable[[], Any]] = {
        "raw": lambda: raw.execute(RAW_HISTORY, ("panel-a", "B1")).fetchall(),
        "arrays": lambda: break_history(store, "panel-a", "B1"),
        "rows": lambda: history(store, target="panel-a", break_label="B1"),
    }
    # Interleaved, so a burst of load on the shared machine hits all three alike.
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(7):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            got = fn()
            times[name].append(time.perf_counter() - t0)
            assert len(got) == n
    raw.close()
    store.close()
    best = {name: min(t) for name, t in times.items()}
    print(f"  raw sqlite3 SELECT ... fetchall      {best['raw'] * 1e3:8.1f} ms")
    for name, label in (
        ("arrays", "break_history (numpy arrays)    "),
        ("rows", "history (one HistoryRow per row)"),
    ):
        spread = sorted(a / r for a, r in zip(times[name], times["raw"], strict=True))
        print(
            f"  {label}     {best[name] * 1e3:8.1f} ms   {best[name] / best['raw']:.2f}x raw "
            f"(best of 7; rounds {spread[0]:.2f}-{spread[-1]:.2f}x; target <= 2x)"
        )


def year_of_breaks(n_scans: int, seed: int = 2) -> list[list[MeasuredBreak]]:
    """n_scans hourly scans of N_BREAKS parallel 200 mm breaks 20 mm apart."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 0.2, K_POINTS)
    scans = []
    for i in range(n_scans):
        jitter = rng.normal(0.0, 3e-4, (N_BREAKS, K_POINTS, 3))
        profile = 0.002 + 1e-7 * i + rng.normal(0.0, 5e-5, (N_BREAKS, K_POINTS))
        breaks = []
        for b in range(N_BREAKS):
            line = np.column_stack([x, np.full(K_POINTS, 0.02 * b), np.zeros(K_POINTS)])
            breaks.append(
                MeasuredBreak(
                    centerline_m=line + jitter[b],
                    width_profile_m=profile[b],
                    width_sigma_m=1e-4,
                    length_m=0.2,
                    depth_m=0.004,
                    n_points=300,
                )
            )
        scans.append(breaks)
    return scans


def record_api(state: Path, scans: list[list[MeasuredBreak]], *, one_transaction: bool) -> None:
    """Through the API as the daemon calls it (each call commits), or all in one session."""
    store = open_store(state)
    upgrade(store)
    with contextlib.ExitStack() as stack:
        target: Store | Session = store
        if one_transaction:
            target = stack.enter_context(store.session(write=True))
        for i, breaks in enumerate(scans):
            scan_id = record_scan(
                target,
                KeptScan("panel-a", T0 + i * HOUR, f"scans/{i}.ptx", f"{i:064x}", 100_000, 7e-3),
            )
            record_measurements(target, scan_id, breaks)
    store.close()


def scan_rows(
    scan_id: int, when: dt.datetime, breaks: list[MeasuredBreak]
) -> tuple[list[tuple[Any, ...]], list[tuple[Any, ...]]]:
    """The measurement rows and break updates record_measurements stores, value for value.

    Built as cheaply as the store builds them: the same width figures
    (ScanBreaks, one numpy pass over the scan's breaks), the same packing and
    the same method label. The breaks are known (break b is B<b+1>, all seen
    since T0), so what the ratio measures is the store's own work: break
    matching, statements, transactions.
    """
    figures = ScanBreaks.of(breaks, scan_id)
    lines = pack_centrelines(figures.centrelines)
    median = figures.median_m.tolist()
    ids = list(range(1, len(breaks) + 1))
    measurements = list(
        zip(
            ids,
            [scan_id] * len(breaks),
            median,
            figures.mean_m.tolist(),
            figures.max_m.tolist(),
            figures.sigma_m.tolist(),
            [b.length_m for b in breaks],
            [b.depth_m for b in breaks],
            [b.n_points for b in breaks],
            lines,
            pack_profiles(figures.profiles),
            [METHOD_VERSION] * len(breaks),
            [sql_time(when)] * len(breaks),
            strict=True,
        )
    )
    stamp = sql_time(when)
    updates = [
        (stamp, line, width, break_id)
        for line, width, break_id in zip(lines, median, ids, strict=True)
    ]
    return measurements, updates


INSERT_SCAN = (
    "INSERT INTO scans (id, target_id, time, path, sha256, n_points, step_rad, status,"
    " created_at) VALUES (?, 1, ?, ?, ?, 100000, 0.007, 'processed', ?)"
)
INSERT_MEASUREMENT = (
    "INSERT INTO measurements (break_id, scan_id, width_median_m, width_mean_m, width_max_m,"
    " width_sigma_m, length_m, depth_m, n_points, centerline, width_profile_m, method,"
    " scan_time) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
)
# Scans come in time order here, so the latest is always this one.
UPDATE_BREAK = "UPDATE breaks SET last_seen = ?, centerline = ?, width_m = ? WHERE id = ?"


def raw_schema(state: Path) -> sqlite3.Connection:
    store = open_store(state)
    upgrade(store)
    store.close()
    conn = sqlite3.connect(state / DB_FILENAME, isolation_level=None)
    conn.execute("PRAGMA synchronous = NORMAL")
    conn.execute("INSERT INTO targets (id, name) VALUES (1, 'panel-a')")
    conn.executemany(
        "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, status)"
        " VALUES (?, 1, ?, ?, ?, ?, 'active')",
        [(b, b, f"B{b}", sql_time(T0), sql_time(T0)) for b in range(1, N_BREAKS + 1)],
    )
    return conn


def record_raw_per_scan(state: Path, scans: list[list[MeasuredBreak]]) -> None:
    conn = raw_schema(state)
    for i, breaks in enumerate(scans):
        when = T0 + i * HOUR
        stamp = sql_time(when)
        measurements, updates = scan_rows(i + 1, when, breaks)
        conn.execute("BEGIN IMMEDIATE")
        conn.execute(INSERT_SCAN, (i + 1, stamp, f"scans/{i}.ptx", f"{i:064x}", stamp))
        conn.executemany(INSERT_MEASUREMENT, measurements)
        conn.executemany(UPDATE_BREAK, updates)
        conn.execute("COMMIT")
    conn.close()


def record_raw_single(state: Path, scans: list[list[MeasuredBreak]]) -> None:
    conn = raw_schema(state)
    conn.execute("BEGIN IMMEDIATE")
    for i, breaks in enumerate(scans):
        when = T0 + i * HOUR
        stamp = sql_time(when)
        measurements, updates = scan_rows(i + 1, when, breaks)
        conn.execute(INSERT_SCAN, (i + 1, stamp, f"scans/{i}.ptx", f"{i:064x}", stamp))
        conn.executemany(INSERT_MEASUREMENT, measurements)
        conn.executemany(UPDATE_BREAK, updates)
    conn.execute("COMMIT")
    conn.close()


def same_content(a: Path, b: Path) -> bool:
    """Whether two databases hold the same measurements, breaks and scans (not created_at)."""
    queries = (
        "SELECT * FROM measurements ORDER BY id",
        "SELECT * FROM breaks ORDER BY id",
        "SELECT id, target_id, time, path, sha256, n_points, step_rad, status FROM scans"
        " ORDER BY id",
    )
    conns = [sqlite3.connect(p / DB_FILENAME) for p in (a, b)]
    try:
        return all(
            conns[0].execute(q).fetchall() == conns[1].execute(q).fetchall() for q in queries
        )
    finally:
        for conn in conns:
            conn.close()


def file_bytes(state: Path) -> int:
    conn = sqlite3.connect(state / DB_FILENAME)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    conn.close()
    return (state / DB_FILENAME).stat().st_size


RECORDERS: dict[str, Callable[[Path, list[list[MeasuredBreak]]], None]] = {
    "raw executemany, a transaction per scan": record_raw_per_scan,
    "API, a transaction per call (the daemon)": partial(record_api, one_transaction=False),
    "raw executemany, one transaction": record_raw_single,
    "API in one session (an import)": partial(record_api, one_transaction=True),
}


def bench_recording(root: Path, n_scans: int, repeat: int) -> None:
    scans = year_of_breaks(n_scans)
    n = n_scans * N_BREAKS
    print(
        f"recording: {n_scans} hourly scans x {N_BREAKS} breaks = {n} measurements "
        f"(best of {repeat} interleaved rounds)"
    )
    rounds: list[dict[str, float]] = []
    sizes = {}
    for _ in range(repeat):
        seconds = {}
        for number, (name, fn) in enumerate(RECORDERS.items()):
            state = root / f"recording-{number}"
            shutil.rmtree(state, ignore_errors=True)
            t0 = time.perf_counter()
            fn(state, scans)
            seconds[name] = time.perf_counter() - t0
            sizes[name] = file_bytes(state)
        rounds.append(seconds)
        # Every way leaves the same measurements, breaks and scans.
        for number in range(1, len(RECORDERS)):
            assert same_content(root / "recording-0", root / f"recording-{number}"), number
    best = {name: min(r[name] for r in rounds) for name in RECORDERS}
    for name in RECORDERS:
        print(
            f"  {name:<42} {best[name]:7.2f} s  {best[name] / n * 1e6:6.1f} us/measurement  "
            f"{sizes[name] / n:5.0f} bytes/measurement"
        )
    names = list(RECORDERS)
    for label, api, raw in (
        ("a transaction per scan", names[1], names[0]),
        ("one transaction", names[3], names[2]),
        ("the daemon's API against raw in one transaction", names[1], names[2]),
    ):
        spread = sorted(r[api] / r[raw] for r in rounds)
        print(
            f"  API / raw, {label}: {best[api] / best[raw]:.2f}x "
            f"(rounds {spread[0]:.2f}-{spread[-1]:.2f}x; target <= 3x)"
        )
    bench_alerts(root, scans)


def bench_alerts(root: Path, scans: list[list[MeasuredBreak]]) -> None:
    """check_alerts on the newest scan after a short and after the full history."""
    limits = AlertThresholds(width_mm=10.0, rate_mm_per_day=1.0, change_mm=1.0)
    windowed = AlertThresholds(rate_mm_per_day=1.0, rate_window_days=7.0)
    short = root / "alerts-short"
    shutil.rmtree(short, ignore_errors=True)
    record_api(short, scans[:100], one_transaction=True)
    print("check_alerts on the newest scan (best of 5):")
    for state, n_scans in ((short, 100), (root / "recording-1", len(scans))):
        t_sums, t_window, t_full = time_alerts(state, n_scans, limits, windowed)
        print(
            f"  after {n_scans:5d} scans: {t_sums * 1e3:6.1f} ms (robust rate, whole series), "
            f"{t_window * 1e3:6.1f} ms (7-day rate window); from break_history "
            f"{t_full * 1e3:7.1f} ms"
        )


def time_alerts(
    state: Path, n_scans: int, limits: AlertThresholds, windowed: AlertThresholds
) -> tuple[float, float, float]:
    """Seconds of check_alerts on the newest scan, plain and windowed, and of the reference."""
    store = open_store(state)
    labels = {r.break_label for r in history(store, since=T0, until=T0 + HOUR)}
    assert len(labels) == N_BREAKS and len(break_history(store, "panel-a", "B1")) == n_scans
    t_sums, _ = best_of(lambda: check_alerts(store, n_scans, limits))
    t_window, _ = best_of(lambda: check_alerts(store, n_scans, windowed))

    def reference() -> None:
        for label in labels:
            series = break_history(store, "panel-a", label)
            widths = TrendSeries.of_widths(series.days(), series.width_mm, series.width_sigma_mm)
            crossings(label, widths, limits)

    t_full, _ = best_of(reference, runs=3)
    store.close()
    return t_sums, t_window, t_full


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--history", type=int, default=100_000, help="measurements of B1")
    parser.add_argument("--scans", type=int, default=8760, help="hourly scans to record")
    parser.add_argument("--repeat", type=int, default=3, help="rounds of the recording runs")
    parser.add_argument("--keep", type=Path, help="keep the databases in this directory")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        bench_history(root, args.history)
        bench_recording(root, args.scans, args.repeat)


if __name__ == "__main__":
    main()
