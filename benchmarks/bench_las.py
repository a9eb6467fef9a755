"""Benchmark of reading LAS and LAZ: crackwatch's reader against laspy's on the same file.

Writes a cloud of `--points` points (LAS 1.4, point format 6, scale 0.01 mm, offsets of a
georeferenced site) as LAS and, where a LAZ backend is installed, as LAZ, into a temporary
directory; then times, interleaved and `--repeats` times each (the minimum kept):

- `laspy.read`: the records, coordinates left as raw integers;
- `laspy.read + xyz`: the same with the coordinates scaled to float64, the product a
  scan needs;
- `read_las`: crackwatch's reader, the scan with its coordinates, intensity and station.

and prints each time and the ratios of `read_las` to the other two.

Not a test: run it by hand, `python benchmarks/bench_las.py [--points 1000000] [--repeats 9]`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import laspy
import numpy as np

from crackwatch.drivers.las import read_las


def write_cloud(path: Path, n: int) -> None:
    """`n` random points over a 10 x 10 x 2 m box 500 km east, 5000 km north."""
    rng = np.random.default_rng(0)
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([1e-5, 1e-5, 1e-5])
    header.offsets = np.array([500000.0, 5000000.0, 100.0])
    las = laspy.LasData(header)
    las.x = 500000.0 + rng.uniform(0.0, 10.0, n)
    las.y = 5000000.0 + rng.uniform(0.0, 10.0, n)
    las.z = 100.0 + rng.uniform(0.0, 2.0, n)
    las.intensity = rng.integers(0, 65535, n)
    las.write(str(path))


def best_of(runs: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """The minimum wall time of each run, seconds, the runs interleaved."""
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - start)
    return {name: min(t) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    suffixes = [".las"] + ([".laz"] if laspy.LazBackend.detect_available() else [])
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in suffixes:
            path = Path(tmp) / f"cloud{suffix}"
            write_cloud(path, args.points)
            found = best_of(
                {
                    "laspy.read": lambda p=path: laspy.read(str(p)),
                    "laspy.read + xyz": lambda p=path: laspy.read(str(p)).xyz,
                    "read_las": lambda p=path: read_las(p),
                },
                args.repeats,
            )
            print(
                f"{suffix} {args.points} points: "
                + ", ".join(f"{name} {t * 1e3:.1f} ms" for name, t in found.items())
                + f"; read_las / laspy.read {found['read_las'] / found['laspy.read']:.2f}x, "
                f"/ laspy.read + xyz {found['read_las'] / found['laspy.read + xyz']:.2f}x"
            )


if __name__ == "__main__":
    main()
