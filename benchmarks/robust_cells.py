"""Cells of the robustness benchmark: one scan condition, its errors, and each over its target.

A cell is a condition (a `crackwatch.sim.variations.Variation` on our simulator, or a
set of tlsgen options) scanned on a few seeds; every true break of every scan is scored
with the buffer method (`benchmarks/scoring.py`, 5 mm): width error = median of the
extracted break's width profile minus the true median width over the stretch it covers.
`judge` divides the cell's errors by the targets that apply to its step and range:

- step <= 2 mrad and range <= 1.5 m: the worst |width error| of any break / 0.25 mm;
  the worst |depth error| of breaks at least as wide as the footprint / 0.5 mm;
- step > 2 mrad: mean |width error| / (0.25 x point spacing), spacing = step x range;
- every cell: the share of breaks whose true width lies outside +/- 2 sigma / 0.10
  (the target is >= 90 % inside);
- a true break that no extracted break covers fails the cell (ratio inf, "miss").

Cells outside every width target (step <= 2 mrad beyond 1.5 m) keep their coverage ratio
and show their errors, marked: they do not set the worst cell. Ratios <= 1 meet the target.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from scoring import score

WIDTH_TARGET_MM = 0.25
DEPTH_TARGET_MM = 0.5
SPACING_SHARE = 0.25
COVERAGE_TARGET = 0.90
FINE_STEP_MRAD = 2.0
NEAR_RANGE_M = 1.5


@dataclass(frozen=True)
class BreakResult:
    """One true break in one scan, as the scorer saw it."""

    seed: int
    truth_index: int
    true_width_mm: float
    width_error_mm: float | None
    depth_error_mm: float | None
    sigma_mm: float | None
    shape: str | None

    @property
    def found(self) -> bool:
        return self.width_error_mm is not None

    @property
    def covered(self) -> bool:
        """The true width within +/- 2 sigma of the measured one."""
        if self.width_error_mm is None or self.sigma_mm is None:
            return False
        return abs(self.width_error_mm) <= 2.0 * self.sigma_mm


@dataclass(frozen=True)
class Cell:
    """A condition's results: its name, step and range, the footprint there, its breaks."""

    group: str
    name: str
    step_mrad: float
    range_m: float
    footprint_mm: float
    breaks: tuple[BreakResult, ...]
    extracted: int
    seconds: float
    ratios: dict[str, float] = field(default_factory=dict)
    targeted: bool = True


def score_scan(result: dict[str, Any], truth: dict[str, Any], seed: int) -> list[BreakResult]:
    """Every true break of one scan, scored."""
    s = score(result, truth)
    return [
        BreakResult(
            seed=seed,
            truth_index=b.truth_index,
            true_width_mm=b.true_width_mm,
            width_error_mm=b.width_error_mm,
            depth_error_mm=b.depth_error_mm,
            sigma_mm=b.width_sigma_mm,
            shape=b.shape,
        )
        for b in s.breaks
    ]


def judge(cell: Cell, depth_width_mm: Callable[[BreakResult], float] | None = None) -> Cell:
    """The cell with its ratios (error / target) filled in; `depth_width_mm` gives the
    width a break is compared with the footprint by (default: its true median width)."""
    ratios: dict[str, float] = {}
    found = [b for b in cell.breaks if b.found]
    missing = len(cell.breaks) - len(found)
    widths = np.array([abs(b.width_error_mm) for b in found if b.width_error_mm is not None])
    fine = cell.step_mrad <= FINE_STEP_MRAD
    targeted = not fine or cell.range_m <= NEAR_RANGE_M
    if missing:
        ratios["width"] = math.inf
    elif fine:
        ratios["width"] = float(widths.max()) / WIDTH_TARGET_MM if widths.size else math.nan
    else:
        spacing_mm = cell.step_mrad * cell.range_m
        ratios["width"] = float(widths.mean()) / (SPACING_SHARE * spacing_mm)
    if fine:
        width_of = depth_width_mm or (lambda b: b.true_width_mm)
        deep = [
            abs(b.depth_error_mm)
            for b in found
            if b.depth_error_mm is not None and width_of(b) >= cell.footprint_mm
        ]
        ratios["depth"] = max(deep) / DEPTH_TARGET_MM if deep else math.nan
    outside = sum(not b.covered for b in cell.breaks)
    share_out = outside / len(cell.breaks) if cell.breaks else math.nan
    ratios["coverage"] = share_out / (1.0 - COVERAGE_TARGET)
    return Cell(**{**cell.__dict__, "ratios": ratios, "targeted": targeted})


def worst_ratio(cell: Cell) -> float:
    """The cell's largest ratio (NaN ratios, i.e. no break to judge, are skipped)."""
    values = [v for v in cell.ratios.values() if not math.isnan(v)]
    return max(values) if values else math.nan


def worst_cell(cells: Iterable[Cell]) -> Cell | None:
    """The targeted cell with the largest ratio."""
    judged = [c for c in cells if c.targeted and not math.isnan(worst_ratio(c))]
    return max(judged, key=worst_ratio) if judged else None


def _ratio_text(value: float | None) -> str:
    if value is None or math.isnan(value):
        return "-"
    if math.isinf(value):
        return "miss"
    return f"{value:.2f}"


def cell_row(cell: Cell) -> str:
    found = [b for b in cell.breaks if b.found]
    w = [abs(b.width_error_mm) for b in found if b.width_error_mm is not None]
    d = [abs(b.depth_error_mm) for b in found if b.depth_error_mm is not None]
    sig = [b.sigma_mm for b in found if b.sigma_mm is not None]
    cov = sum(b.covered for b in cell.breaks)
    shapes = ",".join(sorted({b.shape for b in found if b.shape}))
    mark = "" if cell.targeted else " (no width target)"
    return (
        f"| {cell.group} | {cell.name}{mark} | {len(found)}/{len(cell.breaks)} "
        f"| {cell.extracted} | {max(w, default=math.nan):.2f} "
        f"| {np.mean(w) if w else math.nan:.2f} "
        f"| {max(d, default=math.nan):.2f} | {cov}/{len(cell.breaks)} "
        f"| {np.median(sig) if sig else math.nan:.2f} "
        f"| {_ratio_text(cell.ratios.get('width'))} | {_ratio_text(cell.ratios.get('depth'))} "
        f"| {_ratio_text(cell.ratios.get('coverage'))} | **{_ratio_text(worst_ratio(cell))}** "
        f"| {shapes} | {cell.seconds:.0f} |"
    )


MATRIX_HEADER = (
    "| group | cell | found | pieces | worst abs dw mm | mean abs dw mm | worst abs dd mm "
    "| in 2 sigma | median sigma mm | width/target | depth/target | coverage/target "
    "| worst/target | shapes read | s |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def matrix_text(cells: Sequence[Cell]) -> str:
    return "\n".join([MATRIX_HEADER, *(cell_row(c) for c in cells)])


def worst_text(cells: Sequence[Cell]) -> str:
    worst = worst_cell(cells)
    if worst is None:
        return "worst cell: none judged"
    parts = ", ".join(f"{k} {_ratio_text(v)}" for k, v in worst.ratios.items())
    errors = [
        f"B{b.truth_index}/seed {b.seed}: "
        + ("miss" if b.width_error_mm is None else f"{b.width_error_mm:+.2f} mm")
        for b in worst.breaks
    ]
    return (
        f"worst cell: {worst.group} / {worst.name}: worst/target "
        f"{_ratio_text(worst_ratio(worst))} ({parts}); width errors {'; '.join(errors)}"
    )
