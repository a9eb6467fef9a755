"""Benchmark of the simulated HDS 7000's footprint model: time of a 115k-beam scan.

Scans the paper's Scan 1 scene (rough, grained panel with five breaks) at 1 mrad over a
window of 341 x 337 = 114,917 beams (the paper's scan had 114,997 points) with the card's
beam at 16 sub-rays (the simulator's default is 64), and checks that the cost is linear
in beams x sub-rays: the same scene at half the beams (1.414 mrad over the same window)
and at 32 sub-rays. For each it prints the best of --rounds rounds of wall and CPU time
(CPU time is what a busy shared machine disturbs least; the work runs on up to
`MAX_THREADS` threads, so CPU can exceed wall) and the cost per million sub-rays. The
ideal single-ray model is timed too.

Run: `.venv/bin/python benchmarks/bench_sim.py [--rounds 3]`. Not a test: it asserts
nothing.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace

from crackwatch.sim.instrument import HDS7000, ScanOptions, simulate_scan
from crackwatch.sim.optics import BeamProfile
from crackwatch.sim.scene import builtin_scene

WINDOW_RAD = (-0.17, 0.17, -0.168, 0.168)


def best_time(step_rad: float, beam: BeamProfile | None, rounds: int) -> tuple[int, float, float]:
    scene = builtin_scene("paper-scan1")
    best_wall, best_cpu, beams = math.inf, math.inf, 0
    for _ in range(rounds):
        wall, cpu = time.perf_counter(), time.process_time()
        scan, _ = simulate_scan(
            scene,
            scene.epoch,
            step_rad=step_rad,
            options=ScanOptions(window_rad=WINDOW_RAD),
            beam=beam,
        )
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        beams = scan.valid.size
        if cpu < best_cpu:
            best_wall, best_cpu = wall, cpu
    return beams, best_wall, best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    card16 = replace(HDS7000.beam, sub_rays=16)
    card32 = replace(card16, sub_rays=32)
    runs = [
        ("ideal, 1 ray", 1e-3, None, 1),
        ("card, 16 sub-rays, half the beams", 1e-3 * math.sqrt(2), card16, 16),
        ("card, 16 sub-rays", 1e-3, card16, 16),
        ("card, 32 sub-rays", 1e-3, card32, 32),
    ]
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    print(f"{'run':<36} {'beams':>8} {'sub-rays':>10} {'wall s':>8} {'cpu s':>8} {'cpu s/M':>8}")
    for name, step, beam, k in runs:
        beams, wall, cpu = best_time(step, beam, args.rounds)
        rays = beams * k
        print(f"{name:<36} {beams:>8} {rays:>10} {wall:>8.2f} {cpu:>8.2f} {cpu / rays * 1e6:>8.2f}")


if __name__ == "__main__":
    main()
