"""Per-break width and depth errors, and the coverage of the width sigma, on scans of an
independent generator (a check, never a target: nothing here is fitted to it).

For each seed and step: the generator's scan is written as PTX, read back and analysed
end to end; each true crack is paired with the extracted break covering most of it
(buffer 5 mm), and its width error is that break's median width minus the truth's median
width over the stretch the break covers (truth points within the buffer of its
centreline); its depth error likewise. Prints one row per break, then per step the mean
and worst |width error|, the share of breaks within 2 sigma, and the median sigma.

    .venv/bin/python benchmarks/bench_width.py --generator ../shared/validation/tlsgen.py \\
        [--steps 1,2,7] [--seeds 0,1,2,3] [--mixing peak]
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.ptx import read_ptx_scans
from scoring import BUFFER_M, densify


def _load(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("generator", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"{path}: not a Python module")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pairs(result: dict[str, Any], truth: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per true crack: its covering break's errors, or a miss."""
    rows = []
    lines = [(b, densify(np.asarray(b["centerline"]))[0]) for b in result["breaks"]]
    for crack in truth["cracks"]:
        points = np.asarray(crack["centerline"], dtype=np.float64)
        widths = np.asarray(crack["width_profile_mm"], dtype=np.float64)
        depths = np.asarray(crack["depth_profile_mm"], dtype=np.float64)
        best, cover, near = None, 0, None
        for b, dense in lines:
            inside = cKDTree(dense).query(points, distance_upper_bound=BUFFER_M)[0] <= BUFFER_M
            if inside.sum() > cover:
                best, cover, near = b, int(inside.sum()), inside
        row: dict[str, Any] = {"crack": crack["id"], "section": crack["section"]}
        if best is None or near is None:
            rows.append(row | {"found": False})
            continue
        true_w, true_d = float(np.median(widths[near])), float(np.median(depths[near]))
        width = float(best["width_mm"]["median"])
        rows.append(
            row
            | {
                "found": True,
                "cover": cover / len(points),
                "true_width": true_w,
                "error": width - true_w,
                "sigma": float(best["width_mm"]["sigma"]),
                "true_depth": true_d,
                "depth_error": float(best["depth_mm"]) - true_d,
                "shape": best["shape"],
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generator", type=Path, required=True, help="path to tlsgen.py")
    parser.add_argument("--steps", default="1,2,7", help="angular steps in mrad")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--mixing", default=None, help="the generator's mixing option")
    args = parser.parse_args()
    generator = _load(args.generator)
    options = {} if args.mixing is None else {"mixing": args.mixing}
    print(
        "step seed crack  a    b     c    found cover true_w  error  sigma  |e|/2s depth_err shape"
    )
    for step in [float(s) for s in args.steps.split(",")]:
        rows = []
        started = time.perf_counter()
        for seed in [int(s) for s in args.seeds.split(",")]:
            scan = generator.simulate(seed=seed, step_mrad=step, **options)
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "scan.ptx"
                path.write_text(scan.ptx_text)
                result = analyze(read_ptx_scans(path)[0]).to_json()
            for row in _pairs(result, scan.truth):
                rows.append(row)
                s = row["section"]
                head = f"{step:4.1f} {seed:4d} {row['crack']:5d}"
                head += f" {s['a']:4.2f} {s['b']:4.2f} {s['c']:+5.2f}"
                if not row["found"]:
                    print(f"{head}  miss")
                    continue
                print(
                    f"{head}  yes  {row['cover']:5.2f} {row['true_width']:6.2f}"
                    f" {row['error']:+6.2f}"
                    f" {row['sigma']:6.3f} {abs(row['error']) / max(2 * row['sigma'], 1e-9):6.2f}"
                    f" {row['depth_error']:+9.2f} {row['shape']}"
                )
        found = [r for r in rows if r["found"]]
        errors = np.array([abs(r["error"]) for r in found])
        covered = np.mean([abs(r["error"]) <= 2 * r["sigma"] for r in found]) if found else 0.0
        sigmas = np.median([r["sigma"] for r in found]) if found else float("nan")
        worst = max(found, key=lambda r: abs(r["error"])) if found else None
        print(
            f"SUMMARY step {step} mrad: {len(found)}/{len(rows)} found, mean |width error| "
            f"{errors.mean():.3f} mm, worst {worst['error'] if worst else float('nan'):+.2f} mm, "
            f"within 2 sigma {covered:.2f}, median sigma {sigmas:.3f} mm, "
            f"{time.perf_counter() - started:.0f} s"
        )


if __name__ == "__main__":
    main()
