"""Robustness of the width measurement: a matrix of scan conditions, each error over its target.

On our simulator (`--generator sim`, the default): one factor at a time around a base
case, a small factorial over section x intensity transfer x range mixing, and monitoring
series run through the real pipeline and a temporary SQLite store. With `--generator
tlsgen --tlsgen PATH` the same kind of matrix on the independent generator's scans (its
seeds, steps, mixing, interior reflectance, forced sections, and a series of days); a
check, never a tuning target. Each cell prints its errors and each over its target
(robust_cells.py, robust_series.py say which); the run ends with the matrix's WORST cell.

The base case: a 0.26 x 0.18 m panel face-on at 1 m with three breaks 3, 5 and 8 mm wide
(3, 4, 5 mm deep) at 6, -9 and 14 degrees, so that beams cross them at many sub-spacing
offsets; the HDS 7000 footprint (3.8 mm at 1 m), rectangular sections, linear intensity,
power-weighted mixing, the crack interior as bright as the face, no roughness. The step is
2 mrad: the coarsest step the strict width target (0.25 mm for every break) applies to,
and the step of the series target, so a base that passes there passes with margin at
finer steps; 1 mrad costs four times the beams and is one of the step cells. The 3 mm
break is narrower than the footprint: its width is judged, its depth is not.

    .venv/bin/python benchmarks/bench_robust.py --quick [--seeds 0] [--markdown FILE]
    .venv/bin/python benchmarks/bench_robust.py --generator tlsgen \\
        --tlsgen ../shared/validation/tlsgen.py --quick [--seeds 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from robust_cells import Cell, judge, matrix_text, score_scan, worst_ratio, worst_text
from robust_series import SERIES_HEADER, SeriesCell, run_series, series_row, series_worst
from robust_tlsgen import footprint_mm, load_tlsgen, tlsgen_scan, truth_for_score

from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.errors import CrackwatchError
from crackwatch.sim.instrument import HDS7000, simulate_scan
from crackwatch.sim.scene import Groove, Panel, Scene, default_scene
from crackwatch.sim.series import Series, simulate_series
from crackwatch.sim.variations import Variation

BASE_STEP_MRAD = 2.0
BASE_RANGE_M = 1.0
SERIES_SCANS = 8
SERIES_GROWTH_MM_PER_DAY = (0.05, 0.0, 0.10)
SERIES_JITTER_MRAD = 0.2
TLSGEN_GROWTH_MM_PER_DAY = 0.05
TLSGEN_JITTER_MRAD = 0.1


def bench_scene() -> Scene:
    base = default_scene()

    def groove(centre_b: float, angle_deg: float, width_mm: float, depth_mm: float) -> Groove:
        a = math.radians(angle_deg)
        d = np.array([math.cos(a), math.sin(a)]) * 0.09
        c = np.array([0.0, centre_b])
        return Groove(tuple(c - d), tuple(c + d), width_mm * 1e-3, depth_mm * 1e-3)

    return dataclasses.replace(
        base,
        panel=Panel(0.26, 0.18, 0.03, BASE_RANGE_M),
        grooves=(groove(0.055, 6, 3, 3), groove(0.0, -9, 5, 4), groove(-0.055, 14, 8, 5)),
    )


def _levels(quick: bool) -> dict[str, list[dict[str, Any]]]:
    """Factor -> its levels other than the base, as Variation.parse keywords."""
    sections = ["v", "rounded", "semi-elliptical", "trapezoid", "asymmetric", "jagged"]
    return {
        "section": [{"section": s} for s in sections],
        "intensity": [
            {"intensity": s} for s in ("saturating", "logarithmic", "logarithmic,range_exponent=2")
        ],
        "interior": [{"interior_reflectance": v} for v in (0.3, 0.6, 1.5)],
        "mixing": [{"mixing": s} for s in ("phasor", "strongest")],
        "roughness": [{"roughness_mm": v} for v in ((0.25, 0.5) if quick else (0.1, 0.25, 0.5))],
        "incidence": [{"incidence_deg": v} for v in ((25, 45) if quick else (15, 30, 45))],
        "range": [{"range_m": v} for v in (0.5, 1.5, 2.0)],
        "step": [{"step_mrad": v} for v in ((1.0, 7.0) if quick else (0.5, 1.0, 3.5, 7.0))],
    }


def _factorial(quick: bool) -> Iterator[dict[str, Any]]:
    if quick:
        sections = ["rect", "v", "semi-elliptical"]
        intensities = ["linear", "logarithmic"]
        mixings = ["mean", "strongest"]
    else:
        sections = ["rect", "v", "semi-elliptical", "trapezoid", "asymmetric", "jagged"]
        intensities = ["linear", "saturating", "logarithmic", "logarithmic,range_exponent=2"]
        mixings = ["mean", "phasor", "strongest"]
    for s in sections:
        for i in intensities:
            for m in mixings:
                yield {"section": s, "intensity": i, "mixing": m}


# Levels that are each base case's own: a factorial cell with them is a one-factor cell.
SIM_BASE_LEVELS = {"section": "rect", "intensity": "linear", "mixing": "mean"}
TLSGEN_BASE_LEVELS = {"mixing": "peak", "interior_reflectance": 0.6}


def _key(params: dict[str, Any], base: dict[str, Any]) -> str:
    return _name({k: v for k, v in sorted(params.items()) if base.get(k) != v})


def _name(params: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items()) or "base"


def sim_cell(group: str, params: dict[str, Any], seeds: list[int]) -> Cell:
    """One condition of our simulator on every seed."""
    variation = Variation.parse(**params)
    scene = variation.apply(bench_scene())
    step_mrad = variation.step_mrad or BASE_STEP_MRAD
    started = time.perf_counter()
    breaks, extracted = [], 0
    for seed in seeds:
        scan, truth = simulate_scan(
            scene,
            scene.epoch,
            step_rad=step_mrad * 1e-3,
            seed=seed,
            beam=HDS7000.beam,
            options=variation.scan_options(),
        )
        doc = analyze(scan).to_json(source=group)
        extracted += len(doc["breaks"])
        breaks += score_scan(doc, truth.to_json(), seed)
    range_m = scene.panel.distance_m
    return judge(
        Cell(
            group=group,
            name=_name(params),
            step_mrad=step_mrad,
            range_m=range_m,
            footprint_mm=float(HDS7000.beam.diameter_at(range_m)) * 1e3,
            breaks=tuple(breaks),
            extracted=extracted,
            seconds=time.perf_counter() - started,
        )
    )


def sim_series(params: dict[str, Any], seed: int) -> SeriesCell:
    variation = Variation.parse(**params, step_mrad=BASE_STEP_MRAD)
    series = Series(SERIES_SCANS, SERIES_GROWTH_MM_PER_DAY, SERIES_JITTER_MRAD)
    scans = simulate_series(
        bench_scene(), series, variation=variation, seed=seed, beam=HDS7000.beam
    )
    with_truth = ((scan, [g.centerline_m for g in truth.grooves]) for scan, truth in scans)
    name = f"{_name(params)}, {SERIES_SCANS} days, seed {seed}"
    return run_series("series", name, with_truth, SERIES_GROWTH_MM_PER_DAY)


def run_sim(
    args: argparse.Namespace, emit: Callable[[str], None]
) -> tuple[list[Cell], list[SeriesCell]]:
    done: dict[str, Cell] = {}
    cells: list[Cell] = []

    def cell(group: str, params: dict[str, Any]) -> None:
        key = _key(params, SIM_BASE_LEVELS)
        if key not in done:
            done[key] = sim_cell(group, params, args.seeds)
            emit(matrix_text([done[key]]).splitlines()[-1])
        cells.append(dataclasses.replace(done[key], group=group))

    emit(matrix_text([]))
    cell("base", {})
    for factor, levels in _levels(args.quick).items():
        for params in levels:
            cell(f"one factor: {factor}", params)
    for params in _factorial(args.quick):
        cell("factorial", params)
    series_params = [{}, {"section": "v"}] if args.quick else [
        {}, {"section": "v"}, {"section": "semi-elliptical"}, {"section": "asymmetric"},
        {"intensity": "logarithmic", "mixing": "strongest"},
    ]  # fmt: skip
    emit("")
    emit(SERIES_HEADER)
    series = []
    for params in series_params:
        series.append(sim_series(params, args.seeds[0]))
        emit(series_row(series[-1]))
    return cells, series


# --- tlsgen ------------------------------------------------------------------------------


def tlsgen_cell(module: Any, group: str, params: dict[str, Any], seeds: list[int]) -> Cell:
    started = time.perf_counter()
    breaks, extracted = [], 0
    step = float(params.get("step_mrad", BASE_STEP_MRAD))
    footprint = range_m = math.nan
    for seed in seeds:
        scan, raw = tlsgen_scan(module, seed=seed, **params)
        doc = analyze(scan).to_json(source=group)
        extracted += len(doc["breaks"])
        breaks += score_scan(doc, truth_for_score(raw), seed)
        footprint, range_m = footprint_mm(raw), float(raw["panel"]["range_m"])
    return judge(
        Cell(group, _name(params), step, range_m, footprint, tuple(breaks), extracted,
             time.perf_counter() - started)
    )  # fmt: skip


def tlsgen_series(module: Any, params: dict[str, Any], seed: int) -> SeriesCell:
    rates: list[float] = []

    def scans() -> Iterator[tuple[Any, list[np.ndarray]]]:
        for day in range(SERIES_SCANS):
            scan, raw = tlsgen_scan(
                module, seed=seed, day=float(day),
                growth_mm_per_day=TLSGEN_GROWTH_MM_PER_DAY,
                jitter_pose_mrad=TLSGEN_JITTER_MRAD, **params,
            )  # fmt: skip
            truth = truth_for_score(raw)
            if not rates:
                rates.extend(g["growth_mm_per_day"] for g in truth["grooves"])
            yield scan, [g["centerline_m"] for g in truth["grooves"]]

    # The true rates come with the first scan's truth: take it before the pipeline runs.
    feed = scans()
    first = next(feed)

    def chained() -> Iterator[tuple[Any, list[np.ndarray]]]:
        yield first
        yield from feed

    name = f"{_name(params)}, {SERIES_SCANS} days, seed {seed}, growth "
    name += f"{TLSGEN_GROWTH_MM_PER_DAY} x f_k mm/day"
    return run_series("series", name, chained(), rates)


def run_tlsgen(
    args: argparse.Namespace, emit: Callable[[str], None]
) -> tuple[list[Cell], list[SeriesCell]]:
    module = load_tlsgen(args.tlsgen)
    done: dict[str, Cell] = {}
    cells: list[Cell] = []

    def cell(group: str, params: dict[str, Any]) -> None:
        key = _key(params, TLSGEN_BASE_LEVELS)
        if key not in done:
            done[key] = tlsgen_cell(module, group, params, args.seeds)
            emit(matrix_text([done[key]]).splitlines()[-1])
        cells.append(dataclasses.replace(done[key], group=group))

    emit(matrix_text([]))
    cell("base", {})
    factors: dict[str, list[dict[str, Any]]] = {
        "step": [{"step_mrad": 1.0}, {"step_mrad": 7.0}],
        "mixing": [{"mixing": "mean"}],
        "interior": [{"interior_reflectance": v} for v in (1.0, 0.4)],
        "section": [{"section": s} for s in ((1, 1, 0), (2, 2, 0), (6, 3, 0), (3, 1.5, 0.3))],
    }
    if args.quick:
        factors["section"] = factors["section"][:2]
    for factor, levels in factors.items():
        for params in levels:
            cell(f"one factor: {factor}", params)
    if not args.quick:
        for m in ("peak", "mean"):
            for r in (1.0, 0.6, 0.4):
                for s in (None, (1, 1, 0), (2, 2, 0)):
                    params = {"mixing": m, "interior_reflectance": r}
                    if s is not None:
                        params["section"] = s
                    cell("factorial", params)
    emit("")
    emit(SERIES_HEADER)
    series = [tlsgen_series(module, {}, args.seeds[0])]
    emit(series_row(series[-1]))
    if not args.quick:
        series.append(tlsgen_series(module, {"section": (1, 1, 0)}, args.seeds[0]))
        emit(series_row(series[-1]))
    return cells, series


# --- command line ------------------------------------------------------------------------


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated integers, got {text!r}"
        ) from None
    if not seeds or any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"seeds must be integers >= 0, got {text!r}")
    return seeds


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--quick", action="store_true", help="a few minutes on 2 cores")
    mode.add_argument("--full", action="store_true", help="every level, the full factorial")
    parser.add_argument("--generator", choices=("sim", "tlsgen"), default="sim")
    parser.add_argument("--tlsgen", metavar="PATH", help="tlsgen.py (with --generator tlsgen)")
    parser.add_argument("--seeds", type=_seeds, help="comma-separated (default sim 0, tlsgen 3)")
    parser.add_argument("--markdown", metavar="FILE", help="also append the tables to FILE")
    args = parser.parse_args(argv)
    if args.generator == "tlsgen" and not args.tlsgen:
        parser.error(
            "--generator tlsgen needs --tlsgen PATH (the generator is not in this repository)"
        )
    if args.tlsgen and args.generator != "tlsgen":
        parser.error("--tlsgen PATH goes with --generator tlsgen")
    if args.tlsgen and not Path(args.tlsgen).is_file():
        parser.error(f"--tlsgen {args.tlsgen}: no such file")
    if args.seeds is None:
        args.seeds = [3] if args.generator == "tlsgen" else [0]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    lines: list[str] = []

    def emit(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    started = time.perf_counter()
    try:
        cells, series = (run_tlsgen if args.generator == "tlsgen" else run_sim)(args, emit)
    except CrackwatchError as exc:
        print(f"bench_robust: error: {exc}", file=sys.stderr)
        return 2
    emit("")
    emit(worst_text(cells))
    every = [b for c in {c.name: c for c in cells}.values() for b in c.breaks]
    inside = sum(b.covered for b in every)
    emit(
        f"coverage over every scored break of the matrix: {inside}/{len(every)} within 2 sigma "
        f"({100 * inside / max(len(every), 1):.0f} %, target >= 90 %)"
    )
    worst_series = max(series, key=series_worst) if series else None
    if worst_series is not None:
        emit(
            f"worst series: {worst_series.name}: worst/target "
            f"{series_worst(worst_series):.2f} ("
            + ", ".join(f"{k} {v:.2f}" for k, v in worst_series.ratios().items())
            + ")"
        )
    judged = [worst_ratio(c) for c in cells if c.targeted] + [series_worst(s) for s in series]
    overall = max((v for v in judged if not math.isnan(v)), default=math.nan)
    seconds = time.perf_counter() - started
    emit(f"worst over the matrix (cells and series): {overall:.2f} x its target; {seconds:.0f} s")
    if args.markdown:
        with open(args.markdown, "a", encoding="utf-8") as out:
            out.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
