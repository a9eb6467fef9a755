"""Benchmark of the alpha-shape engine (crackwatch.daemon.alpha) against bare Delaunay and peers.

On one scan-like cloud per size (a jittered 2 mm grid on a noisy plane, metres from the
scanner, optionally with a 5 mm step across it), each configuration runs in a fresh
subprocess so that its peak resident memory (`ru_maxrss`) is its own:

    delaunay         scipy's Delaunay alone (Qhull, same options): the floor of the design
    delaunay-cgal    diode's CGAL Delaunay alone (if installed)
    fixed, auto      alpha_shape at --alpha and with "auto", Qhull backend
    auto-manifold    "auto" with manifold=True (the predicate's optional part c)
    auto-surface     "auto" with mode="surface" (the alpha complex's triangles)
    fixed-cgal, ...  the same with the CGAL backend (if installed)
    open3d           TriangleMesh.create_from_point_cloud_alpha_shape at --alpha
    pymeshlab        MeshLab's alpha shape filter at --alpha (only with --pymeshlab: minutes)

It prints, per configuration, the wall and CPU time of the run with the least CPU time
over --rounds rounds (each round runs every configuration once, in turn); ratios are of
CPU times, which a busy shared machine disturbs far less than wall times (every
configuration is single-threaded). Then its ratio to scipy's Delaunay and to the same
backend's bare Delaunay, peak RSS, the RSS before the timed call (interpreter, imports,
cloud), the peak's ratio to the Delaunay run's, and whether the face set (faces as sets of
input points, matched by coordinates) equals ours at the same alpha (`fixed`, or `auto`
for `auto-cgal`). Then the growth with n of every configuration.

Run: `.venv/bin/python benchmarks/bench_reconstruct.py [--sizes 115600 ...] [--large]
[--pymeshlab] [--step] [--centred]`. Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

SPACING_M = 2e-3
SMALL = (115_600,)
LARGE = (115_600, 500_000, 1_000_000, 2_000_000)
# Configurations skipped above these sizes, to keep a --large run near 15 minutes.
MAX_POINTS = {"auto-manifold": 1_000_000, "open3d": 1_000_000, "pymeshlab": 115_600}
PEERS = ("fixed-cgal", "auto-cgal", "open3d", "pymeshlab")
OURS = ("fixed", "auto", "auto-manifold", "auto-surface", "fixed-cgal", "auto-cgal")
OPTIONAL_MODULES = {"cgal": "diode", "open3d": "open3d", "pymeshlab": "pymeshlab"}


def scan_like_cloud(n: int, step_m: float, centred: bool, seed: int = 0) -> npt.NDArray[np.float64]:
    """About n points: a jittered grid of SPACING_M on a noisy plane, 2-10 m from the origin."""
    side = round(np.sqrt(n))
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    xy = ij * SPACING_M + rng.normal(0.0, 0.15 * SPACING_M, ij.shape)
    z = rng.normal(0.0, 0.5e-3, len(xy)) + np.where(xy[:, 0] > side * SPACING_M / 2, step_m, 0.0)
    pts = np.c_[xy, z]
    # Metres from the scanner, as in a real scan, unless asked to sit at the origin.
    return pts - pts.mean(axis=0) if centred else pts + np.array([2.0, 10.0, 1.5])


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def to_input_faces(
    points: npt.NDArray[np.float64], vertices: npt.NDArray[np.float64], faces: npt.NDArray[Any]
) -> tuple[npt.NDArray[np.int64], float]:
    """A peer's faces as sorted rows of input point indices, and the largest match distance."""
    from scipy.spatial import KDTree

    dist, index = KDTree(points).query(np.asarray(vertices, dtype=np.float64))
    rows = np.sort(index[np.asarray(faces, dtype=np.int64)], axis=1)
    return rows, float(dist.max()) if dist.size else 0.0


def canonical(rows: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Sorted rows in lexicographic order, duplicates removed: a face set as an array."""
    rows = np.sort(np.asarray(rows, dtype=np.int64).reshape(-1, 3), axis=1)
    return np.unique(rows, axis=0)


def worker(config: str, n: int, alpha: float, step_m: float, centred: bool, faces_out: str) -> None:
    """Run one configuration and print one JSON line; its faces go to `faces_out` (.npy)."""
    pts = scan_like_cloud(n, step_m, centred)
    run = _runner(config, pts, alpha)
    base_rss = peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    result = run()
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
    peak = peak_rss_mb()
    faces, info = _faces_of(config, pts, result)
    if faces is not None:
        np.save(faces_out, faces)
    print(
        json.dumps(
            {
                "seconds": seconds,
                "cpu_seconds": cpu_seconds,
                "peak_mb": peak,
                "base_mb": base_rss,
                "faces": None if faces is None else len(faces),
                **info,
            }
        )
    )


def _runner(config: str, pts: npt.NDArray[np.float64], alpha: float) -> Callable[[], Any]:
    """The timed call of `config` on `pts`, its imports and set-up done."""
    from scipy.spatial import Delaunay

    from crackwatch.daemon.alpha import (
        DEFAULT_QHULL_OPTIONS,
        AlphaOptions,
        alpha_shape,
        small_pages,
    )

    run: Callable[[], Any]
    if config == "delaunay":
        # The floors run under the engine's memory policy too (daemon/alpha/pages.py), so that
        # a ratio measures the engine's own work, not numpy's page advice.
        def run() -> Any:
            with small_pages():
                return Delaunay(pts - pts.mean(axis=0), qhull_options=DEFAULT_QHULL_OPTIONS)

    elif config == "delaunay-cgal":
        import diode

        def run() -> Any:
            with small_pages():
                return diode.fill_delaunay_arrays(pts - pts.mean(axis=0), False)

    elif config in OURS:
        backend = "cgal" if config.endswith("cgal") else "qhull"
        value: float | str = alpha if config.startswith("fixed") else "auto"
        manifold = config == "auto-manifold"
        mode = "surface" if config == "auto-surface" else "solid"

        def run() -> Any:
            return alpha_shape(
                pts, value, mode=mode, backend=backend, options=AlphaOptions(manifold=manifold)
            )

    elif config == "open3d":
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))

        def run() -> Any:
            return o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(pcd, alpha)

    elif config == "pymeshlab":
        import pymeshlab

        def run() -> Any:
            ms = pymeshlab.MeshSet()
            ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts))
            ms.generate_alpha_shape(alpha=pymeshlab.PureValue(alpha), filtering="Alpha Shape")
            # The mesh lives inside the MeshSet: return the set, not a dangling mesh.
            return ms

    else:
        raise SystemExit(f"unknown configuration {config!r}")

    return run


def _faces_of(
    config: str, pts: npt.NDArray[np.float64], result: Any
) -> tuple[npt.NDArray[np.int64] | None, dict[str, Any]]:
    """The faces of a configuration's result as rows of input point indices (None for
    the bare Delaunay runs), with what else it reports."""
    faces: npt.NDArray[np.int64] | None = None
    info: dict[str, Any] = {}
    if config in OURS:
        faces = np.sort(np.asarray(result.mesh.faces, dtype=np.int64), axis=1)
        info = {
            "alpha": result.alpha,
            "steps": len(result.search),
            "nonmanifold": result.n_nonmanifold_edges,
            "outside": result.n_points_outside,
            "components": result.n_components,
        }
    elif config == "open3d":
        faces, info["match_m"] = to_input_faces(
            pts, np.asarray(result.vertices), np.asarray(result.triangles)
        )
    elif config == "pymeshlab":
        mesh = result.current_mesh()
        faces, info["match_m"] = to_input_faces(pts, mesh.vertex_matrix(), mesh.face_matrix())
    return faces, info


def available(config: str) -> bool:
    import importlib.util

    for key, module in OPTIONAL_MODULES.items():
        if key in config and importlib.util.find_spec(module) is None:
            return False
    return True


def _best(old: dict[str, Any] | None, new: dict[str, Any]) -> dict[str, Any]:
    if old is None or "error" in new:
        return new
    return new if new["cpu_seconds"] < old["cpu_seconds"] else old


def launch(config: str, n: int, args: argparse.Namespace, out_dir: Path) -> dict[str, Any]:
    faces_path = out_dir / f"{config}-{n}.npy"
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        config,
        "--n",
        str(n),
        "--alpha",
        str(args.alpha),
        *(["--step"] if args.step else []),
        *(["--centred"] if args.centred else []),
        str(faces_path),
    ]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, check=True)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {args.timeout:.0f} s"}
    except subprocess.CalledProcessError as exc:
        last = (exc.stderr.strip().splitlines() or ["no message"])[-1]
        return {"error": f"failed: {last}"}
    record: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    if faces_path.exists():
        record["face_set"] = canonical(np.load(faces_path))
    return record


def report(n: int, rows: dict[str, dict[str, Any]]) -> None:
    # Without scipy's Delaunay in the run (--configs), its columns read nan.
    base = rows.get("delaunay", {"cpu_seconds": float("nan"), "peak_mb": float("nan")})
    print(f"\n{n} points")
    print(
        f"{'configuration':14s} {'wall s':>7s} {'cpu s':>7s} {'/scipy':>7s} {'/backend':>8s} "
        f"{'peak MB':>8s} {'base MB':>8s} {'/scipy':>7s} {'faces':>8s}  same faces as ours"
    )
    for config, r in rows.items():
        if "error" in r:
            print(f"{config:14s} {r['error']}")
            continue
        bare = rows.get("delaunay-cgal" if "cgal" in config else "delaunay", {})
        ours = rows.get("auto" if config == "auto-cgal" else "fixed", {}).get("face_set")
        same = ""
        if r.get("face_set") is not None and ours is not None and config.startswith(PEERS):
            same = _same(r["face_set"], ours)
        cpu = r["cpu_seconds"]
        print(
            f"{config:14s} {r['seconds']:7.2f} {cpu:7.2f} {cpu / base['cpu_seconds']:7.2f} "
            f"{cpu / bare['cpu_seconds'] if 'cpu_seconds' in bare else float('nan'):8.2f} "
            f"{r['peak_mb']:8.0f} {r['base_mb']:8.0f} {r['peak_mb'] / base['peak_mb']:7.2f} "
            f"{r['faces'] if r['faces'] is not None else '':>8}  {same}"
        )
    cpu = {c: r["cpu_seconds"] for c, r in rows.items() if "cpu_seconds" in r}
    for name, over, under in (
        ("Open3D / fixed, CGAL", "open3d", "fixed-cgal"),
        ("Open3D / fixed", "open3d", "fixed"),
        ("auto, CGAL / CGAL Delaunay", "auto-cgal", "delaunay-cgal"),
        ("auto / scipy Delaunay", "auto", "delaunay"),
    ):
        if over in cpu and under in cpu:
            print(f"  {name}: {cpu[over] / cpu[under]:.2f}")
    for config, r in rows.items():
        keys = ("alpha", "steps", "nonmanifold", "components", "outside", "match_m")
        extra = {k: r[k] for k in keys if k in r}
        if extra:
            print(f"  {config}: {extra}")


def _same(theirs: npt.NDArray[np.int64], ours: npt.NDArray[np.int64]) -> str:
    if theirs.shape == ours.shape and np.array_equal(theirs, ours):
        return "yes"
    t = {tuple(f) for f in theirs.tolist()}
    o = {tuple(f) for f in ours.tolist()}
    return f"no: {len(t - o)} faces only theirs, {len(o - t)} only ours"


def _positive(text: str) -> int:
    """argparse type: an int >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", help="numbers of points")
    parser.add_argument("--large", action="store_true", help="115.6k, 500k, 1M and 2M points")
    parser.add_argument("--pymeshlab", action="store_true", help="also MeshLab (minutes)")
    parser.add_argument("--no-peers", action="store_true", help="skip Open3D and MeshLab")
    parser.add_argument("--step", action="store_true", help="add a 5 mm step across the plane")
    parser.add_argument("--centred", action="store_true", help="cloud centred on the origin")
    parser.add_argument("--alpha", type=float, default=0.01, help="fixed alpha, metres")
    parser.add_argument("--rounds", type=_positive, default=3, help="rounds per size up to 200k")
    parser.add_argument(
        "--large-rounds", type=_positive, default=1, help="rounds per size above 200k"
    )
    parser.add_argument(
        "--configs",
        nargs="+",
        choices=["delaunay", "delaunay-cgal", *OURS, "open3d", "pymeshlab"],
        help="only these configurations (default: every one available)",
    )
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("faces_out", nargs="?", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        step_m = 5e-3 if args.step else 0.0
        worker(args.worker, args.n, args.alpha, step_m, args.centred, args.faces_out)
        return

    sizes = args.sizes or (LARGE if args.large else SMALL)
    configs = ["delaunay", "delaunay-cgal", *OURS]
    if not args.no_peers:
        configs += ["open3d", *(["pymeshlab"] if args.pymeshlab else [])]
    configs = [c for c in configs if available(c) and (not args.configs or c in args.configs)]
    print(
        f"alpha = {args.alpha} m, step = {'5 mm' if args.step else 'none'},"
        f" centred = {args.centred}"
    )
    growth: dict[str, dict[int, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            todo = [c for c in configs if n <= MAX_POINTS.get(c, n)]
            rows: dict[str, dict[str, Any]] = {}
            # Rounds over all configurations, best time kept: a load that comes and goes on
            # a shared machine then slows every configuration alike instead of one.
            for _ in range(args.rounds if n <= 200_000 else args.large_rounds):
                for config in todo:
                    if "error" not in rows.get(config, {}):
                        rows[config] = _best(rows.get(config), launch(config, n, args, Path(tmp)))
            for config, r in rows.items():
                if "cpu_seconds" in r:
                    growth.setdefault(config, {})[n] = r["cpu_seconds"]
            report(n, rows)
    if len(sizes) > 1:
        print("\ngrowth: CPU s (and exponent k of t ~ n^k from the previous size)")
        for config, times in growth.items():
            cells, prev = [], None
            for n, t in times.items():
                k = f" (k={np.log(t / prev[1]) / np.log(n / prev[0]):.2f})" if prev else ""
                cells.append(f"{n}: {t:.2f}{k}")
                prev = (n, t)
            print(f"  {config:14s} " + ", ".join(cells))


if __name__ == "__main__":
    main()
