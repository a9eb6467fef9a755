"""Benchmark of the store on PostgreSQL at a fleet's size: the Python API next to raw psycopg.

1. History at size: T targets x 10 breaks x 2 years of hourly scans
   (17,520 a break), so T = 57 puts 9.99 million measurements in the table.
   The rows are made by the server itself (INSERT ... SELECT over
   generate_series, in scan-time order as a fleet writes them: one break's
   rows are spread over the whole table), at schema revision 0010 (with the
   scans' times and method counts record_measurements keeps), with the
   measurements' indexes and foreign-key checks off during the load, then
   the migrations to the newest revision run on them (timed: the break
   summaries' backfill). 2-point
   centrelines: the rows' width is not what is timed. `break_history` of one
   break (17,520 rows, numpy arrays) through the Python API, for 100 random
   breaks, median and 95th percentile after one warm-up read of each (the
   pages in the server's cache, as a dashboard's repeated reads find them);
   beside it the same columns of the same rows by one hand-written SELECT on
   raw psycopg. Then the dashboard: a break's page and a target's break list
   (`/api/targets/{target}/breaks`) through the app.
2. Recording: a scan's measurements (20 breaks, 40-point centrelines, known
   breaks so matching runs) through `record_measurements`, against raw
   psycopg doing the same writes (the target's breaks read, the measurements
   inserted, the breaks' cache updated, the scan marked) in one transaction;
   median per scan over the rounds.

The server is a throw-away one (tests/pg_server.py, with fsync on), on a
unix socket of this machine. `--data DIR` keeps it in DIR between runs: the
table is built on the first run and reused by the next ones (`--clean` removes
DIR at the end). Not a test: run it by hand,
`python benchmarks/bench_store_pg.py [--targets 57] [--queries 100] [--scans 200] [--data DIR]`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import random
import shutil
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from bench_store import N_BREAKS, year_of_breaks
from pg_server import PgServer

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.store import (
    KeptScan,
    Store,
    break_history,
    current_revision,
    head_revision,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.packing import pack_centrelines, pack_profiles
from crackwatch.daemon.store.scanbreaks import ScanBreaks

T0 = dt.datetime(2025, 1, 1, tzinfo=dt.UTC)
HOURS = 2 * 8760
BREAKS_A_TARGET = 10
LOAD_REVISION = "0010"
LINE = pack_centrelines([np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])])[0]
PROFILE = pack_profiles([np.array([0.002, 0.002])])[0]
HISTORY_DB = "history"


def _dsn(url: str) -> str:
    return url.replace("postgresql+psycopg", "postgresql")


def load_pg(url: str, n_targets: int) -> None:
    """The history table at size, made by the server; scan (t, h) has id t*HOURS + h + 1,
    break b of target t id t*10 + b, and its measurement at hour h id h*breaks + break."""
    import psycopg
    from psycopg.types.numeric import Int8

    upgrade(open_store(url), LOAD_REVISION)
    n_breaks = n_targets * BREAKS_A_TARGET
    last = T0 + dt.timedelta(hours=HOURS - 1)
    with psycopg.connect(_dsn(url)) as conn, conn.cursor() as cur:
        cur.execute("SET synchronous_commit = off")
        # Foreign keys are not checked (the rows are made consistent), indexes built after.
        cur.execute("SET session_replication_role = replica")
        cur.execute("SELECT setseed(0.25)")
        cur.execute(
            "INSERT INTO targets (id, name) SELECT t + 1, 'site/p' || t "
            "FROM generate_series(0, %(n)s - 1) t",
            {"n": Int8(n_targets)},
        )
        cur.execute(
            "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, created_at) "
            "SELECT t * %(h)s + h + 1, t + 1, %(t0)s + h * interval '1 hour', 's', 'x', 1, "
            "'processed', %(t0)s FROM generate_series(0, %(n)s - 1) t, "
            "generate_series(0, %(h)s - 1) h",
            {"h": Int8(HOURS), "t0": T0, "n": Int8(n_targets)},
        )
        cur.execute(
            "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, status, "
            "centerline, width_m) SELECT t * %(b)s + b, t + 1, b, 'B' || b, %(t0)s, %(last)s, "
            "'active', %(line)s, 0.002 FROM generate_series(0, %(n)s - 1) t, "
            "generate_series(1, %(b)s) b",
            {
                "b": Int8(BREAKS_A_TARGET),
                "t0": T0,
                "last": last,
                "n": Int8(n_targets),
                "line": LINE,
            },
        )
        cur.execute(
            "SELECT c.conname, pg_get_constraintdef(c.oid) FROM pg_constraint c "
            "WHERE c.conrelid = 'measurements'::regclass AND c.contype = 'u'"
        )
        constraints = cur.fetchall()
        cur.execute(
            "SELECT indexname, indexdef FROM pg_indexes WHERE tablename = 'measurements' "
            "AND indexname NOT IN (SELECT conname FROM pg_constraint "
            "WHERE conrelid = 'measurements'::regclass)"
        )
        indexes = cur.fetchall()
        for name, _ in constraints:
            cur.execute(f"ALTER TABLE measurements DROP CONSTRAINT {name}")
        for name, _ in indexes:
            cur.execute(f"DROP INDEX {name}")
        # Each break's first measurement is its reference (change 0); later ones refer to it.
        cur.execute(
            "INSERT INTO measurements (id, break_id, scan_id, scan_time, width_median_m, "
            "width_mean_m, width_max_m, width_sigma_m, length_m, depth_m, n_points, centerline, "
            "width_profile_m, method, change_m, change_sigma_m, reference_id) "
            "SELECT g + 1, b + 1, (b / %(per)s) * %(h)s + h + 1, %(t0)s + h * interval '1 hour', "
            "w, w, w + 1e-4, 1e-4, 0.2, 0.004, 300, %(line)s, %(profile)s, %(method)s, "
            "CASE WHEN h = 0 THEN 0 ELSE w - 0.002 END, 7e-5, "
            "CASE WHEN h = 0 THEN NULL ELSE b + 1 END "
            "FROM (SELECT g, g / %(nb)s AS h, g %% %(nb)s AS b, "
            "0.002 + (random() - 0.5) * 1e-4 AS w "
            "FROM generate_series(0, %(nb)s * %(h)s - 1) g) s",
            {
                "per": Int8(BREAKS_A_TARGET),
                "h": Int8(HOURS),
                "nb": Int8(n_breaks),
                "line": LINE,
                "profile": PROFILE,
                "method": METHOD_VERSION,
                "t0": T0,
            },
        )
        # The method counts record_measurements keeps (revision 0008): every scan measured.
        cur.execute(
            "INSERT INTO target_methods (target_id, method, scans, first_measurement_id) "
            "SELECT t + 1, %(method)s, %(h)s, t * %(per)s + 1 FROM generate_series(0, %(n)s - 1) t",
            {"method": METHOD_VERSION, "h": Int8(HOURS), "per": Int8(BREAKS_A_TARGET),
             "n": Int8(n_targets)},
        )  # fmt: skip
        cur.execute("UPDATE targets SET measured_scans = %(h)s", {"h": Int8(HOURS)})
        cur.execute("SET maintenance_work_mem = '512MB'")
        for name, definition in constraints:
            cur.execute(f"ALTER TABLE measurements ADD CONSTRAINT {name} {definition}")
        for _, definition in indexes:
            cur.execute(definition)
        for table in ("targets", "scans", "breaks", "measurements"):
            cur.execute(
                f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), "
                f"(SELECT max(id) FROM {table}))"
            )
        conn.commit()
    with psycopg.connect(_dsn(url), autocommit=True) as conn:
        conn.execute("VACUUM ANALYZE")


def _name(t: int) -> str:
    """Target t's name (a fleet's site/target, the slash left as it is in links)."""
    return f"site/p{t}"


def _percentile(ms: list[float], q: float) -> float:
    ordered = sorted(ms)
    return ordered[min(len(ordered) - 1, int(np.ceil(q * len(ordered))) - 1)]


def _summary(times: list[float]) -> str:
    ms = [x * 1e3 for x in times]
    return (
        f"median {statistics.median(ms):8.1f} ms   p95 {_percentile(ms, 0.95):8.1f} ms   "
        f"max {max(ms):8.1f} ms"
    )


def _picks(n_targets: int, queries: int) -> list[tuple[int, int]]:
    rng = random.Random(3)
    return [
        (rng.randrange(n_targets), rng.randrange(1, BREAKS_A_TARGET + 1)) for _ in range(queries)
    ]


def _timed(picks: list[tuple[int, int]], read: Callable[[int, int], int]) -> list[float]:
    for t, b in picks:  # warm-up
        read(t, b)
    times = []
    for t, b in picks:
        t0 = time.perf_counter()
        n = read(t, b)
        times.append(time.perf_counter() - t0)
        assert n == HOURS, n
    return times


def _has_scan_time(cur: Any) -> bool:
    cur.execute(
        "SELECT 1 FROM information_schema.columns "
        "WHERE table_name = 'measurements' AND column_name = 'scan_time'"
    )
    return cur.fetchone() is not None


def raw_history_sql(by_scan_time: bool) -> str:
    """The history columns of one break by a hand-written SELECT: ordered by the
    measurements' own scan time where the schema has it, else by the scans'."""
    time_of = "m.scan_time" if by_scan_time else "s.time"
    scans = "" if by_scan_time else " JOIN scans s ON s.id = m.scan_id"
    return (
        f"SELECT {time_of}, m.scan_id, m.width_median_m, m.width_sigma_m, m.length_m, "
        "m.depth_m, m.change_m, m.change_sigma_m, r.width_median_m, r.width_sigma_m "
        f"FROM measurements m{scans} LEFT JOIN measurements r ON r.id = m.reference_id "
        "WHERE m.break_id = (SELECT b.id FROM breaks b JOIN targets t ON t.id = b.target_id "
        "WHERE t.name = %s AND b.label = %s) AND m.method = %s "
        f"ORDER BY {time_of}, m.scan_id"
    )


def raw_history(cur: Any, sql: str, target: str, label: str) -> int:
    cur.execute(sql, (target, label, METHOD_VERSION))
    rows = cur.fetchall()
    columns = list(zip(*rows, strict=True))
    np.array([t.timestamp() for t in columns[0]])
    for values in columns[1:]:
        np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    return len(rows)


def bench_history(url: str, n_targets: int, queries: int, explain: bool) -> None:
    import psycopg

    n = n_targets * BREAKS_A_TARGET * HOURS
    picks = _picks(n_targets, queries)
    print(f"1. history of one break ({HOURS} rows), {queries} random breaks, {n:,} measurements")
    store = open_store(url)
    store.close()
    with psycopg.connect(_dsn(url), autocommit=True) as conn, conn.cursor() as cur:
        by_scan_time = _has_scan_time(cur)
        sql = raw_history_sql(by_scan_time)
        raw = _timed(picks, lambda t, b: raw_history(cur, sql, f"site/p{t}", f"B{b}"))
        if explain:
            cur.execute("EXPLAIN (ANALYZE, BUFFERS) " + sql, ("site/p0", "B1", METHOD_VERSION))
            print("\n".join("    " + r[0] for r in cur.fetchall()))
    store = open_store(url)
    api = _timed(picks, lambda t, b: len(break_history(store, f"site/p{t}", f"B{b}")))
    print(f"  raw psycopg SELECT (same columns) {_summary(raw)}")
    print(f"  break_history (Python API)        {_summary(api)}")
    ratio = _percentile(api, 0.95) / _percentile(raw, 0.95)
    print(f"  API / raw at p95                  {ratio:.2f}x   (target: p95 <= 20 ms)")
    bench_dashboard(store, picks[: max(1, queries // 5)])
    store.close()


def bench_dashboard(store: Store, picks: list[tuple[int, int]]) -> None:
    import tempfile

    from fastapi.testclient import TestClient

    from crackwatch.daemon.web.app import AppSettings, create_app

    with tempfile.TemporaryDirectory() as state:
        app = create_app(AppSettings(store=store, state_dir=Path(state), allowed_hosts=None))
        with TestClient(app) as client:
            pages: dict[str, Callable[[int, int], str]] = {
                "a break's page": lambda t, b: f"/targets/{_name(t)}/breaks/B{b}",
                "a target's page": lambda t, b: f"/targets/{_name(t)}",
                "a target's breaks (API)": lambda t, b: f"/api/targets/{_name(t)}/breaks",
            }
            for name, path in pages.items():

                def get(t: int, b: int, path: Callable[[int, int], str] = path) -> int:
                    response = client.get(path(t, b))
                    assert response.status_code == 200, response.text[:200]
                    return HOURS

                print(f"  dashboard, {name:40s} {_summary(_timed(picks, get))}")


UPDATE_BREAK = "UPDATE breaks SET last_seen = %s, centerline = %s, width_m = %s WHERE id = %s"


def insert_measurement_sql(by_scan_time: bool) -> str:
    columns = (
        "break_id, scan_id, width_median_m, width_mean_m, width_max_m, width_sigma_m, "
        "length_m, depth_m, n_points, centerline, width_profile_m, method, cross_section, "
        "change_m, change_sigma_m, reference_id"
    )
    if by_scan_time:
        columns += ", scan_time"
    marks = ", ".join(["%s"] * len(columns.split(",")))
    return f"INSERT INTO measurements ({columns}) VALUES ({marks})"


def raw_record(cur: Any, sql: str, scan_id: int, when: dt.datetime, breaks: list) -> None:
    """What record_measurements leaves, by raw statements: the figures built the same way
    (the breaks are known and continue B1..B20, ids 1..20, in order)."""
    figures = ScanBreaks.of(breaks, scan_id)
    lines = pack_centrelines(figures.centrelines)
    profiles = pack_profiles(figures.profiles)
    median = figures.median_m.tolist()
    cur.execute(
        "SELECT s.target_id, s.time, b.id, b.number, b.label, b.status, b.centerline, "
        "b.width_m FROM scans s LEFT JOIN breaks b ON b.target_id = s.target_id "
        "WHERE s.id = %s",
        (scan_id,),
    )
    cur.fetchall()
    ids = list(range(1, len(breaks) + 1))
    extra = (when,) if "scan_time" in sql else ()
    cur.executemany(
        sql,
        [
            (i, scan_id, m, mean, mx, s, b.length_m, b.depth_m, b.n_points, line, profile,
             METHOD_VERSION, None, None, None, None, *extra)
            for i, m, mean, mx, s, b, line, profile in zip(
                ids, median, figures.mean_m.tolist(), figures.max_m.tolist(),
                figures.sigma_m.tolist(), breaks, lines, profiles, strict=True,
            )
        ],
    )  # fmt: skip
    cur.executemany(
        UPDATE_BREAK, [(when, line, w, b) for line, w, b in zip(lines, median, ids, strict=True)]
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
    raw = psycopg.connect(_dsn(raw_url))
    with raw.cursor() as cur:
        sql = insert_measurement_sql(_has_scan_time(cur))
    # Both start from a scan that made the breaks (B1..B20, ids 1..20).
    first = record_scan(store, KeptScan("p", T0, "s0", "0" * 64, 1, None))
    record_measurements(store, first, scans[0])
    raw_store = open_store(raw_url)
    record_measurements(
        raw_store, record_scan(raw_store, KeptScan("p", T0, "s0", "0" * 64, 1, None)), scans[0]
    )
    raw_store.close()
    for i, breaks in enumerate(scans[1:], 1):
        when = T0 + dt.timedelta(hours=i)
        scan_id = record_scan(store, KeptScan("p", when, f"s{i}", "0" * 64, 1, None))
        t0 = time.perf_counter()
        labels = record_measurements(store, scan_id, breaks)
        api_times.append(time.perf_counter() - t0)
        assert labels == [f"B{b}" for b in range(1, N_BREAKS + 1)]
        with raw.cursor() as cur:
            cur.execute(
                "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status, "
                "created_at) VALUES (%s, 1, %s, %s, %s, 1, 'kept', %s)",
                (i + 1, when, f"s{i}", "0" * 64, when),
            )
        raw.commit()
        t0 = time.perf_counter()
        with raw.cursor() as cur:
            raw_record(cur, sql, i + 1, when, breaks)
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


def history_url(server: PgServer, n_targets: int) -> str:
    """The history database, built unless the kept server has it at this size already;
    migrated to the newest revision (timed) when it is older."""
    import psycopg

    url = server.url(HISTORY_DB)
    with server._admin() as admin:
        exists = admin.execute(
            "SELECT 1 FROM pg_database WHERE datname = %s", (HISTORY_DB,)
        ).fetchone()
    size = -1
    if exists:
        with psycopg.connect(_dsn(url)) as conn:
            size = conn.execute("SELECT count(*) FROM targets").fetchone()[0]
    if size != n_targets:
        with server._admin() as admin:
            admin.execute(f"DROP DATABASE IF EXISTS {HISTORY_DB} WITH (FORCE)")
            admin.execute(f"CREATE DATABASE {HISTORY_DB}")
        t0 = time.perf_counter()
        load_pg(url, n_targets)
        print(f"  built at revision {LOAD_REVISION} (INSERT ... SELECT, indexes after, "
              f"VACUUM ANALYZE) in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    else:
        print("  the kept database reused")
    store = open_store(url)
    before = current_revision(store)
    if before != head_revision():
        t0 = time.perf_counter()
        upgrade(store)
        with psycopg.connect(_dsn(url), autocommit=True) as conn:
            conn.execute("VACUUM ANALYZE")
        print(f"  migrated {before} -> {head_revision()} (and VACUUM ANALYZE) in "
              f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    store.close()
    return url


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=57, help="targets of 10 breaks (57: 10^7)")
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--scans", type=int, default=200)
    parser.add_argument("--data", type=Path, help="keep the server in DIR between runs")
    parser.add_argument("--clean", action="store_true", help="remove --data DIR at the end")
    parser.add_argument("--explain", action="store_true", help="print one history's plan")
    parser.add_argument("--skip-history", action="store_true", help="only the recording part")
    parser.add_argument("--skip-recording", action="store_true", help="only the history part")
    args = parser.parse_args()
    server = PgServer.start(fsync=True, root=args.data)
    print(f"PostgreSQL server in {server.root}, pid {os.getpid()} benchmarking")
    try:
        if not args.skip_history:
            bench_history(history_url(server, args.targets), args.targets, args.queries,
                          args.explain)  # fmt: skip
        if not args.skip_recording:
            urls: list[str] = []

            def new_url() -> str:
                urls.append(server.new_database())
                return urls[-1]

            bench_recording(new_url, args.scans)
            for url in urls:
                server.drop_database(url)
    finally:
        server.stop(remove=args.data is None or args.clean)
        if args.clean and args.data is not None:
            shutil.rmtree(args.data, ignore_errors=True)


if __name__ == "__main__":
    main()
