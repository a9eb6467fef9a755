"""Where each beam meets the reference plane, and how much of the plane it stands for.

The organized grid of a scan tells which beams are neighbours; the area one beam
represents on the reference plane is the cross product of the steps to its
neighbours along rows and columns, measured at the beams' mouths. Summing those
areas over a break gives its area without assuming the grid is square, the
range constant or the incidence normal.

Works on the grid only: an unorganized cloud (one row) gets no areas here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError
from crackwatch.drivers.scan import Scan


@dataclass(frozen=True, eq=False)
class Mouths:
    """Per valid point of a scan (in `scan.points` order).

    Attributes:
        xyz: (n, 3) metres, the beam's crossing of the reference plane.
        uv: (n, 2) metres, the same in the surface's own 2D coordinates (unrolled on a
            cylinder).
        area_m2: (n,) plane area each beam stands for.
        spacing_m: typical distance between neighbouring beams on the plane
            (square root of the median area).
    """

    xyz: FloatArray
    uv: FloatArray
    area_m2: FloatArray
    spacing_m: float


def beam_mouths(scan: Scan, plane: ReferencePlane) -> Mouths:
    """The mouths and areas of every valid beam of `scan` on `plane`."""
    rows, cols = scan.shape
    if rows < 2 or cols < 2:
        raise GeometryError(f"an organized scan of at least 2x2 beams is needed, got {rows}x{cols}")
    grid = np.full((rows, cols, 2), np.nan)
    mouth_xyz = plane.mouth(scan.points, scan.scanner_position)
    uv = plane.uv(mouth_xyz)
    grid[scan.valid] = uv
    d_row = np.gradient(grid, axis=0)
    d_col = np.gradient(grid, axis=1)
    area = np.abs(d_row[..., 0] * d_col[..., 1] - d_row[..., 1] * d_col[..., 0])[scan.valid]
    finite = np.isfinite(area) & (area > 0)
    if not finite.any():
        # np.gradient takes central differences: a beam's area needs its neighbours on
        # both sides in its column and in its row (the one inside at the grid's edge).
        raise GeometryError(
            "no valid beam has valid neighbours on both sides in its column and in its row "
            "(one side at the grid's edge), with mouths apart: beam areas unknown"
        )
    typical = float(np.median(area[finite]))
    # A beam beside a missing return has no neighbour on that side; it stands
    # for a typical cell, which is what its valid neighbours stand for too.
    area = np.where(finite, area, typical)
    return Mouths(
        xyz=mouth_xyz,
        uv=uv,
        area_m2=area,
        spacing_m=float(np.sqrt(typical)),
    )


def grid_edges(scan: Scan) -> npt.NDArray[np.intp]:
    """(m, 2) indices into `scan.points` of grid neighbours (8-neighbourhood), both valid."""
    rows, cols = scan.shape
    index = np.full((rows, cols), -1, dtype=np.intp)
    index[scan.valid] = np.arange(int(scan.valid.sum()))
    pairs = [
        (index[:-1, :], index[1:, :]),
        (index[:, :-1], index[:, 1:]),
        (index[:-1, :-1], index[1:, 1:]),
        (index[:-1, 1:], index[1:, :-1]),
    ]
    a = np.concatenate([p[0].ravel() for p in pairs])
    b = np.concatenate([p[1].ravel() for p in pairs])
    keep = (a >= 0) & (b >= 0)
    return np.column_stack([a[keep], b[keep]])
