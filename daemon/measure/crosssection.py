"""A break's collapsed cross-section: mean depth against offset across it, binned.

Every beam near a break has an offset across its centreline and a depth below
the reference surface; the measurement collapses a whole break onto one
section (offsets and depths scaled by the local width and depth). Binned on a
grid fixed by the footprint (a quarter of its sigma, out to the reach), that
section is what two scans of the same break are compared on (`change.py`):
the same section, shifted or stretched, whatever its shape.

The section also comes in `PARTS` pieces, each from the beams of one stretch
of the break (equal numbers of beams, in order along it): how far the pieces'
changes scatter tells how much of a change is noise that varies along the
break (a centreline that wavers, the grid's phase), which the bins' own scatter
does not see. The pieces are for the comparison made when the scan is
recorded; the store keeps only the whole section.

This module only bins; it neither fits nor compares sections.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray, IntArray

# Bins per footprint sigma: fine enough that the blurred wall (about four
# sigmas wide) spans a dozen bins, coarse enough that each bin holds many beams.
BINS_PER_SIGMA = 4
# Stretches the section is also binned in: enough to see the scatter between them,
# few enough that each holds tens of beams per bin's worth of wall.
PARTS = 6


@dataclass(frozen=True, eq=False)
class CrossSection:
    """The binned section of one break in one scan; bins with no beam left out.

    Attributes:
        offset_m: (n,) the mean offset across the centreline of each bin's beams,
            increasing; metres, positive to the left of the centreline's direction.
        depth_m: (n,) the mean depth of the bin's beams below the reference surface.
        count: (n,) beams in each bin (>= 1).
        sigma_m: the footprint's sigma the bins were sized by (0: not known).
        parts: the same section from each of `PARTS` stretches along the break (none
            where the beams' places along it were not given, or once stored).
    """

    offset_m: FloatArray
    depth_m: FloatArray
    count: IntArray
    sigma_m: float = 0.0
    parts: tuple[CrossSection, ...] = ()

    def __len__(self) -> int:
        return len(self.offset_m)


def collapse(
    offset_m: FloatArray,
    depth_m: FloatArray,
    sigma_m: float,
    reach_m: float,
    along_m: FloatArray | None = None,
) -> CrossSection:
    """Bin beams at `offset_m` (n,) with `depth_m` (n,) by a quarter of `sigma_m`
    (the footprint's sigma) within +-`reach_m` of the centreline; with the beams'
    places `along_m` (n,) along the break, its parts too."""
    whole = _binned(offset_m, depth_m, sigma_m, reach_m)
    if along_m is None or len(offset_m) < PARTS * BINS_PER_SIGMA:
        return whole
    pieces = np.array_split(np.argsort(np.asarray(along_m), kind="stable"), PARTS)
    parts = tuple(_binned(offset_m[i], depth_m[i], sigma_m, reach_m) for i in pieces)
    return dataclasses.replace(whole, parts=parts)


def _binned(
    offset_m: FloatArray, depth_m: FloatArray, sigma_m: float, reach_m: float
) -> CrossSection:
    bin_m = sigma_m / BINS_PER_SIGMA
    offset_m = np.asarray(offset_m, dtype=np.float64)
    depth_m = np.asarray(depth_m, dtype=np.float64)
    keep = (np.abs(offset_m) <= reach_m) & np.isfinite(offset_m) & np.isfinite(depth_m)
    if not (bin_m > 0 and keep.any()):
        empty = np.zeros(0)
        return CrossSection(empty, empty, np.zeros(0, dtype=np.intp), float(sigma_m))
    index = np.rint(offset_m[keep] / bin_m).astype(np.intp)
    index -= index.min()
    count = np.bincount(index)
    occupied = np.flatnonzero(count)
    n = count[occupied]
    return CrossSection(
        np.bincount(index, offset_m[keep])[occupied] / n,
        np.bincount(index, depth_m[keep])[occupied] / n,
        n.astype(np.intp),
        float(sigma_m),
    )
