"""Accuracy and speed of break measurement on a fixed set of simulated scenes.

For each scene, at the card's 7 mrad step and at a fine 1 mrad step: simulate,
write the PTX, then time the product end to end (read, detect, reconstruct,
measure, write the result JSON) beside scipy's bare Delaunay of the same
points, and score the result against the ground truth with the buffer method
(5 mm). Prints one table and a summary per step. With --repeats N both the end
to end run and the bare Delaunay are timed N times, in turn, and the fastest of
each kept (single wall-clock runs of the same Delaunay differ by up to 25% here).

    .venv/bin/python benchmarks/bench_measure.py [--steps 7,1] [--seed 0] [--beam hds7000|ideal]
        [--sub-rays N]
        [--repeats 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from crackwatch.daemon.alpha import small_pages
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.ptx import read_ptx_scans, write_ptx
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove, Scene, builtin_scene, default_scene
from scoring import score, summarize


def _groove(centre, angle_deg, length, width, depth) -> Groove:
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)]) * length / 2
    c = np.asarray(centre)
    return Groove(start_m=tuple(c - d), end_m=tuple(c + d), width_m=width, depth_m=depth)


def scenes() -> dict[str, Scene]:
    base = default_scene()
    panel = base.panel
    return {
        "default (7 mm, 4 mm)": base,
        "near-axis 10° and 80°": dataclasses.replace(
            base,
            grooves=(
                _groove((-0.05, 0.06), 10, 0.25, 0.006, 0.004),
                _groove((0.12, -0.04), 80, 0.18, 0.005, 0.004),
            ),
        ),
        "wide 10 mm, yaw 0.25": dataclasses.replace(
            base,
            panel=dataclasses.replace(panel, yaw_rad=0.25),
            grooves=(_groove((0.0, 0.0), 35, 0.28, 0.010, 0.008),),
        ),
        "narrow 3 mm at 0.8 m": dataclasses.replace(
            base,
            panel=dataclasses.replace(panel, distance_m=0.8),
            grooves=(_groove((0.02, 0.03), 48, 0.22, 0.003, 0.002),),
        ),
        "7 mm at 1.5 m": dataclasses.replace(
            base,
            panel=dataclasses.replace(panel, distance_m=1.5),
            background_distance_m=3.0,
            grooves=(_groove((-0.03, -0.02), 22, 0.25, 0.007, 0.005),),
        ),
        "three parallel 5-8 mm": dataclasses.replace(
            base,
            grooves=(
                _groove((-0.02, 0.08), 15, 0.26, 0.005, 0.004),
                _groove((-0.02, 0.00), 17, 0.26, 0.008, 0.006),
                _groove((-0.02, -0.08), 13, 0.26, 0.006, 0.005),
            ),
        ),
        "V 8 mm, rounded 6 mm": dataclasses.replace(
            base,
            grooves=(
                dataclasses.replace(_groove((-0.05, 0.05), 28, 0.22, 0.008, 0.006), shape="v"),
                dataclasses.replace(
                    _groove((0.05, -0.07), 65, 0.15, 0.006, 0.004), shape="rounded"
                ),
            ),
        ),
        "paper scan 1": builtin_scene("paper-scan1"),
        "paper scan 2": builtin_scene("paper-scan2"),
        "fork 20° off rounded": builtin_scene("fork-shallow"),
        "fork 35° V off rect": builtin_scene("fork-mid"),
        "fork 60° tapering": builtin_scene("fork-steep"),
        "crossings 60° and 35°": builtin_scene("crossing"),
        "along the columns": builtin_scene("column"),
        "no break": dataclasses.replace(base, grooves=()),
    }


@dataclasses.dataclass(frozen=True)
class Setup:
    """How each scene is scanned and measured: the simulator's seed and beam (a BEAMS
    key, its sub-rays None: the beam's own), the engine's Delaunay backend, and the
    timed runs per scene (the fastest kept)."""

    seed: int
    beam: str
    backend: str
    repeats: int
    sub_rays: int | None = None


def run(step_mrad: float, setup: Setup, folder: Path) -> list[dict]:
    rows = []
    seed, backend, sub_rays = setup.seed, setup.backend, setup.sub_rays
    profile = BEAMS[setup.beam]
    if profile is not None and sub_rays is not None:
        # More sub-rays sample the Gaussian footprint more finely (the default 16 on a
        # fixed sunflower put one in 16 at 2.6 sigma, heavier tails than the Gaussian).
        profile = dataclasses.replace(profile, sub_rays=sub_rays)
    for name, scene in scenes().items():
        scan, truth = simulate_scan(
            scene, scene.epoch, step_rad=step_mrad * 1e-3, seed=seed, beam=profile
        )
        ptx = folder / "scan.ptx"
        write_ptx(ptx, scan)
        total = bare = math.inf
        for _ in range(setup.repeats):
            t0 = time.perf_counter()
            (read,) = read_ptx_scans(ptx)
            result = analyze(read, backend=backend)
            doc = result.to_json(source=str(ptx))
            atomic_write_text(folder / "result.json", json.dumps(doc))
            total = min(total, time.perf_counter() - t0)
            points = read.points[result.measurement.panel.on_panel]
            # The floor runs under the engine's memory policy too (daemon/alpha/pages.py).
            with small_pages():
                t1 = time.perf_counter()
                Delaunay(points - points.mean(axis=0))
                bare = min(bare, time.perf_counter() - t1)
        s = score(doc, truth.to_json())
        rows.append({"name": name, "n": len(read.points), "total": total, "bare": bare,
                     "score": s, "spacing_mm": doc["reference"]["point_spacing_mm"]})  # fmt: skip
    return rows


def _positive(text: str) -> int:
    """argparse type: an int >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", default="7,1", help="angular steps in mrad, comma-separated")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--beam", choices=sorted(BEAMS), default="hds7000")
    parser.add_argument("--sub-rays", type=int, default=None, help="sub-rays per beam footprint")
    parser.add_argument(
        "--backend", choices=("auto", "qhull", "cgal"), default="qhull",
        help="the engine's Delaunay backend (the bare Delaunay timed is always scipy's)",
    )  # fmt: skip
    parser.add_argument(
        "--repeats", type=_positive, default=1, help="timed runs per scene, fastest kept"
    )
    args = parser.parse_args()
    header = (
        f"{'scene':<24} {'step':>5} {'points':>7} {'spacing':>7} {'compl':>6} {'corr':>6} "
        f"{'qual':>6}  {'width err mm (true)':<34} {'depth err mm':<20} {'e2e s':>6} "
        f"{'Delaunay s':>10} {'ratio':>5}"
    )
    print(header)
    with tempfile.TemporaryDirectory() as tmp:
        for step in (float(x) for x in args.steps.split(",")):
            setup = Setup(args.seed, args.beam, args.backend, args.repeats, args.sub_rays)
            rows = run(step, setup, Path(tmp))
            for r in rows:
                s = r["score"]
                widths = " ".join(
                    f"{b.width_error_mm:+.2f}({b.true_width_mm:.0f})"
                    if b.width_error_mm is not None else f"miss({b.true_width_mm:.0f})"
                    for b in s.breaks
                )  # fmt: skip
                depths = " ".join(
                    f"{b.depth_error_mm:+.2f}" if b.depth_error_mm is not None else "miss"
                    for b in s.breaks
                )
                print(
                    f"{r['name']:<24} {step:>5g} {r['n']:>7} {r['spacing_mm']:>7.2f} "
                    f"{s.completeness:>6.3f} {s.correctness:>6.3f} {s.quality:>6.3f}  "
                    f"{widths:<34} {depths:<20} {r['total']:>6.2f} {r['bare']:>10.2f} "
                    f"{r['total'] / r['bare']:>5.2f}"
                )
            total = summarize([r["score"] for r in rows])
            spacing = float(np.median([r["spacing_mm"] for r in rows]))
            ratio = sum(r["total"] for r in rows) / sum(r["bare"] for r in rows)
            per_scan = [r["total"] / r["bare"] for r in rows]
            print(
                f"SUMMARY {args.beam} beam, {args.backend} backend, step {step:g} mrad: "
                f"completeness {total['completeness']:.3f}, "
                f"correctness {total['correctness']:.3f}, quality {total['quality']:.3f}, "
                f"median |width error| {total['median_abs_width_error_mm']:.3f} mm "
                f"(spacing {spacing:.2f} mm, a quarter is {spacing / 4:.2f}), "
                f"median |depth error| {total['median_abs_depth_error_mm']:.3f} mm, "
                f"end-to-end / Delaunay {ratio:.2f} ({min(per_scan):.2f} to {max(per_scan):.2f} "
                "per scan)"
            )


if __name__ == "__main__":
    main()
