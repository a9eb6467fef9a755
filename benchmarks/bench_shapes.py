"""Cross-sections the measurement benchmark's scenes do not hold: V and rounded breaks
under other geometry (turned panel, farther panel, shallow and deep sections, a narrow V
beside a rectangle), each on a few seeds. Accuracy only (no timing): per scene and seed,
the buffer method's quality, each true break's width and depth error (extracted minus
true, mm) and the shapes read. A check that the section model is not tuned to the
benchmark's scenes.

    .venv/bin/python benchmarks/bench_shapes.py [--step-mrad 1] [--beam hds7000|ideal]
        [--seeds 0,1]
"""

from __future__ import annotations

import argparse
import dataclasses

from bench_measure import _groove

from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove, Scene, default_scene
from scoring import score


def _shaped(
    centre: tuple[float, float], angle_deg: float, length_m: float, width_m: float,
    depth_m: float, shape: str,
) -> Groove:  # fmt: skip
    return dataclasses.replace(_groove(centre, angle_deg, length_m, width_m, depth_m), shape=shape)


def scenes() -> dict[str, Scene]:
    base = default_scene()
    panel = base.panel
    return {
        "V 6x5 mm, yaw 0.25": dataclasses.replace(
            base,
            panel=dataclasses.replace(panel, yaw_rad=0.25),
            grooves=(_shaped((0.0, 0.03), 30, 0.25, 0.006, 0.005, "v"),),
        ),
        "rounded 7x4 mm at 1.5 m": dataclasses.replace(
            base,
            panel=dataclasses.replace(panel, distance_m=1.5),
            background_distance_m=3.0,
            grooves=(_shaped((0.0, 0.0), 20, 0.25, 0.007, 0.004, "rounded"),),
        ),
        "V 4x4 mm, rect 5x3 mm": dataclasses.replace(
            base,
            grooves=(
                _shaped((-0.02, 0.07), 12, 0.26, 0.004, 0.004, "v"),
                _shaped((-0.02, -0.05), 8, 0.26, 0.005, 0.003, "rect"),
            ),
        ),
        "V 10x4 mm, shallow": dataclasses.replace(
            base, grooves=(_shaped((0.0, 0.0), 40, 0.25, 0.010, 0.004, "v"),)
        ),
        "rounded 5x6 mm, deep": dataclasses.replace(
            base, grooves=(_shaped((0.0, 0.0), 70, 0.2, 0.005, 0.006, "rounded"),)
        ),
    }


def _positive_mrad(text: str) -> float:
    """argparse type: a positive finite step, mrad."""
    value = float(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive step in mrad, got {text!r}")
    return value


def _seeds(text: str) -> list[int]:
    """argparse type: comma-separated non-negative integers."""
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, got {text!r}") from exc
    if any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {text!r}")
    return seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-mrad", type=_positive_mrad, default=1.0)
    parser.add_argument("--beam", choices=sorted(BEAMS), default="hds7000")
    parser.add_argument("--seeds", type=_seeds, default="0,1", help="comma-separated")
    args = parser.parse_args()
    seeds = args.seeds
    print(f"{'scene':<24} {'seed':>4} {'qual':>6}  width/depth err mm per true break; shapes read")
    for name, scene in scenes().items():
        for seed in seeds:
            scan, truth = simulate_scan(
                scene, scene.epoch, step_rad=args.step_mrad * 1e-3, seed=seed,
                beam=BEAMS[args.beam],
            )  # fmt: skip
            doc = analyze(scan).to_json(source=name)
            s = score(doc, truth.to_json())
            errors = [
                "miss"
                if b.width_error_mm is None or b.depth_error_mm is None
                else f"{b.width_error_mm:+.2f}/{b.depth_error_mm:+.2f}"
                for b in s.breaks
            ]
            shapes = ",".join(b["shape"] for b in doc["breaks"])
            print(f"{name:<24} {seed:>4} {s.quality:6.3f}  {' '.join(errors)}; {shapes}")


if __name__ == "__main__":
    main()
