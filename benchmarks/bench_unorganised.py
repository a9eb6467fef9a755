"""Unorganized clouds against the organized scans they came from.

For each held-out scene (the scenes of bench_measure.py that the tests do not use) a
simulated scan is measured as it is (organized), then written as an unorganized LAS
file (points only, shuffled, no grid; LAS scale 0.01 mm) three ways: in the scanner's
frame, and moved by 500 km and by 5000 km with a rotation (heading 33 degrees, tilts of
5 and -4 degrees) as a georeferenced cloud would be. Each LAS file is read back and
measured from its known scanner position (the grid recovered by
crackwatch.daemon.beams); centrelines come back in the file's frame and are mapped into
the scanner's for scoring. Beside each cloud, the control "grid, rounded": the organized
scan moved and rounded exactly as its LAS file rounds it, measured on its own grid; a
cloud that matches its control had its grid recovered beam for beam, and what differs
from the organized scan is the rounding's effect on the measurement. Prints, per scene
and cloud, the buffer-method scores and each true break's median width error, and the
largest differences from the organized scan's and from the controls'.

    .venv/bin/python benchmarks/bench_unorganised.py [--step-mrad 2] [--seed 11]
        [--scenes "all|NAME;..."]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import laspy
import numpy as np
from scipy.spatial.transform import Rotation

from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.formats import read_scan
from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from scoring import Score, score

sys.path.insert(0, str(Path(__file__).parent))
from bench_measure import scenes

HELD_OUT = ("near-axis 10° and 80°", "wide 10 mm, yaw 0.25", "V 8 mm, rounded 6 mm")
LAS_SCALE_M = 1e-5
ROTATION = Rotation.from_euler("zyx", [33, 5, -4], degrees=True).as_matrix()
MOVES = {
    "scanner frame": (np.eye(3), np.zeros(3)),
    "500 km, turned": (ROTATION, np.array([5.0e5, 4.2e6 / 8.4, 312.0])),
    "5000 km, turned": (ROTATION, np.array([5.0e6, -3.5e6, 1250.0])),
}


def write_las(path: Path, scan: Scan, rotation: np.ndarray, offset: np.ndarray, seed: int) -> None:
    """The scan's valid points, moved and shuffled, as a LAS 1.4 file of scale 0.01 mm."""
    points = scan.points @ rotation.T + offset
    intensity = scan.intensity[scan.valid]
    order = np.random.default_rng(seed).permutation(len(points))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = [LAS_SCALE_M] * 3
    header.offsets = las_offsets(points)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[order].T
    las.intensity = np.rint(np.clip(intensity[order], 0, 1) * 65535).astype(np.uint16)
    las.write(str(path))


def las_offsets(points: np.ndarray) -> np.ndarray:
    return np.round(points.mean(axis=0))


def rounded_as_las(scan: Scan, rotation: np.ndarray, offset: np.ndarray) -> Scan:
    """The organized scan moved and rounded as its LAS file rounds it (coordinates to
    0.01 mm about the file's offsets, intensity to 16 bits), still on its grid: the
    control that tells the grid's recovery from the rounding's effect on the measurement."""
    xyz = scan.xyz @ rotation.T + offset
    base = las_offsets(xyz[scan.valid])
    xyz = np.round((xyz - base) / LAS_SCALE_M) * LAS_SCALE_M + base
    intensity = np.rint(np.clip(scan.intensity, 0, 1) * 65535) / 65535
    return dataclasses.replace(
        scan,
        xyz=xyz,
        intensity=intensity,
        scanner_position=rotation @ scan.scanner_position + offset,
    )


def measured(doc: dict, rotation: np.ndarray, offset: np.ndarray) -> dict:
    """The result with its centrelines mapped back into the scanner's frame."""
    doc = dict(doc)
    doc["breaks"] = [
        {**b, "centerline": ((np.asarray(b["centerline"]) - offset) @ rotation).tolist()}
        for b in doc["breaks"]
    ]
    return doc


def widths(s: Score) -> list[float | None]:
    return [b.width_error_mm for b in s.breaks]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--step-mrad", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument(
        "--scenes", default="all", help="all, or names from bench_measure separated by ;"
    )
    args = parser.parse_args()
    chosen = HELD_OUT if args.scenes == "all" else tuple(args.scenes.split(";"))
    table = scenes()
    unknown = [n for n in chosen if n not in table]
    if unknown:
        parser.error(f"unknown scene {unknown[0]!r}; known: {', '.join(table)}")
    worst = {"scores": 0.0, "width_mm": 0.0, "grid_mm": 0.0}
    print(f"step {args.step_mrad} mrad, seed {args.seed}, ideal beam, LAS scale 0.01 mm")
    print(f"{'scene':24} {'cloud':18} {'compl':>6} {'corr':>6} {'qual':>6} width errors (mm)")
    with tempfile.TemporaryDirectory() as folder:
        for name in chosen:
            scene = table[name]
            scan, truth = simulate_scan(
                scene, scene.epoch, step_rad=args.step_mrad * 1e-3, seed=args.seed
            )
            truth_doc = truth.to_json()
            base = score(analyze(scan).to_json(), truth_doc)
            rows = [("organized", base)]
            for label, (rotation, offset) in MOVES.items():
                path = Path(folder) / "cloud.las"
                write_las(path, scan, rotation, offset, args.seed)
                (cloud,) = read_scan(path)
                position = rotation @ scan.scanner_position + offset
                result = analyze(cloud, view=ScanView(scanner_position=position, source=label))
                rows.append((label, score(measured(result.to_json(), rotation, offset), truth_doc)))
                control = analyze(rounded_as_las(scan, rotation, offset)).to_json()
                rows.append(
                    ("  grid, rounded", score(measured(control, rotation, offset), truth_doc))
                )
            for (label, s), (_, previous) in zip(rows, [(None, None), *rows[:-1]], strict=True):
                errors = widths(s)
                if label.startswith("  ") and previous is not None:
                    for e, e0 in zip(errors, widths(previous), strict=True):
                        if e is not None and e0 is not None:
                            worst["grid_mm"] = max(worst["grid_mm"], abs(e - e0))
                print(
                    f"{name:24} {label:18} {s.completeness:6.3f} {s.correctness:6.3f} "
                    f"{s.quality:6.3f} "
                    + " ".join("miss" if e is None else f"{e:+.3f}" for e in errors)
                )
                if label.startswith("  "):
                    continue
                for key, a, b in (
                    ("scores", s.completeness, base.completeness),
                    ("scores", s.correctness, base.correctness),
                    ("scores", s.quality, base.quality),
                ):
                    worst[key] = max(worst[key], abs(a - b))
                for e, e0 in zip(errors, widths(base), strict=True):
                    if e is None or e0 is None:
                        worst["width_mm"] = max(worst["width_mm"], float("inf") if e != e0 else 0)
                    else:
                        worst["width_mm"] = max(worst["width_mm"], abs(e - e0))
    print(
        f"largest difference from the organized scan: scores {worst['scores']:.4f} "
        f"(target 0.02), width error {worst['width_mm']:.4f} mm (target 0.05); from the "
        f"organized scan rounded as its LAS file (same grid): {worst['grid_mm']:.4f} mm"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
