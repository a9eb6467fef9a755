"""Breaks that meet: each measured break completed to its junction nodes, on its own beams.

Where a branch leaves its parent, or one break crosses another, the beams near
the node belong to both mouths at once: no width there is either break's own.
Each break is measured along the stretch of its path outside the other's reach
(`centerline.kept_spans`); here it is given back the rest of its path, up to
the node, and every station whose band of beams reaches into another break's
mouth takes its width from the break's own stations on either side of it
(linear along the centreline, constant past its last own station). A path
never borrows the other's floor or width: the beams it integrates are those
nearer to it than to any other path (`analysis.measure_breaks`), and the
stations those cannot tell apart are bridged by its own.

Geometry only; loops over breaks (a handful), never over points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import theilslopes

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.centerline import densify_uv
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.drivers.arrays import BoolArray, FloatArray


@dataclass(frozen=True, eq=False)
class Junctions:
    """The paths of one scan's breaks, as traced and as measured.

    Attributes:
        full_uv: per break, its whole path (k, 2) on the plane, node to node or tip.
        spans: per break, the (first, last) samples of `full_uv` it was measured along.
        band_m: how far across a break the beams measured for it lie beyond its half
            width (the footprint's three sigmas and a spacing), metres.
        spacing_m: the point spacing, metres.
    """

    full_uv: list[FloatArray]
    spans: list[tuple[int, int]]
    band_m: float
    spacing_m: float


def completed(
    breaks: list[MeasuredBreak | None], junctions: Junctions, plane: ReferencePlane
) -> list[MeasuredBreak | None]:
    """Each break extended to its nodes, its widths inside other mouths its own."""
    lines = [None if b is None else plane.uv(b.centerline_m) for b in breaks]
    half = [0.0 if b is None else b.width_median_m / 2 for b in breaks]
    out: list[MeasuredBreak | None] = []
    for k, b in enumerate(breaks):
        line = lines[k]
        if b is None or line is None:
            out.append(None)
            continue
        line, widths = _extended(line, b.width_profile_m, junctions.full_uv[k], junctions.spans[k])
        inside = np.zeros(len(line), dtype=bool)
        for j, other in enumerate(lines):
            if j == k or other is None:
                continue
            reach = half[j] + half[k] + junctions.band_m
            near = distance_to_line(junctions.full_uv[j], line, junctions.spacing_m / 4)
            inside |= near <= reach
        widths = bridged_widths(line, widths, inside)
        centreline = plane.point_at(line)
        length = float(np.linalg.norm(np.diff(centreline, axis=0), axis=1).sum())
        out.append(
            dataclasses.replace(b, centerline_m=centreline, width_profile_m=widths, length_m=length)
        )
    return out


def distance_to_line(line: FloatArray, points: FloatArray, step_m: float) -> FloatArray:
    """(n,) distance of 2D points to a (k, 2) polyline, to within step_m / 2."""
    return cKDTree(densify_uv(line, step_m)[0]).query(points)[0]


def _extended(
    line: FloatArray, widths: FloatArray, full: FloatArray, span: tuple[int, int]
) -> tuple[FloatArray, FloatArray]:
    """The measured line (k, 2) with the samples of its whole path `full` beyond the
    stretch `span` it was measured along, at the ends that span cut; the new samples'
    widths are NaN (`bridged_widths` fills them)."""
    head = full[: span[0]] if span[0] > 0 else full[:0]
    tail = full[span[1] + 1 :] if span[1] < len(full) - 1 else full[:0]
    # Only the samples beyond the measured line's ends (it may reach past its
    # span), resampled to stations as far apart as the line's own.
    step = float(np.median(np.linalg.norm(np.diff(line, axis=0), axis=1)))
    if len(head):
        head = _stations(np.vstack([head[_beyond(head, line[0], line[1])], line[:1]]), step)[:-1]
    if len(tail):
        tail = _stations(np.vstack([line[-1:], tail[_beyond(tail, line[-1], line[-2])]]), step)[1:]
    nan = np.full
    return (
        np.vstack([head, line, tail]),
        np.concatenate([nan(len(head), np.nan), widths, nan(len(tail), np.nan)]),
    )


def _stations(polyline: FloatArray, step_m: float) -> FloatArray:
    """The (k, 2) polyline resampled every `step_m` or less, its ends kept."""
    if len(polyline) < 2:
        return polyline
    return densify_uv(polyline, max(step_m, 1e-6))[0]


def _beyond(samples: FloatArray, end: FloatArray, inner: FloatArray) -> BoolArray:
    """Which samples lie past `end` on the far side from `inner` (the line's next point)."""
    outward = end - inner
    return (samples - end) @ outward > 0


def bridged_widths(line: FloatArray, widths: FloatArray, inside: BoolArray) -> FloatArray:
    """Widths at the `inside` stations (and NaN ones) from the break's own stations:
    between two of them, interpolated along the line; past its first or last, the
    straight line through all of them along the centreline (Theil-Sen: robust to a
    station next to a junction that still holds a beam of the other break), so a
    tapering branch keeps its taper towards the node (within the middle half of
    the widths its own stations measured) and a steady one its median.
    Unchanged where it has no own station."""
    own = ~inside & np.isfinite(widths)
    if not own.any():
        finite = np.isfinite(widths)
        fill = float(np.median(widths[finite])) if finite.any() else 0.0
        return np.where(finite, widths, fill)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    index = np.flatnonzero(own)
    out = np.where(own, widths, np.interp(arc, arc[own], widths[own]))
    ends = np.r_[: index[0], index[-1] + 1 : len(out)]
    if own.sum() >= 2 and np.ptp(arc[own]) > 0:
        slope, intercept, _, _ = theilslopes(widths[own], arc[own])
    else:
        slope, intercept = 0.0, float(np.median(widths[own]))
    # Carried past its stations, the line stays within the middle half of the
    # widths they measured (one noisy station does not set the end's width).
    lo, hi = (float(q) for q in np.quantile(widths[own], [0.25, 0.75]))
    out[ends] = np.clip(intercept + slope * arc[ends], max(lo, 0.0), max(hi, 0.0))
    return out
