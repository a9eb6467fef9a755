"""Benchmark of the store on PostgreSQL, the Python API next to raw psycopg, and SQLite beside it.

1. History at size: T targets x 10 breaks x 2 years of hourly scans
   (17,520 a break), so T = 57 puts 9.99 million measurements in the table,
   bulk-loaded with COPY (2-point centrelines: the size of the table's rows
   is not what is timed). `break_history` of one break (17,520 rows, numpy
   arrays) through the Python API, for 100 random breaks: median and 95th
   percentile, after one warm-up read of each break (the table's pages in
   the server's cache, as a dashboard's repeated reads find them). The same
   on SQLite with the same rows, side by side.
2. Recording: a scan's measurements (20 breaks, 40-point centrelines, known
   breaks so matching runs) through `record_measurements`, against raw
   psycopg doing the same inserts and updates (measurements, the breaks'
   cache and fit sums, the scan's status) in one transaction; median per
   scan over the rounds.

The server is a throw-away one (tests/pg_server.py, with fsync on), on a
unix socket of this machine. Not a test: run it by hand,
`python benchmarks/bench_store_pg.py [--targets 57] [--queries 100] [--scans 200]`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import random
import sqlite3
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from bench_store import N_BREAKS, year_of_breaks
from pg_server import PgServer

from crackwatch.daemon.store import (
    DB_FILENAME,
    Store,
    break_history,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.packing import pack_centrelines, pack_profiles
from crackwatch.daemon.store.record import FIT_SUMS, ScanBreaks, fit_terms

T0 = dt.datetime(2025, 1, 1, tzinfo=dt.UTC)
HOURS = 2 * 8760
BREAKS_A_TARGET = 10
LINE = pack_centrelines([np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])])[0]
PROFILE = pack_profiles([np.array([0.002, 0.002])])[0]


def _copy(cursor: Any, sql: str, lines: Iterator[str]) -> None:
    with cursor.copy(sql) as copy:
        buffer = io.StringIO()
        for n, line in enumerate(lines, 1):
            buffer.write(line)
            if n % 200_000 == 0:
                copy.write(buffer.getvalue())
                buffer = io.StringIO()
        copy.write(buffer.getvalue())


def load_pg(url: str, n_targets: int) -> None:
    """The history table at size, by COPY; ids: scan (t, h) = t*HOURS + h + 1."""
    import psycopg

    upgrade(open_store(url))
    dsn = url.replace("postgresql+psycopg", "postgresql")
    rng = np.random.default_rng(1)
    with psycopg.connect(dsn) as conn, conn.cursor() as cur:
        cur.execute("SET synchronous_commit = off")
        _copy(cur, "COPY targets (id, name) FROM STDIN",
              (f"{t + 1}\tsite/p{t}\n" for t in range(n_targets)))  # fmt: skip
        cur.execute(
            "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, created_at) "
            "SELECT t * %(h)s + h + 1, t + 1, %(t0)s + h * interval '1 hour', 's', 'x', 1, "
            "'processed', %(t0)s FROM generate_series(0, %(n)s - 1) t, "
            "generate_series(0, %(h)s - 1) h",
            {"h": HOURS, "t0": T0, "n": n_targets},
        )
        last = T0 + dt.timedelta(hours=HOURS - 1)
        cur.execute(
            "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, status) "
            "SELECT t * %(b)s + b, t + 1, b, 'B' || b, %(t0)s, %(last)s, 'active' "
            "FROM generate_series(0, %(n)s - 1) t, generate_series(1, %(b)s) b",
            {"b": BREAKS_A_TARGET, "t0": T0, "last": last, "n": n_targets},
        )
        line, profile = "\\\\x" + LINE.hex(), "\\\\x" + PROFILE.hex()
        widths = (0.002 + rng.normal(0, 5e-5, HOURS)).tolist()

        def rows() -> Iterator[str]:
            for t in range(n_targets):
                for b in range(1, BREAKS_A_TARGET + 1):
                    break_id = t * BREAKS_A_TARGET + b
                    base = t * HOURS + 1
                    for h, w in enumerate(widths):
                        yield (
                            f"{break_id}\t{base + h}\t{w}\t{w}\t{w}\t0.0001\t0.2\t0.004\t300\t"
                            f"{line}\t{profile}\n"
                        )

        _copy(
            cur,
            "COPY measurements (break_id, scan_id, width_median_m, width_mean_m, width_max_m, "
            "width_sigma_m, length_m, depth_m, n_points, centerline, width_profile_m) FROM STDIN",
            rows(),
        )
        conn.commit()
    with psycopg.connect(dsn, autocommit=True) as conn:
        conn.execute("VACUUM ANALYZE")


def load_sqlite(state: Path, n_targets: int) -> None:
    """The same rows in a SQLite file (executemany; SQLite has no COPY)."""
    store = open_store(state)
    upgrade(store)
    store.close()
    conn = sqlite3.connect(state / DB_FILENAME)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = OFF")
    rng = np.random.default_rng(1)
    widths = (0.002 + rng.normal(0, 5e-5, HOURS)).tolist()
    stamps = [(T0 + dt.timedelta(hours=h)).strftime("%Y-%m-%d %H:%M:%S.%f") for h in range(HOURS)]
    with conn:
        conn.executemany(
            "INSERT INTO targets (id, name) VALUES (?, ?)",
            [(t + 1, f"site/p{t}") for t in range(n_targets)],
        )
        for t in range(n_targets):
            conn.executemany(
                "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, "
                "created_at) VALUES (?, ?, ?, 's', 'x', 1, 'processed', ?)",
                [(t * HOURS + h + 1, t + 1, s, stamps[0]) for h, s in enumerate(stamps)],
            )
            for b in range(1, BREAKS_A_TARGET + 1):
                break_id = t * BREAKS_A_TARGET + b
                conn.execute(
                    "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, "
                    "status) VALUES (?, ?, ?, ?, ?, ?, 'active')",
                    (break_id, t + 1, b, f"B{b}", stamps[0], stamps[-1]),
                )
                conn.executemany(
                    "INSERT INTO measurements (break_id, scan_id, width_median_m, width_mean_m,"
                    " width_max_m, width_sigma_m, length_m, depth_m, n_points, centerline,"
                    " width_profile_m) VALUES (?, ?, ?, ?, ?, 1e-4, 0.2, 0.004, 300, ?, ?)",
                    [
                        (break_id, t * HOURS + h + 1, w, w, w, LINE, PROFILE)
                        for h, w in enumerate(widths)
                    ],
                )
    conn.execute("ANALYZE")
    conn.close()


def history_times(store: Store, n_targets: int, queries: int) -> list[float]:
    rng = random.Random(3)
    picks = [
        (rng.randrange(n_targets), rng.randrange(1, BREAKS_A_TARGET + 1)) for _ in range(queries)
    ]
    for t, b in picks:  # warm-up
        break_history(store, f"site/p{t}", f"B{b}")
    times = []
    for t, b in picks:
        t0 = time.perf_counter()
        series = break_history(store, f"site/p{t}", f"B{b}")
        times.append(time.perf_counter() - t0)
        assert len(series.time) == HOURS
    return times


def _summary(times: list[float]) -> str:
    ms = sorted(x * 1e3 for x in times)
    p95 = ms[min(len(ms) - 1, int(np.ceil(0.95 * len(ms))) - 1)]
    return f"median {statistics.median(ms):7.1f} ms   p95 {p95:7.1f} ms   max {ms[-1]:7.1f} ms"


def bench_history(url: str, n_targets: int, queries: int, tmp: Path) -> None:
    n = n_targets * BREAKS_A_TARGET * HOURS
    print(f"1. history of one break ({HOURS} rows), {queries} random breaks, {n:,} measurements")
    t0 = time.perf_counter()
    load_pg(url, n_targets)
    print(f"  PostgreSQL load (COPY, then VACUUM ANALYZE)  {time.perf_counter() - t0:8.1f} s")
    store = open_store(url)
    print(f"  PostgreSQL break_history   {_summary(history_times(store, n_targets, queries))}")
    store.close()
    t0 = time.perf_counter()
    state = tmp / "sqlite"
    load_sqlite(state, n_targets)
    print(f"  SQLite load (executemany)                   {time.perf_counter() - t0:8.1f} s")
    store = open_store(state)
    print(f"  SQLite break_history       {_summary(history_times(store, n_targets, queries))}")
    store.close()


UPDATE_BREAK = (
    "UPDATE breaks SET last_seen = %s, centerline = %s, width_m = %s, fit_n = fit_n + 1, "
    + ", ".join(f"fit_{n} = fit_{n} + %s" for n in FIT_SUMS)
    + " WHERE id = %s"
)
INSERT_MEASUREMENT = (
    "INSERT INTO measurements (break_id, scan_id, width_median_m, width_mean_m, width_max_m,"
    " width_sigma_m, length_m, depth_m, n_points, centerline, width_profile_m)"
    " VALUES (%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, %s)"
)


def raw_record(
    cur: Any, scan_id: int, when: dt.datetime, breaks: list, break_ids: list[int]
) -> None:
    """What record_measurements leaves, by raw statements: the figures built the same way."""
    figures = ScanBreaks.of(breaks, scan_id)
    lines = pack_centrelines(figures.centrelines)
    median = figures.median_m.tolist()
    days = np.full(len(breaks), (when - T0).total_seconds() / 86400.0)
    terms = fit_terms(days, figures.median_m * 1e3, figures.sigma_m * 1e3)
    cur.execute("SELECT id, centerline, width_m FROM breaks WHERE target_id = 1")
    cur.fetchall()
    cur.executemany(
        INSERT_MEASUREMENT,
        list(
            zip(
                break_ids, [scan_id] * len(breaks), median, figures.mean_m.tolist(),
                figures.max_m.tolist(), figures.sigma_m.tolist(), [b.length_m for b in breaks],
                [b.depth_m for b in breaks], [b.n_points for b in breaks], lines,
                pack_profiles(figures.profiles), strict=True,
            )
        ),
    )  # fmt: skip
    cur.executemany(
        UPDATE_BREAK,
        [
            (when, line, w, *term, b)
            for line, w, term, b in zip(lines, median, terms, break_ids, strict=True)
        ],
    )
    cur.execute("UPDATE scans SET status = 'processed', error = NULL WHERE id = %s", (scan_id,))


def bench_recording(new_url: Callable[[], str], n_scans: int) -> None:
    import psycopg

    print(f"2. recording a scan's measurements ({N_BREAKS} breaks), {n_scans} scans")
    scans = year_of_breaks(n_scans + 1)
    api_url, raw_url = new_url(), new_url()
    store = open_store(api_url)
    upgrade(store)
    upgrade(open_store(raw_url))
    api_times, raw_times = [], []
    raw = psycopg.connect(raw_url.replace("postgresql+psycopg", "postgresql"))
    # Both start from a scan that made the breaks (B1..B20, ids 1..20).
    first = record_scan(store, "p", T0, "s0", "0" * 64, 1, None)
    record_measurements(store, first, scans[0])
    raw_store = open_store(raw_url)
    record_measurements(
        raw_store, record_scan(raw_store, "p", T0, "s0", "0" * 64, 1, None), scans[0]
    )
    raw_store.close()
    ids = list(range(1, N_BREAKS + 1))
    for i, breaks in enumerate(scans[1:], 1):
        when = T0 + dt.timedelta(hours=i)
        scan_id = record_scan(store, "p", when, f"s{i}", "0" * 64, 1, None)
        t0 = time.perf_counter()
        labels = record_measurements(store, scan_id, breaks)
        api_times.append(time.perf_counter() - t0)
        assert labels == [f"B{b}" for b in ids]
        with raw.cursor() as cur:
            cur.execute(
                "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, "
                "created_at) VALUES (%s, 1, %s, %s, %s, 1, 'kept', %s)",
                (i + 1, when, f"s{i}", "0" * 64, when),
            )
        raw.commit()
        t0 = time.perf_counter()
        with raw.cursor() as cur:
            raw_record(cur, i + 1, when, breaks, ids)
        raw.commit()
        raw_times.append(time.perf_counter() - t0)
    raw.close()
    store.close()
    api, rawm = statistics.median(api_times), statistics.median(raw_times)
    print(f"  raw psycopg, one transaction       median {rawm * 1e3:6.2f} ms a scan")
    print(
        f"  record_measurements (Python API)   median {api * 1e3:6.2f} ms a scan   "
        f"{api / rawm:.2f}x raw (target <= 2x)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=57, help="targets of 10 breaks (57: 10^7)")
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--scans", type=int, default=200)
    parser.add_argument("--skip-history", action="store_true", help="only the recording part")
    args = parser.parse_args()
    server = PgServer.start(fsync=True)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if not args.skip_history:
                bench_history(server.new_database(), args.targets, args.queries, Path(tmp))
            bench_recording(server.new_database, args.scans)
    finally:
        server.stop()


if __name__ == "__main__":
    main()
