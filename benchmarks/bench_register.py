"""Benchmark of registration: a scan registered to its reference scan against the bare
Delaunay triangulation of the same points.

The default scene with a floor and a side wall (`crackwatch.sim.moves.with_room`) is
scanned by the simulated HDS 7000 (ideal beam or its footprint) at the step given, once
at the nominal pose (the reference) and once after a jump of the scanner; both are
detected as the daemon does (registered.py: the points outside the breaks). It prints
the points, the wall and CPU time to prepare the reference (once per reference and
process, its self-check included), to register the moved scan and for scipy's Delaunay of
the same points (medians of the repeats), their ratios, and the registration's error against the
simulator's true pose.

Not a test: run it by hand,
`python benchmarks/bench_register.py [--step-mrad 1] [--beam ideal|hds7000] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.spatial import Delaunay
from scipy.spatial.transform import Rotation

from crackwatch.daemon.detect import detect_scan
from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.registered import registration_points, scales_of
from crackwatch.daemon.registration import prepare, register
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import ScanOptions, simulate_scan
from crackwatch.sim.moves import ScannerMove, with_room
from crackwatch.sim.scene import default_scene


def timed(run, repeats: int) -> tuple[tuple[float, float], object]:
    """(median wall s, median CPU s) of `repeats` runs, and the last run's result."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = run()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return (statistics.median(wall), statistics.median(cpu)), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step-mrad", type=float, default=1.0)
    parser.add_argument("--beam", choices=sorted(BEAMS), default="ideal")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--jump-mrad", type=float, default=5.0)
    parser.add_argument("--jump-mm", type=float, default=10.0)
    args = parser.parse_args()
    scene = with_room(default_scene())
    move = ScannerMove(jump_after=1, jump_mrad=args.jump_mrad, jump_mm=args.jump_mm)
    clouds = []
    for index in (0, 1):
        pose_rad, position_m = move.pose(index, seed=0)
        options = ScanOptions(pose_rad=pose_rad, position_m=position_m)
        scan, _ = simulate_scan(
            scene, scene.epoch, step_rad=args.step_mrad * 1e-3, beam=BEAMS[args.beam],
            options=options,
        )  # fmt: skip
        detected = detect_scan(scan, ScanView())
        clouds.append(
            (
                registration_points(detected.whole, detected.seen, detected.panel),
                scales_of(detected.panel),
            )
        )
    (ref_points, ref_scales), (points, scales) = clouds
    t_prepare, reference = timed(lambda: prepare(ref_points, ref_scales), args.repeats)
    t_register, found = timed(lambda: register(reference, points, scales), args.repeats)
    t_delaunay, _ = timed(lambda: Delaunay(points), args.repeats)
    pose_rad, position_m = move.pose(1, seed=0)
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_rotvec(pose_rad).as_matrix()
    truth[:3, 3] = position_m
    error = np.linalg.inv(truth) @ found.transform  # type: ignore[union-attr]
    print(
        f"step {args.step_mrad:g} mrad, beam {args.beam}, jump {args.jump_mrad:g} mrad / "
        f"{args.jump_mm:g} mm: {len(points)} points (reference {len(ref_points)})"
    )
    print("                     wall s    CPU s")
    for name, (wall, cpu) in (
        ("prepare reference", t_prepare),
        ("register", t_register),
        ("Delaunay (scipy)", t_delaunay),
    ):
        print(f"  {name:<18} {wall:7.3f}  {cpu:7.3f}")
    ratios = (t_register[0] / t_delaunay[0], t_register[1] / t_delaunay[1])
    print(f"  register / Delaunay {ratios[0]:6.3f}  {ratios[1]:7.3f} (target <= 0.3)")
    print(
        f"  {found.describe()}; error {Rotation.from_matrix(error[:3, :3]).magnitude() * 1e3:.3f}"  # type: ignore[union-attr]
        f" mrad, {np.linalg.norm(error[:3, 3]) * 1e3:.3f} mm; residual "
        f"{found.residual_m * 1e3:.3f} mm, overlap {found.overlap:.3f}, "  # type: ignore[union-attr]
        f"problem: {found.problem()}"  # type: ignore[union-attr]
    )


if __name__ == "__main__":
    main()
