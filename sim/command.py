"""`crackwatch sim scan`: its arguments and its body, one scan or a monitoring series.

One scan writes a PTX file (`--out`) and optionally its truth (`--truth`). With
`--series N` the scans of a series go to the directory `--out` as scan_000.ptx ...
with truth_000.json ... beside them (the truth is what a series is for); `--move-*` and
`--drift-*` move the scanner between its scans, `--surroundings` gives the panel a floor
and a side wall to register on. Variations
(`crackwatch.sim.variations`) are named options: `--section`, `--intensity` and
`--mixing` take NAME or NAME,key=value,...; the rest are numbers in their unit. Errors
are `InputError`s naming the option; nothing is written before every option is valid.
The simulator itself is imported when a scan runs, so that building the command line
parser stays cheap.
"""

from __future__ import annotations

import argparse
import datetime as dt
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from crackwatch.drivers.errors import InputError
from crackwatch.sim.intensity import INTENSITY_KINDS
from crackwatch.sim.mixing import MIXING_KINDS
from crackwatch.sim.sections import SECTION_KINDS

if TYPE_CHECKING:
    from crackwatch.sim.scene import Scene
    from crackwatch.sim.variations import Variation


def add_scan_arguments(s: argparse.ArgumentParser) -> None:
    """The variation and series options of `sim scan` (the basic ones are the caller's)."""
    s.add_argument(
        "--section", metavar="SPEC",
        help=f"every break's section: {', '.join(SECTION_KINDS)}, e.g. trapezoid,floor_share=0.3",
    )  # fmt: skip
    s.add_argument(
        "--intensity", metavar="SPEC",
        help=f"intensity transfer: {', '.join(INTENSITY_KINDS)}, e.g. logarithmic,range_exponent=2",
    )  # fmt: skip
    s.add_argument(
        "--mixing", metavar="SPEC",
        help=f"range mixing (hds7000 beam): {', '.join(MIXING_KINDS)}, e.g. strongest,gate_mm=2",
    )  # fmt: skip
    s.add_argument("--interior-reflectance", type=float, help="crack interior / face, 0.3-1.5")
    s.add_argument("--roughness-mm", type=float, help="RMS roughness of the face, 0-0.5 mm")
    s.add_argument("--incidence-deg", type=float, help="panel yaw, 0-45 degrees")
    s.add_argument("--range-m", type=float, help="distance to the panel, 0.5-2 m")
    s.add_argument("--series", type=int, metavar="N", help="N daily scans to the directory --out")
    s.add_argument(
        "--growth-mm-per-day", default="0", metavar="G[,G...]",
        help="series: growth of every break, or one value per break (default 0)",
    )  # fmt: skip
    s.add_argument(
        "--jitter-pose-mrad", type=float, default=0.0,
        help="series: scanner rotation between scans, up to 0.2 mrad",
    )  # fmt: skip
    s.add_argument(
        "--move-after", type=int, metavar="K",
        help="series: the scanner jumps before scan K (0-based) by --move-mrad and --move-mm",
    )  # fmt: skip
    s.add_argument("--move-mrad", type=float, default=0.0, help="series: the jump's turn, mrad")
    s.add_argument("--move-mm", type=float, default=0.0, help="series: the jump's shift, mm")
    s.add_argument("--drift-mrad", type=float, default=0.0, help="series: turn per scan, mrad")
    s.add_argument("--drift-mm", type=float, default=0.0, help="series: shift per scan, mm")
    s.add_argument(
        "--column", metavar="SPEC",
        help="an exact ideal-beam scan of a column with one groove instead of the scene: "
        "key=value,... of sim.cylinder.Column, e.g. radius_m=0.15,tilt_rad=0.3 ('' default)",
    )  # fmt: skip
    s.add_argument(
        "--surroundings", action="store_true",
        help="a floor below the panel and a wall left of it (what registration holds on to)",
    )  # fmt: skip


def variation_of(args: argparse.Namespace) -> Variation:
    from crackwatch.sim.variations import Variation

    return Variation.parse(
        section=args.section,
        intensity=args.intensity,
        mixing=args.mixing,
        interior_reflectance=args.interior_reflectance,
        roughness_mm=args.roughness_mm,
        incidence_deg=args.incidence_deg,
        range_m=args.range_m,
    )


def run_scan(args: argparse.Namespace) -> int:
    """The body of `crackwatch sim scan`."""
    from crackwatch.drivers.ptx import write_ptx
    from crackwatch.sim.backend import BEAMS
    from crackwatch.sim.instrument import simulate_scan
    from crackwatch.sim.moves import with_room
    from crackwatch.sim.scene import default_scene, load_scene
    from crackwatch.sim.truth import write_truth

    if args.column is not None:
        return _run_column(args)
    scene = load_scene(args.scene) if args.scene else default_scene()
    if args.surroundings:
        scene = with_room(scene)
    variation = variation_of(args)
    if args.mixing and args.beam == "ideal":
        raise InputError("--mixing needs --beam hds7000 (the ideal beam is one ray)")
    beam = BEAMS[args.beam]
    if args.series is not None:
        return _run_series(args, scene, variation)
    moving = (args.move_after, args.move_mrad, args.move_mm, args.drift_mrad, args.drift_mm)
    if args.jitter_pose_mrad or args.growth_mm_per_day != "0" or any(moving):
        raise InputError(
            "--growth-mm-per-day, --jitter-pose-mrad, --move-* and --drift-* need --series N"
        )
    scene = variation.apply(scene)
    at = args.at or scene.epoch
    scan, truth = simulate_scan(
        scene,
        at,
        step_rad=args.step_mrad * 1e-3,
        seed=args.seed,
        beam=beam,
        options=variation.scan_options(),
    )
    write_ptx(args.out, scan)
    if args.truth:
        write_truth(args.truth, truth)
    print(
        f"{args.out}: {len(scan.points)} points, {scan.shape[0]}x{scan.shape[1]} grid, "
        f"at {at.isoformat()}"
    )
    return 0


def _run_series(args: argparse.Namespace, scene: Scene, variation: Variation) -> int:
    from crackwatch.drivers.ptx import write_ptx
    from crackwatch.sim.backend import BEAMS
    from crackwatch.sim.moves import ScannerMove
    from crackwatch.sim.series import Series, simulate_series
    from crackwatch.sim.truth import write_truth

    try:
        growth = tuple(float(g) for g in args.growth_mm_per_day.split(","))
    except ValueError:
        raise InputError(
            f"--growth-mm-per-day: expected numbers separated by commas, got "
            f"{args.growth_mm_per_day!r}"
        ) from None
    move = ScannerMove(
        args.move_after, args.move_mrad, args.move_mm, args.drift_mrad, args.drift_mm
    )
    series = Series(args.series, growth, args.jitter_pose_mrad, move=move)
    series.growth_for(len(scene.grooves))
    if args.truth:
        raise InputError("--series writes truth_NNN.json beside each scan; drop --truth")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: --series needs --out to be a directory")
    stepped = replace(variation, step_mrad=args.step_mrad)
    start: dt.datetime | None = args.at
    scans = simulate_series(
        scene, series, variation=stepped, seed=args.seed, beam=BEAMS[args.beam], start=start
    )
    for i, (scan, truth) in enumerate(scans):
        # The series checks its geometry before its first scan: a bad one leaves no folder.
        out.mkdir(parents=True, exist_ok=True)
        write_ptx(out / f"scan_{i:03d}.ptx", scan)
        write_truth(out / f"truth_{i:03d}.json", truth)
        print(f"{out / f'scan_{i:03d}.ptx'}: {len(scan.points)} points at {scan.time.isoformat()}")
    return 0


def _run_column(args: argparse.Namespace) -> int:
    """One exact scan of a column (`crackwatch.sim.cylinder`) and its truth."""
    import json

    from crackwatch.drivers.atomic import atomic_write_text
    from crackwatch.drivers.ptx import write_ptx
    from crackwatch.sim.cylinder import column_scan, parse_column

    others = {"--scene": args.scene, "--series": args.series, "--surroundings": args.surroundings}
    given = [name for name, value in others.items() if value]
    if args.beam != "ideal":
        given.append("--beam hds7000")
    if given:
        raise InputError(f"--column is an ideal-beam scan of its own: drop {', '.join(given)}")
    column = parse_column(args.column)
    scan = column_scan(column, step_rad=args.step_mrad * 1e-3, seed=args.seed)
    if args.at:
        scan = replace(scan, time=args.at)
    write_ptx(args.out, scan)
    if args.truth:
        atomic_write_text(args.truth, json.dumps(column.truth(), indent=2) + "\n")
    print(f"{args.out}: {len(scan.points)} points, {scan.shape[0]}x{scan.shape[1]} grid (column)")
    return 0
