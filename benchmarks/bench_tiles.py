"""Benchmark of tiled alpha shapes (crackwatch.daemon.alpha, tiles="auto") against untiled.

On the scan-like cloud of bench_reconstruct.py (jittered 2 mm grid, 0.5 mm noise, 2-10 m
from the origin), fixed alpha: scipy's bare Delaunay, the untiled engine, and the tiled
engine on 1 worker (in process) and 2 worker processes, with Qhull and, where diode is
installed, CGAL; optionally Open3D, and the automatic alpha untiled and tiled (`--auto`).
Every configuration runs in a fresh subprocess; CPU time is the timed call's, its worker
processes included; memory is sampled every 0.1 s during the timed call: the parent's
RSS, the largest worker's and the largest sum over all processes. The face sets are
compared with the untiled engine's on the same backend and alpha mode; the load average
is printed at the start and end of each size (the machine is shared).

Run: `.venv/bin/python benchmarks/bench_tiles.py [--sizes 1000000 5000000] [--open3d] [--auto]
[--configs ...]`. Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import psutil
from bench_reconstruct import canonical, scan_like_cloud

CONFIGS = (
    "delaunay",
    "fixed",
    "tiled-1",
    "tiled-2",
    "delaunay-cgal",
    "fixed-cgal",
    "tiled-cgal-1",
    "tiled-cgal-2",
)

# With --auto: the automatic alpha, untiled and over tiles (search pass + shape pass).
AUTO_CONFIGS = ("auto", "tiled-auto-2", "auto-cgal", "tiled-auto-cgal-2")


def worker(config: str, n: int, alpha: float, faces_out: str, no_faces: bool) -> None:
    """Run one configuration, print one JSON line; faces (sorted rows) go to faces_out."""
    from scipy.spatial import Delaunay

    from crackwatch.daemon.alpha import DEFAULT_QHULL_OPTIONS, alpha_shape

    pts = scan_like_cloud(n, 0.0, centred=False)
    backend = "cgal" if "cgal" in config else "qhull"
    run: Any
    if config.startswith("delaunay"):
        if backend == "cgal":
            import diode

            def run() -> Any:
                return diode.fill_delaunay_arrays(pts - pts.mean(axis=0), False)
        else:

            def run() -> Any:
                return Delaunay(pts - pts.mean(axis=0), qhull_options=DEFAULT_QHULL_OPTIONS)

    elif config.startswith(("fixed", "auto")):
        chosen = "auto" if config.startswith("auto") else alpha

        def run() -> Any:
            return alpha_shape(pts, chosen, backend=backend)

    elif config.startswith("tiled"):
        workers = int(config.rsplit("-", 1)[1])
        chosen = "auto" if "-auto" in config else alpha

        def run() -> Any:
            return alpha_shape(pts, chosen, tiles="auto", workers=workers, backend=backend)

    elif config == "open3d":
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))

        def run() -> Any:
            return o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(pcd, alpha)

    else:
        raise SystemExit(f"unknown configuration {config!r}")

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    sampler = MemorySampler()
    sampler.start()
    t0 = time.perf_counter()
    c0 = _cpu_seconds()
    result = run()
    seconds, cpu_seconds = time.perf_counter() - t0, _cpu_seconds() - c0
    sampler.stop()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    info: dict[str, Any] = {
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "peak_mb": peak_mb,
        # A call that holds the GIL throughout (Open3D) starves the sampler: ru_maxrss then.
        "parent_peak_mb": sampler.parent_peak_mb or peak_mb,
        "child_peak_mb": sampler.child_peak_mb,
        "total_peak_mb": sampler.total_peak_mb or peak_mb,
        "base_mb": base,
    }
    if config.startswith(("fixed", "tiled", "auto")):
        info["faces"] = len(result.mesh.faces)
        info["alpha"] = result.alpha
        info["interior"] = result.n_interior_tetrahedra
        info["outside"] = result.n_points_outside
        info["nonmanifold"] = result.n_nonmanifold_edges
        if not no_faces:
            np.save(faces_out, np.sort(np.asarray(result.mesh.faces, dtype=np.int64), axis=1))
    print(json.dumps(info))


class MemorySampler(threading.Thread):
    """Samples the RSS of this process and its descendants (the pool's workers) every 0.1 s.

    The pool starts workers from a forkserver, so they are not this process's children
    and `RUSAGE_CHILDREN` never sees them; sampling gives the largest worker and the
    largest sum over all processes (which ru_maxrss cannot), and the parent's own peak
    during the timed call only (ru_maxrss also counts making the cloud).
    """

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.parent_peak_mb = 0.0
        self.child_peak_mb = 0.0
        self.total_peak_mb = 0.0
        self._done = threading.Event()

    def run(self) -> None:
        me = psutil.Process()
        while not self._done.wait(0.1):
            total = me.memory_info().rss
            self.parent_peak_mb = max(self.parent_peak_mb, total / 2**20)
            for child in me.children(recursive=True):
                with contextlib.suppress(psutil.Error):
                    rss = child.memory_info().rss
                    total += rss
                    self.child_peak_mb = max(self.child_peak_mb, rss / 2**20)
            self.total_peak_mb = max(self.total_peak_mb, total / 2**20)

    def stop(self) -> None:
        self._done.set()
        self.join()


def _cpu_seconds() -> float:
    """CPU of this process, its reaped children, and live descendants with their reaped ones.

    The forkserver outlives the call and reaps the pool's workers: their CPU is in its
    children_user / children_system.
    """
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    total = own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
    for child in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            t = child.cpu_times()
            total += t.user + t.system + t.children_user + t.children_system
    return total


def launch(
    config: str, n: int, alpha: float, out_dir: Path, timeout: float, no_faces: bool
) -> dict[str, Any]:
    faces_path = out_dir / f"{config}-{n}.npy"
    cmd = [sys.executable, __file__, "--worker", config, "--n", str(n), "--alpha", str(alpha)]
    cmd += ["--no-faces"] if no_faces else []
    try:
        done = subprocess.run(
            [*cmd, str(faces_path)], capture_output=True, text=True, timeout=timeout, check=True
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout:.0f} s"}
    except subprocess.CalledProcessError as exc:
        return {"error": f"failed: {(exc.stderr.strip().splitlines() or ['no message'])[-1]}"}
    record: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    if faces_path.exists():
        record["face_set"] = canonical(np.load(faces_path))
        faces_path.unlink()
    return record


def same(theirs: npt.NDArray[np.int64], ours: npt.NDArray[np.int64]) -> str:
    if theirs.shape == ours.shape and np.array_equal(theirs, ours):
        return "yes"
    t, o = {tuple(f) for f in theirs.tolist()}, {tuple(f) for f in ours.tolist()}
    return f"no: {len(t - o)} faces only tiled, {len(o - t)} only untiled"


def report(n: int, rows: dict[str, dict[str, Any]]) -> None:
    print(f"\n{n} points")
    print(
        f"{'configuration':14s} {'wall s':>7s} {'cpu s':>7s} {'wall/fixed':>10s} "
        f"{'cpu/scipy':>9s} {'parent MB':>9s} {'worker MB':>9s} {'total MB':>8s} {'faces':>8s}"
        f" {'alpha m':>10s}  same faces as untiled"
    )
    scipy_cpu = rows.get("delaunay", {}).get("cpu_seconds", float("nan"))
    for config, r in rows.items():
        if "error" in r:
            print(f"{config:14s} {r['error']}")
            continue
        kind = "auto" if "auto" in config else "fixed"
        untiled = rows.get(f"{kind}-cgal" if "cgal" in config else kind, {})
        fixed_wall = untiled.get("seconds", float("nan"))
        verdict = ""
        if config.startswith("tiled") and "face_set" in untiled and "face_set" in r:
            verdict = same(r["face_set"], untiled["face_set"])
        print(
            f"{config:14s} {r['seconds']:7.2f} {r['cpu_seconds']:7.2f} "
            f"{r['seconds'] / fixed_wall:10.2f} {r['cpu_seconds'] / scipy_cpu:9.2f} "
            f"{r['parent_peak_mb']:9.0f} {r['child_peak_mb']:9.0f} {r['total_peak_mb']:8.0f} "
            f"{r.get('faces', ''):>8} {r.get('alpha', float('nan')):10.6f}  {verdict}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1_000_000])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS))
    parser.add_argument("--open3d", action="store_true", help="also Open3D's alpha shape")
    parser.add_argument("--auto", action="store_true", help="also the automatic alpha rows")
    parser.add_argument(
        "--no-faces", action="store_true", help="do not save and compare face sets (20M points)"
    )
    parser.add_argument("--alpha", type=float, default=0.01, help="fixed alpha, metres")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("faces_out", nargs="?", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.n, args.alpha, args.faces_out, args.no_faces)
        return
    import importlib.util

    configs = [*args.configs, *(AUTO_CONFIGS if args.auto else ()), *(["open3d"] * args.open3d)]
    if importlib.util.find_spec("diode") is None:
        configs = [c for c in configs if "cgal" not in c]
    print(f"alpha = {args.alpha} m, scan-like cloud in the scanner frame, one run each")
    print(f"load average at start: {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            rows = {}
            for config in configs:
                rows[config] = launch(config, n, args.alpha, Path(tmp), args.timeout, args.no_faces)
                shown = {k: v for k, v in rows[config].items() if k != "face_set"}
                print(f"  {config}: {json.dumps(shown)}", flush=True)
            report(n, rows)
            print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
