"""Sums and quantiles of beams' values over windows along a break, per station.

A break's beams are placed along its centreline (sorted); each station averages
over a window [lo, hi) of it. These are the windowed reductions `profile.py`
measures a break with: sums by cumulative sums, quantiles over a padded table,
and the local depth and width scales that collapse a break onto one section.
Nothing here knows about sections or widths beyond those scales.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import FloatArray


def window_sums(
    sorted_u: FloatArray, values: FloatArray, lo: FloatArray, hi: FloatArray
) -> FloatArray:
    """Sums of `values` (k, m) of points with sorted_u in [lo, hi), per station."""
    cumulative = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    i_lo = np.searchsorted(sorted_u, lo, side="left")
    i_hi = np.searchsorted(sorted_u, hi, side="left")
    return cumulative[i_hi] - cumulative[i_lo]


def local_scales(
    members: tuple[FloatArray, FloatArray],
    lo: FloatArray,
    hi: FloatArray,
    areas: tuple[FloatArray, npt.NDArray[np.bool_]],
    deep_quantile: float,
) -> tuple[FloatArray, FloatArray]:
    """Per station, the break's local depth and width over their medians (ones where
    unknown): how `measure_path` collapses a break onto one section.

    `members` are the break's beams' places along it (sorted) and depths; `areas`
    each station's depth `integral` across and whether it has a member (`seen`).
    The depth is the `deep_quantile` of the depths of the window's deep beams; the
    width is the window's area (`integral` of depth across, which no blur changes)
    over that depth. Not the count of deep beams: that is a share of a
    V's width that shrinks as it gets shallower, and on a section narrower than the
    footprint it is the blur's spread.
    """
    sorted_u, depth_m = members
    integral, seen = areas
    depth_scale = np.ones(len(lo))
    deep = window_quantile(sorted_u, depth_m, lo, hi, deep_quantile)
    known = np.isfinite(deep)
    if known.any():
        deep = np.interp(0.5 * (lo + hi), 0.5 * (lo + hi)[known], deep[known])
        depth_scale = np.clip(deep / np.median(deep), 0.5, 2.0)
    width = np.clip(integral / (hi - lo), 0.0, None) / depth_scale
    middle = float(np.median(width[seen]))
    if not middle > 0:
        return depth_scale, np.ones(len(lo))
    return depth_scale, np.clip(width / middle, 0.25, 4.0)


def window_quantile(
    sorted_u: FloatArray, values: FloatArray, lo: FloatArray, hi: FloatArray, q: float
) -> FloatArray:
    """The q-quantile of `values` of points with sorted_u in [lo, hi), per station
    (NaN where none)."""
    i_lo = np.searchsorted(sorted_u, lo, side="left")
    i_hi = np.searchsorted(sorted_u, hi, side="left")
    size = i_hi - i_lo
    out = np.full(len(lo), np.nan)
    if not len(values) or size.max() == 0:
        return out
    index = i_lo[:, None] + np.arange(size.max())[None, :]
    inside = index < i_hi[:, None]
    table = np.where(inside, values[np.minimum(index, len(values) - 1)], np.nan)
    some = size > 0
    out[some] = np.nanquantile(table[some], q, axis=1)
    return out
