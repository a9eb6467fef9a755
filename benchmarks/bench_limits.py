"""Detection and measurement limits: a lone break of each width at each step.

A rectangular break 180 mm long, 30 degrees to the scan rows (`--angle-deg`; 90 runs it
along a scan column), moved `--shift-mm` across itself, depth = width (at most
5 mm), on a 240 x 160 mm panel 1 m from the HDS 7000 beam model; scored by the buffer
method (5 mm). One line per step, width and seed: completeness, correctness, the
median width error. Accuracy only (no timing).

    .venv/bin/python benchmarks/bench_limits.py [--steps 7,2] [--widths 1,2,3,4,6] [--seeds 2]
        [--angle-deg 30] [--shift-mm 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove, default_scene
from scoring import score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", default="7,2", help="angular steps in mrad, comma-separated")
    parser.add_argument("--widths", default="1,2,3,4,6", help="widths in mm, comma-separated")
    parser.add_argument("--seeds", type=int, default=2, help="seeds 0..N-1 per case")
    parser.add_argument("--angle-deg", type=float, default=30.0, help="angle to the scan rows")
    parser.add_argument("--shift-mm", type=float, default=0.0, help="shift across the break")
    args = parser.parse_args()
    base = default_scene()
    panel = dataclasses.replace(base.panel, width_m=0.24, height_m=0.16)
    angle = math.radians(args.angle_deg)
    half = 0.09 * np.array([math.cos(angle), math.sin(angle)])
    shift = args.shift_mm * 1e-3 * np.array([-math.sin(angle), math.cos(angle)])
    for step in (float(x) for x in args.steps.split(",")):
        for width_mm in (float(x) for x in args.widths.split(",")):
            for seed in range(args.seeds):
                groove = Groove(
                    start_m=tuple(shift - half),
                    end_m=tuple(shift + half),
                    width_m=width_mm * 1e-3,
                    depth_m=min(width_mm, 5.0) * 1e-3,
                )
                scene = dataclasses.replace(base, panel=panel, grooves=(groove,))
                scan, truth = simulate_scan(
                    scene, scene.epoch, step_rad=step * 1e-3, seed=seed, beam=BEAMS["hds7000"]
                )
                doc = analyze(scan).to_json(source="bench_limits")
                s = score(doc, truth.to_json())
                error = s.breaks[0].width_error_mm
                print(
                    f"step {step:g} mrad  width {width_mm:g} mm  seed {seed}  spacing "
                    f"{doc['reference']['point_spacing_mm']:.2f} mm  completeness "
                    f"{s.completeness:.2f}  correctness {s.correctness:.2f}  width error "
                    f"{'miss' if error is None else f'{error:+.2f} mm'}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
