"""Benchmark of crackwatch.daemon.reconstruct on a scan-like cloud.

A jittered grid on a noisy plane (about 115k points, the paper's scan size), optionally
with a step across it (a break's edge). Times scipy's Delaunay alone, `alpha_shape` at a
fixed alpha and with "auto", and prints ratios and peak traced memory. Not a test: run it
by hand, `python benchmarks/bench_reconstruct.py [--step]`.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import Delaunay

from crackwatch.daemon.reconstruct import DEFAULT_QHULL_OPTIONS, alpha_shape


def scan_like_cloud(
    side: int, spacing_m: float, step_m: float, seed: int
) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    xy = ij * spacing_m + rng.normal(0.0, 0.15 * spacing_m, ij.shape)
    z = rng.normal(0.0, 0.5e-3, len(xy)) + np.where(xy[:, 0] > side * spacing_m / 2, step_m, 0.0)
    # Metres from the scanner, as in a real scan.
    return np.c_[xy, z] + np.array([2.0, 10.0, 1.5])


def timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
    """Wall time (s), peak traced memory (MB) and result of fn()."""
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return elapsed, peak / 1e6, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--side", type=int, default=340, help="grid side (340^2 = 115600)")
    parser.add_argument("--step", action="store_true", help="add a 5 mm step across the plane")
    parser.add_argument("--alpha", type=float, default=0.01, help="fixed alpha, metres")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    pts = scan_like_cloud(args.side, 2e-3, 5e-3 if args.step else 0.0, 0)
    print(f"{len(pts)} points, step={'5 mm' if args.step else 'none'}")
    centred = pts - pts.mean(axis=0)
    runs: dict[str, list[tuple[float, float]]] = {"delaunay": [], "fixed": [], "auto": []}
    for _ in range(args.repeat):
        t, m, _ = timed(lambda: Delaunay(centred, qhull_options=DEFAULT_QHULL_OPTIONS))
        runs["delaunay"].append((t, m))
        t, m, fixed = timed(lambda: alpha_shape(pts, args.alpha))
        runs["fixed"].append((t, m))
        t, m, auto = timed(lambda: alpha_shape(pts, "auto"))
        runs["auto"].append((t, m))
    best = {k: min(v) for k, v in runs.items()}
    base = best["delaunay"][0]
    for name, (t, m) in best.items():
        print(f"{name:9s} {t:7.3f} s  {t / base:5.2f}x Delaunay  peak {m:7.1f} MB (tracemalloc)")
    for name, shape in (("fixed", fixed), ("auto", auto)):
        print(
            f"{name}: alpha={shape.alpha:.5f} m, faces={len(shape.mesh.faces)}, "
            f"components={shape.n_components}, non-manifold edges={shape.n_nonmanifold_edges}, "
            f"outside={shape.n_points_outside}, search steps={len(shape.search)}"
        )
    print(f"interval (A, B) = {auto.interval}, search interval = {auto.search_interval}")


if __name__ == "__main__":
    main()
