"""Widths at junctions against the same breaks alone: what the junction costs a width.

The junction tests' scenes (tests/daemon/measure/test_measure_junction.py): a 5 mm
rectangular branch leaving a 7 mm rounded parent at 20, 35 and 60 degrees, and a 5 mm
rectangle crossing it at 60 degrees, on a small panel, HDS 7000 beam at 1 m. Each is
scanned with its parent and alone (the same grid and seed, no parent), and alone once
more with the stretch of it that its junction shares left out (the same place along
its path), so a width error the junction causes is told from the width method's own.

    .venv/bin/python benchmarks/bench_junctions.py --step-mrad 1
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
from scipy.spatial import cKDTree

from crackwatch.daemon.measure import analysis
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove, Scene, default_scene
from scoring import BUFFER_M, densify

PARENT_HEADING = math.atan2(0.03, 0.22)


def parent_groove() -> Groove:
    """A rounded (half-ellipse) break 7 mm wide across a small panel, 8 degrees up."""
    return Groove(
        start_m=(-0.11, -0.015), end_m=(0.11, 0.015), width_m=0.007, depth_m=0.005, shape="rounded"
    )


def on_parent(a: float) -> np.ndarray:
    """The point of the parent's centreline at x = a."""
    return np.array([a, -0.015 + (a + 0.11) * 0.03 / 0.22])


def branch_groove(angle_deg: float, joined: bool = True) -> Groove:
    """A 5 mm rectangle leaving the parent at x = -0.04, `angle_deg` from it."""
    heading = PARENT_HEADING + math.radians(angle_deg)
    start = on_parent(-0.04)
    end = start + 0.085 * np.array([math.cos(heading), math.sin(heading)])
    return Groove(
        start_m=tuple(start), end_m=tuple(end), width_m=0.005, depth_m=0.004,
        parent=0 if joined else None,
    )  # fmt: skip


def crossing_groove(joined: bool = True) -> Groove:
    """A 5 mm rectangle crossing the parent at x = 0, 60 degrees from it."""
    heading = PARENT_HEADING + math.radians(60.0)
    along = 0.075 * np.array([math.cos(heading), math.sin(heading)])
    centre = on_parent(0.0)
    return Groove(
        start_m=tuple(centre - along), end_m=tuple(centre + along), width_m=0.005,
        depth_m=0.004, crosses=0 if joined else None,
    )  # fmt: skip


def panel_scene(grooves: tuple[Groove, ...], scene: Scene | None = None) -> Scene:
    """The default scene on a 0.24 x 0.18 m panel holding `grooves`."""
    scene = scene or default_scene()
    panel = dataclasses.replace(scene.panel, width_m=0.24, height_m=0.18)
    return dataclasses.replace(scene, panel=panel, grooves=grooves)


def _covered(line: np.ndarray, other: np.ndarray) -> float:
    near = cKDTree(densify(other)[0])
    return float(np.mean(near.query(densify(line)[0])[0] <= BUFFER_M))


def _width_of(scene: Scene, step_mrad: float, seed: int, truth_index: int, shared=None):
    """The width (mm) of the break best covering groove `truth_index`, and the shared
    stretches the measurement used (per break, along its whole path)."""
    seen: dict[str, list[np.ndarray]] = {}
    original = analysis.shared_stretches

    def spy(full, beams, reaches, window_m):
        out = original(full, beams, reaches, window_m)
        if shared is not None:
            out = [shared] * len(full)
        seen["shared"] = out
        return out

    analysis.shared_stretches = spy
    try:
        scan, truth = simulate_scan(
            scene, scene.epoch, step_rad=step_mrad * 1e-3, seed=seed, beam=BEAMS["hds7000"]
        )
        breaks = analyze(scan).measurement.breaks
    finally:
        analysis.shared_stretches = original
    line = truth.grooves[truth_index].centerline_m
    best = max(range(len(breaks)), key=lambda k: _covered(line, breaks[k].centerline_m))
    return breaks[best].width_median_m * 1e3, seen["shared"][best]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-mrad", type=float, default=1.0)
    args = parser.parse_args()
    cases = [(f"branch {a:g} deg", a) for a in (20.0, 35.0, 60.0)] + [("crossing 60 deg", None)]
    print(f"step {args.step_mrad:g} mrad, 5 mm rectangles; widths in mm")
    print(f"{'case':18} {'with parent':>12} {'alone':>8} {'alone, shared cut':>18}  shared (mm)")
    for name, angle in cases:
        seed = 4 if angle is None else 3
        joined = crossing_groove() if angle is None else branch_groove(angle)
        lone = crossing_groove(False) if angle is None else branch_groove(angle, False)
        with_parent, shared = _width_of(
            panel_scene((parent_groove(), joined)), args.step_mrad, seed, 1
        )
        alone, _ = _width_of(panel_scene((lone,)), args.step_mrad, seed, 0)
        cut, _ = _width_of(panel_scene((lone,)), args.step_mrad, seed, 0, shared)
        stretches = " ".join(f"[{a * 1e3:.0f}, {b * 1e3:.0f}]" for a, b in shared)
        print(f"{name:18} {with_parent:12.3f} {alone:8.3f} {cut:18.3f}  {stretches}")


if __name__ == "__main__":
    main()
