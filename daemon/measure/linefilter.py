"""Faint breaks along a line of the scan's grid: a robust line filter over the beams.

A break narrower than the point spacing that runs along a row, a column or a
diagonal of the grid is seen by the same beams at nearly the same offset all
along it: each returns a fraction of the break's depth, below the per-beam
detection threshold (`segment.detection_threshold_m`), but every one of them
does. Where it runs between two columns, no beam of the stretch passes that
threshold and the break falls apart into pieces or is lost. The median depth of
a window of consecutive beams along one grid direction sees it: noise averages
out along the window, and the median ignores the one or two deep beams of a
break the window crosses (a mean would light up every window across a deep
break).

The filter's own spread is measured, not modelled: the windows' medians over the
whole panel are mostly face, and their robust standard deviation (1.4826 times
the median absolute deviation) holds the noise, the roughness's correlation
between neighbouring beams and the reference surface's residual alike. A window
is a line when its median exceeds the one-sided Gaussian quantile of a false
alarm in `FALSE_WINDOWS` windows of all those tested (every beam, direction and
length) times that spread. Its centre beam, and every beam with passing centres on
both sides of it within a quarter of the window, are hits when deeper than that
threshold themselves: hits seed break regions as beams past the per-beam threshold
do. Never a beam past the outermost passing centre: a window that runs past a
break's end by less than half its length still passes, and its beams beyond the
end are noise.

Only where the grid is coarser than the footprint (`needed`): at a finer step a
break as wide as the footprint has a beam inside it on every row and the
per-beam threshold sees it.

This module only flags beams; grouping them into breaks is `segment.py`'s job.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.special import ndtri

from crackwatch.drivers.arrays import BoolArray, FloatArray

# Grid directions (row step, column step): the rows, the columns, both diagonals.
DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))
# Window lengths in beams: a short one for a break's last stretch, longer ones for
# a fainter break that runs on straight.
WINDOW_BEAMS = (5, 9, 17)
# Expected number of windows of pure face the filter takes for a line, per scan.
FALSE_WINDOWS = 0.01
# Standard deviation over the median absolute deviation of a Gaussian.
MAD_TO_SIGMA = 1.4826


def needed(spacing_m: float, footprint_sigma_m: float) -> bool:
    """Whether the grid is coarse enough that a break can lie between its beams: the
    spacing wider than the footprint's 1/e^2 diameter (four sigmas)."""
    return spacing_m > 4.0 * footprint_sigma_m


def window_medians(grid_depth: FloatArray, step: tuple[int, int], beams: int) -> FloatArray:
    """(rows, cols) median depth of the `beams` beams centred on each beam along grid
    direction `step`; NaN where any of them is missing (NaN in `grid_depth`)."""
    rows, cols = grid_depth.shape
    half = beams // 2
    dr, dc = step
    pad = half * max(abs(dr), abs(dc))
    padded = np.pad(grid_depth, pad, constant_values=np.nan)
    stack = np.stack(
        [
            padded[pad + t * dr : pad + t * dr + rows, pad + t * dc : pad + t * dc + cols]
            for t in range(-half, half + 1)
        ]
    )
    return np.median(stack, axis=0)


def line_hits(
    grid_index: npt.NDArray[np.intp], depth_m: FloatArray, on_panel: BoolArray
) -> BoolArray:
    """(n,) True for the beams that a window of the line filter takes for a break.

    `grid_index` (rows, cols) gives each grid cell's index into `depth_m` (n,), -1
    where the beam returned nothing; only beams `on_panel` enter a window.
    """
    n = len(depth_m)
    hits = np.zeros(n, dtype=bool)
    cell = grid_index >= 0
    grid = np.full(grid_index.shape, np.nan)
    usable = np.zeros(grid_index.shape, dtype=bool)
    usable[cell] = on_panel[grid_index[cell]]
    grid[usable] = depth_m[grid_index[usable]]
    medians = [
        (step, beams, window_medians(grid, step, beams))
        for beams in WINDOW_BEAMS
        for step in DIRECTIONS
    ]
    tested = sum(int(np.isfinite(m).sum()) for _, _, m in medians)
    if tested == 0:
        return hits
    k = float(-ndtri(FALSE_WINDOWS / tested))
    for step, beams, m in medians:
        finite = m[np.isfinite(m)]
        spread = MAD_TO_SIGMA * float(np.median(np.abs(finite - np.median(finite))))
        threshold = k * spread
        passing = np.isfinite(m) & (m > threshold)
        between = _on_both_sides(passing, step, beams // 4)
        index = grid_index[(passing | between) & cell]
        hits[index[depth_m[index] > threshold]] = True
    return hits


def _on_both_sides(passing: BoolArray, step: tuple[int, int], reach: int) -> BoolArray:
    """(rows, cols) True where a `passing` cell lies within `reach` cells along `step`
    on either side."""
    rows, cols = passing.shape
    pad = reach * max(abs(step[0]), abs(step[1]))
    padded = np.pad(passing, pad)

    def shifted(t: int) -> BoolArray:
        r, c = pad + t * step[0], pad + t * step[1]
        return padded[r : r + rows, c : c + cols]

    ahead = np.zeros_like(passing)
    behind = np.zeros_like(passing)
    for t in range(1, reach + 1):
        ahead |= shifted(t)
        behind |= shifted(-t)
    return ahead & behind
