"""Breaks on bowed, twisted and cylindrical faces against the same break on a flat one.

Each case is an exact ideal-beam scan of one 5 mm wide, 4 mm deep rectangular groove:
on a 0.5 x 0.2 m panel at 1 m (`crackwatch.sim.bowed`), leaning 20 degrees from the
vertical at several positions across the panel (the groove sees every slope of the bow),
or on a column (`crackwatch.sim.cylinder`) of 0.15-0.5 m radius at 0.8-1.5 m, its axis
vertical or tilted, 0.12 m long along the axis, round it or oblique on the unrolled face.
Prints each case's width and depth errors (median width along the break minus the true
5 mm), the mean |width error| per face and the buffer scores (completeness, correctness,
quality, `benchmarks/scoring.py`) of its cases together: accuracy only, no timing.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.scan import Scan
from crackwatch.sim.bowed import BowedPanel, bowed_panel_scan
from crackwatch.sim.cylinder import Column, column_scan
from scoring import score

FACES = (("flat", 0.0, 0.0), ("bow 6 mm", 0.006, 0.0), ("bow 20 mm", 0.02, 0.0),
         ("twist 4 mm", 0.0, 0.004))  # fmt: skip
POSITIONS_M = (-0.1, 0.0, 0.07, 0.15)
# (name, radius m, range m, sideways tilt rad, lean towards the scanner rad)
COLUMNS = (
    ("R0.15 0.8m vert", 0.15, 0.8, 0.0, 0.0),
    ("R0.15 1.5m tilt", 0.15, 1.5, 0.35, 0.0),
    ("R0.3 1.0m tilt+lean", 0.3, 1.0, 0.2, 0.25),
    ("R0.5 1.2m tilt", 0.5, 1.2, -0.3, 0.0),
)
# (arc position m, angle from the axis rad): along, round, two oblique; a vertical
# column's along and round grooves are turned 20 degrees off the grid's columns and rows.
GROOVES = ((0.0, 0.0), (0.0, np.pi / 2), (0.02, 0.6), (-0.02, -0.9))
VERTICAL_GROOVES = ((0.0, 0.35), (0.0, np.pi / 2 - 0.35), (0.02, 0.6), (-0.02, -0.9))


def _panel_truth(panel: BowedPanel) -> dict[str, Any]:
    z = np.linspace(-0.1, 0.1, 101)
    x = panel.groove_x_m + z * np.tan(panel.groove_tilt_rad)
    keep = np.abs(x) <= 0.25
    x, z = x[keep], z[keep]
    bend = panel.sag_m * (1 - (2 * x / 0.5) ** 2) + panel.twist_m * (2 * x / 0.5) * (2 * z / 0.2)
    line = np.column_stack([x, 1.0 + bend, z])
    return {"breaks": [{"centerline_m": line.tolist(), "width_m": 0.005, "depth_m": 0.004}]}


def _row(name: str, cases: list[tuple[Scan, dict[str, Any]]]) -> str:
    widths, depths, surfaces = [], [], set()
    scores = []
    for scan, truth in cases:
        result = analyze(scan)
        measurement = result.measurement
        surfaces.add(measurement.panel.plane.describe()["surface"])
        scores.append(score(result.to_json(), truth))
        if not measurement.breaks:
            widths.append(np.nan)
            depths.append(np.nan)
            continue
        b = max(measurement.breaks, key=lambda b: b.length_m)
        widths.append(float(np.median(b.width_profile_m)) * 1e3 - 5.0)
        depths.append(b.depth_m * 1e3 - 4.0)
    ccq = [float(np.mean([getattr(s, k) for s in scores])) for k in
           ("completeness", "correctness", "quality")]  # fmt: skip
    return (
        f"{name:<20} {','.join(sorted(surfaces)):<11} "
        f"{' '.join(f'{w:+.2f}' for w in widths)}; {' '.join(f'{d:+.2f}' for d in depths)}; "
        f"mean |width error| {np.nanmean(np.abs(widths)):.3f} mm, "
        f"missed {int(np.isnan(widths).sum())}; c/c/q {ccq[0]:.3f}/{ccq[1]:.3f}/{ccq[2]:.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-mrad", type=float, default=1.0, help="angular step (default 1)")
    parser.add_argument("--only", choices=("panels", "columns"), help="one kind of face only")
    args = parser.parse_args()
    if not 0.2 <= args.step_mrad <= 7.0:
        parser.error(f"--step-mrad must be within 0.2-7, got {args.step_mrad}")
    step_rad = args.step_mrad * 1e-3
    print(f"{'face':<20} {'surface':<11} width error mm per case; depth error mm; c/c/q")
    if args.only != "columns":
        for name, sag_m, twist_m in FACES:
            panels = [BowedPanel(sag_m, twist_m, groove_x_m=x_m) for x_m in POSITIONS_M]
            cases = [(bowed_panel_scan(p, step_rad=step_rad, seed=k), _panel_truth(p))
                     for k, p in enumerate(panels)]  # fmt: skip
            print(_row(name, cases), flush=True)
    if args.only != "panels":
        for name, radius_m, range_m, tilt_rad, lean_rad in COLUMNS:
            grooves = VERTICAL_GROOVES if tilt_rad == 0.0 else GROOVES
            columns = [Column(radius_m, range_m, tilt_rad, lean_rad, groove_s_m=s,
                              groove_angle_rad=angle) for s, angle in grooves]  # fmt: skip
            cases = [(column_scan(c, step_rad=step_rad, seed=k), c.truth())
                     for k, c in enumerate(columns)]  # fmt: skip
            print(_row(name, cases), flush=True)


if __name__ == "__main__":
    main()
