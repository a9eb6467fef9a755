"""Time `read_ptx` against `numpy.loadtxt` of the same PTX body (best of 3).

Writes a synthetic ~115k-point scan of a wall (with some missing returns) to a
temporary directory, then prints both times and their ratio. The two readers
take turns, so a busy machine slows both alike. Run with
`.venv/bin/python benchmarks/bench_ptx.py [RUNS]` (default 3). Not a test: it
asserts nothing.
"""

from __future__ import annotations

import datetime as dt
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from crackwatch.drivers.ptx import HEADER_LINES, read_ptx, write_ptx
from crackwatch.drivers.scan import Scan

ROWS = 340
COLUMNS = 340
STEP_RAD = 7e-4
WALL_DISTANCE_M = 5.0


def wall_scan(seed: int = 0) -> Scan:
    """A scan of a wall facing the scanner, 2 % of beams missing."""
    rng = np.random.default_rng(seed)
    elevation = (np.arange(ROWS)[::-1] - ROWS / 2) * STEP_RAD
    azimuth = (np.arange(COLUMNS) - COLUMNS / 2) * STEP_RAD
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    direction = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], axis=-1)
    xyz = direction * (WALL_DISTANCE_M / direction[..., 1:2])
    xyz += rng.normal(scale=1e-3, size=xyz.shape)
    valid = rng.random((ROWS, COLUMNS)) > 0.02
    return Scan(
        xyz=np.where(valid[..., None], xyz, np.nan),
        intensity=rng.random((ROWS, COLUMNS)),
        valid=valid,
        time=dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
    )


def best_of(runs: int, *works: Callable[[], object]) -> list[float]:
    """The best time of each of `works`, run in turn `runs` times so drift hits all alike."""
    times: list[list[float]] = [[] for _ in works]
    for _ in range(runs):
        for spent, work in zip(times, works, strict=True):
            start = time.perf_counter()
            work()
            spent.append(time.perf_counter() - start)
    return [min(spent) for spent in times]


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.ptx"
        scan = wall_scan()
        (write_s,) = best_of(runs, lambda: write_ptx(path, scan))
        read_s, loadtxt_s = best_of(
            runs, lambda: read_ptx(path), lambda: np.loadtxt(path, skiprows=HEADER_LINES)
        )
        size_mb = path.stat().st_size / 1e6
    points = ROWS * COLUMNS
    print(f"{points} points, {size_mb:.1f} MB, best of {runs}")
    print(f"write_ptx       {write_s * 1e3:8.1f} ms")
    print(f"read_ptx        {read_s * 1e3:8.1f} ms")
    print(f"numpy.loadtxt   {loadtxt_s * 1e3:8.1f} ms")
    print(f"ratio read_ptx / loadtxt = {read_s / loadtxt_s:.2f}")


if __name__ == "__main__":
    main()
