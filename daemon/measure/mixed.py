"""Mixed pixels: beams whose footprint fell on two surfaces and returned a blend.

A beam straddling an edge (face and floor of a break, panel and wall behind it)
returns a range between the two surfaces, where there is no surface. In the
organized grid it shows as a point whose depth lies between its neighbours' on
either side, clear of both: neighbours (along a row, a column or a diagonal)
that differ by more than twice the margin, and the point more than the margin
from each. The margin is the detection depth (the noise quantile that one
point in n exceeds by chance), so noise alone never flags a point. A beam on a
wall steeper than the grid resolves is flagged too: its depth is no surface's
either, for the footprint spans the wall.

Flagged beams are kept out of the depth estimates (the floor of a break), and
out of the reference surface by construction (they lie beyond its inlier band).
They are not thrown away: the widths are integrals over every beam's footprint,
to which a mixed pixel contributes exactly the part of it that fell inside the
break (`profile.py`), which locates an edge below the point spacing.

Works on the organized grid only; this module flags, it does not measure.
"""

from __future__ import annotations

import numpy as np

from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.scan import Scan

# Opposite neighbours: along rows, along columns and both diagonals.
_DIRECTIONS = ((0, 1), (1, 0), (1, 1), (1, -1))


def _shifted(grid: FloatArray, dr: int, dc: int) -> FloatArray:
    """grid[r + dr, c + dc] at each (r, c), NaN outside."""
    rows, cols = grid.shape
    out = np.full_like(grid, np.nan)
    r0, r1 = max(0, -dr), min(rows, rows - dr)
    c0, c1 = max(0, -dc), min(cols, cols - dc)
    out[r0:r1, c0:c1] = grid[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
    return out


def mixed_pixels(scan: Scan, depth_m: FloatArray, margin_m: float) -> BoolArray:
    """(n,) True for the valid points of `scan` (in `scan.points` order) whose depth
    `depth_m` lies between their opposite grid neighbours', more than `margin_m`
    from each, where those differ by more than twice `margin_m`."""
    grid = np.full(scan.valid.shape, np.nan)
    grid[scan.valid] = depth_m
    flagged = np.zeros(scan.valid.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        for dr, dc in _DIRECTIONS:
            a, b = _shifted(grid, -dr, -dc), _shifted(grid, dr, dc)
            lo, hi = np.fmin(a, b), np.fmax(a, b)
            flagged |= (hi - lo > 2 * margin_m) & (grid > lo + margin_m) & (grid < hi - margin_m)
    return flagged[scan.valid]
