"""Benchmark of the dashboard and its API on a big SQLite store: the p95 of every route.

The store: `--targets` targets x `--breaks` breaks x `--scans` scans (default 50 x 20
x 10,000 = 10^7 measurements, 500,000 scans, one scan an hour per target), written by
bulk inserts (raw sqlite3 executemany into the schema `upgrade` makes) in the order the
daemon writes them (scan by scan, all targets interleaved in time), each break
widening slowly with noise, with its change since its first measurement; one open
alert per target (a break's warning) and a health alert. Then every page and API
route is asked `--requests` times through the app in process (FastAPI's TestClient:
the app's own time, no network), at most `--budget-s` seconds per route, and each
route's median, p95 and slowest are printed as a Markdown table. The store lives in a
temporary directory, deleted at the end (`--keep DIR` keeps it, and reuses one: one of an
older schema revision is migrated, timed). The break summaries the daemon keeps are
filled as its start would (`summaries.refresh_missing`, timed; nothing to do after a
migration, which fills them), and what refreshing them adds to recording a scan is
timed last.

Not a test: run it by hand, once (it writes some GB and takes minutes),
`python benchmarks/bench_serve.py [--targets N] [--breaks N] [--scans N] [--keep DIR]`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shutil
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from sqlalchemy import select

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.store import (
    DB_FILENAME,
    current_revision,
    head_revision,
    open_store,
    upgrade,
)
from crackwatch.daemon.store.models import Measurement
from crackwatch.daemon.store.packing import pack_centrelines, pack_profiles
from crackwatch.daemon.store.summaries import refresh_missing, refresh_scan

T0 = dt.datetime(2025, 1, 1, tzinfo=dt.UTC)
HOUR_S = 3600.0


def sql_time(when: dt.datetime) -> str:
    """A time as the store keeps it on SQLite (UTC text)."""
    return when.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")


def generate(state: Path, n_targets: int, n_breaks: int, n_scans: int) -> float:
    """Fill `state` with the store described above; the seconds it took."""
    t_start = time.perf_counter()
    store = open_store(state)
    upgrade(store)
    store.close()
    conn = sqlite3.connect(state / DB_FILENAME)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=OFF")
    x = np.linspace(0.0, 0.2, 12)
    (line,) = pack_centrelines([np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])])
    (profile,) = pack_profiles([np.full(12, 0.002)])
    times = [sql_time(T0 + dt.timedelta(hours=i)) for i in range(n_scans)]
    last = times[-1]
    with conn:
        conn.executemany(
            "INSERT INTO targets (id, name, interval_s, no_scan_intervals) VALUES (?, ?, ?, 2)",
            ((t + 1, f"site-{t // 10}/panel-{t:02d}", HOUR_S) for t in range(n_targets)),
        )
        conn.executemany(
            "INSERT INTO breaks (id, target_id, number, label, first_seen, last_seen, status,"
            " centerline, width_m) VALUES (?, ?, ?, ?, ?, ?, 'active', ?, 0.002)",
            (
                (t * n_breaks + b + 1, t + 1, b + 1, f"B{b + 1}", times[0], last, line)
                for t in range(n_targets)
                for b in range(n_breaks)
            ),
        )
    rng = np.random.default_rng(7)
    rate_m_per_scan = rng.uniform(0, 2e-7, (n_targets, n_breaks))
    per_scan = n_targets * n_breaks
    chunk = max(1, 200_000 // per_scan)
    for start in range(0, n_scans, chunk):
        stop = min(n_scans, start + chunk)
        with conn:
            conn.executemany(
                "INSERT INTO scans (id, target_id, time, path, sha256, n_points, status,"
                " created_at) VALUES (?, ?, ?, ?, ?, 30000, 'processed', ?)",
                (
                    (i * n_targets + t + 1, t + 1, times[i], f"scans/{t}/{i}.ptx", "0" * 64,
                     times[i])
                    for i in range(start, stop)
                    for t in range(n_targets)
                ),
            )  # fmt: skip
            i = np.arange(start, stop)[:, None, None]
            noise = rng.normal(0, 5e-5, (stop - start, *rate_m_per_scan.shape))
            change = rate_m_per_scan[None] * i + noise
            width = 0.002 + change
            rows = (
                (
                    (start + k) * per_scan + t * n_breaks + b + 1,
                    t * n_breaks + b + 1,
                    (start + k) * n_targets + t + 1,
                    times[start + k],
                    w, w, w * 1.2, line, profile, METHOD_VERSION, c,
                    t * n_breaks + b + 1,  # the break's first measurement: its reference
                )
                for (k, t, b), w, c in zip(
                    np.ndindex(stop - start, n_targets, n_breaks),
                    width.ravel().tolist(),
                    change.ravel().tolist(),
                    strict=True,
                )
            )  # fmt: skip
            conn.executemany(
                "INSERT INTO measurements (id, break_id, scan_id, scan_time, width_median_m,"
                " width_mean_m, width_max_m, width_sigma_m, length_m, depth_m, n_points,"
                " centerline, width_profile_m, method, change_m, change_sigma_m, reference_id)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, 1e-4, 0.2, 0.004, 300, ?, ?, ?, ?, 7e-5, ?)",
                rows,
            )
    with conn:
        # The method counts record_measurements keeps on write (methods.py reads them).
        conn.executemany(
            "INSERT INTO target_methods (target_id, method, scans, first_measurement_id)"
            " VALUES (?, ?, ?, ?)",
            ((t + 1, METHOD_VERSION, n_scans, t * n_breaks + 1) for t in range(n_targets)),
        )
        conn.execute("UPDATE targets SET measured_scans = ?", (n_scans,))
        conn.executemany(
            "INSERT INTO alerts (target_id, break_id, scan_id, last_scan_id, kind, level, value,"
            " uncertainty, threshold, message, raised_at, updated_at) VALUES"
            " (?, ?, ?, ?, 'change', 'warning', 0.6, 0.1, 0.5, ?, ?, ?)",
            (
                (t + 1, t * n_breaks + 1, t + 1, (n_scans - 1) * n_targets + t + 1,
                 f"panel-{t:02d} B1: widened 0.6 mm", last, last)
                for t in range(n_targets)
            ),
        )  # fmt: skip
        conn.execute(
            "INSERT INTO alerts (target_id, kind, level, value, uncertainty, threshold, message,"
            " raised_at, updated_at) VALUES (1, 'unreachable', 'alarm', 3, 0, 3, 'down', ?, ?)",
            (last, last),
        )
    conn.execute("ANALYZE")
    conn.close()
    return time.perf_counter() - t_start


def fill_summaries(state: Path) -> float:
    """The break summaries the daemon would have kept (summaries.py); the seconds it took."""
    t_start = time.perf_counter()
    store = open_store(state)
    refresh_missing(store)
    store.close()
    return time.perf_counter() - t_start


def measure_refresh(state: Path, shape: tuple[int, int, int], rounds: int) -> str:
    """What the summaries add to recording a scan: refreshing the breaks of a target's
    latest scan (each break's whole history read and fitted), median and p95 in ms."""
    n_targets, n_breaks, n_scans = shape
    rng = np.random.default_rng(5)
    store = open_store(state)
    times = []
    for t in rng.integers(0, n_targets, rounds):
        scan_id = (n_scans - 1) * n_targets + int(t) + 1
        t0 = time.perf_counter()
        with store.session(write=True) as session:
            # The method the store was filled with (a newer crackwatch may name another).
            method = session.scalar(
                select(Measurement.method).where(Measurement.scan_id == scan_id).limit(1)
            )
            assert refresh_scan(session, scan_id, method) == n_breaks
        times.append((time.perf_counter() - t0) * 1e3)
    store.close()
    times.sort()
    p95 = times[min(len(times) - 1, int(np.ceil(0.95 * len(times))) - 1)]
    return (
        f"refreshing the summaries of a scan's breaks ({rounds} scans): median "
        f"{statistics.median(times):.1f} ms, p95 {p95:.1f} ms"
    )


def routes(n_targets: int, n_breaks: int, n_scans: int) -> dict[str, list[str]]:
    """Each route (as a name) and the URLs asked of it, spread over the store."""
    rng = np.random.default_rng(3)
    targets = [f"site-{t // 10}/panel-{t:02d}" for t in rng.integers(0, n_targets, 8)]
    labels = [f"B{b + 1}" for b in rng.integers(0, n_breaks, 8)]
    scans = [int(s) + 1 for s in rng.integers(0, n_scans * n_targets, 8)]
    from urllib.parse import quote

    q = [quote(t, safe="") for t in targets]
    pairs = list(zip(q, labels, strict=True))
    return {
        "GET / (page)": ["/"],
        "GET /targets/{t} (page)": [f"/targets/{t}" for t in q],
        "GET /targets/{t}/breaks/{b} (page)": [f"/targets/{t}/breaks/{b}" for t, b in pairs],
        "GET /scans/{id} (page)": [f"/scans/{s}" for s in scans],
        "GET /api/targets": ["/api/targets"],
        "GET /api/targets/{t}/breaks": [f"/api/targets/{t}/breaks" for t in q],
        "GET /api/targets/{t}/breaks/{b}/history": [
            f"/api/targets/{t}/breaks/{b}/history" for t, b in pairs
        ],
        "GET /api/targets/{t}/scans": [f"/api/targets/{t}/scans" for t in q],
        "GET /api/alerts": ["/api/alerts"],
        "GET /api/openapi.json": ["/api/openapi.json"],
    }


def measure(state: Path, table: dict[str, list[str]], requests: int, budget_s: float) -> list[str]:
    from fastapi.testclient import TestClient

    from crackwatch.daemon.web.app import AppSettings, create_app

    store = open_store(state)
    settings = AppSettings(store=store, state_dir=state, allowed_hosts=("testserver",))
    out = [
        "| route | n | median ms | p95 ms | max ms |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    with TestClient(create_app(settings)) as client:
        for name, urls in table.items():
            times: list[float] = []
            started = time.perf_counter()
            for k in range(requests):
                t0 = time.perf_counter()
                response = client.get(urls[k % len(urls)])
                times.append((time.perf_counter() - t0) * 1e3)
                assert response.status_code == 200, (name, response.status_code)
                if time.perf_counter() - started > budget_s:
                    break
            times.sort()
            p95 = times[min(len(times) - 1, int(np.ceil(0.95 * len(times))) - 1)]
            line = (
                f"| {name} | {len(times)} | {statistics.median(times):.1f} | {p95:.1f} | "
                f"{times[-1]:.1f} |"
            )
            print(line, flush=True)
            out.append(line)
    store.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=50)
    parser.add_argument("--breaks", type=int, default=20)
    parser.add_argument("--scans", type=int, default=10_000)
    parser.add_argument("--requests", type=int, default=20)
    parser.add_argument("--budget-s", type=float, default=60.0)
    parser.add_argument("--keep", type=Path, help="keep (or reuse) the store in this folder")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench-serve-"))
    state = root / "state"
    try:
        if not (state / DB_FILENAME).exists():
            seconds = generate(state, args.targets, args.breaks, args.scans)
            print(f"generated in {seconds:.0f} s", flush=True)
        store = open_store(state)
        if current_revision(store) != head_revision():
            t0 = time.perf_counter()
            before = current_revision(store)
            upgrade(store)
            print(f"migrated {before} -> {head_revision()} in {time.perf_counter() - t0:.0f} s")
        store.close()
        print(f"summaries filled in {fill_summaries(state):.0f} s", flush=True)
        size_gb = (state / DB_FILENAME).stat().st_size / 1e9
        n = args.targets * args.breaks * args.scans
        print(
            f"store: {n:,} measurements ({args.targets} targets x {args.breaks} breaks x "
            f"{args.scans} scans), {size_gb:.2f} GB SQLite; {platform.machine()}, "
            f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}",
            flush=True,
        )
        lines = measure(state, routes(args.targets, args.breaks, args.scans), args.requests,
                        args.budget_s)  # fmt: skip
        print("\n".join(lines))
        print(measure_refresh(state, (args.targets, args.breaks, args.scans), rounds=10))
        print(f"load average after: {os.getloadavg()[0]:.1f}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
