"""Breaks on bowed and twisted faces against the same break on a flat one.

Each case is an exact ideal-beam scan (`crackwatch.sim.bowed`) of a 0.5 x 0.2 m panel at
1 m with one 5 mm wide, 4 mm deep rectangular groove leaning 20 degrees from the
vertical, at several positions across the panel (the groove sees every slope of the
bow). Prints each case's width and depth errors (median width along the break minus the
true 5 mm) and the mean |width error| per face: accuracy only, no timing.
"""

from __future__ import annotations

import argparse

import numpy as np

from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.bowed import BowedPanel, bowed_panel_scan

FACES = (("flat", 0.0, 0.0), ("bow 6 mm", 0.006, 0.0), ("bow 20 mm", 0.02, 0.0),
         ("twist 4 mm", 0.0, 0.004))  # fmt: skip
POSITIONS_M = (-0.1, 0.0, 0.07, 0.15)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-mrad", type=float, default=1.0, help="angular step (default 1)")
    args = parser.parse_args()
    if not 0.2 <= args.step_mrad <= 7.0:
        parser.error(f"--step-mrad must be within 0.2-7, got {args.step_mrad}")
    print(f"{'face':<12} {'surface':<11} width error mm at x = {POSITIONS_M} m; depth error mm")
    for name, sag_m, twist_m in FACES:
        widths, depths, surfaces = [], [], set()
        for k, x_m in enumerate(POSITIONS_M):
            panel = BowedPanel(sag_m, twist_m, groove_x_m=x_m)
            scan = bowed_panel_scan(panel, step_rad=args.step_mrad * 1e-3, seed=k)
            measurement = analyze(scan).measurement
            surfaces.add(measurement.panel.plane.describe()["surface"])
            if not measurement.breaks:
                widths.append(np.nan)
                depths.append(np.nan)
                continue
            b = max(measurement.breaks, key=lambda b: b.length_m)
            widths.append(float(np.median(b.width_profile_m)) * 1e3 - 5.0)
            depths.append(b.depth_m * 1e3 - 4.0)
        print(
            f"{name:<12} {','.join(sorted(surfaces)):<11} "
            f"{' '.join(f'{w:+.2f}' for w in widths)}; {' '.join(f'{d:+.2f}' for d in depths)}; "
            f"mean |width error| {np.nanmean(np.abs(widths)):.3f} mm, "
            f"missed {int(np.isnan(widths).sum())}"
        )


if __name__ == "__main__":
    main()
