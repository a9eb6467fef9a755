"""Breaks that meet: each break measured on its own beams and completed to its nodes.

Where a branch leaves its parent, or one break crosses another, the beams near
the node belong to both mouths at once: no width there is either break's own.
A break's stations integrate the beams within its reach across it (half its
width, three footprint sigmas and a spacing); another break's mouth blurs into
the beams within half its width and three footprint sigmas of its centreline.
`shared_stretches` finds, along each break's whole path, the stretches where
the two overlap (read from the beams themselves), and no beam placed along
them is measured for it (`outside`): neither in its section's fit nor in its
stations' widths, so a branch never borrows its parent's floor or width, nor
the arm of an X the other arm's. A break with too little left outside them (a
short branch at a coarse step) is measured on all its beams, as it has no
others.

Each break is measured along the stretch of its path outside the other's reach
(`centerline.kept_spans`); `completed` gives it back the rest of its path, up
to the node, and every station in a shared stretch, or whose band reaches into
another break's mouth, takes its width from the break's own stations on either
side of it (linear along the centreline, a robust line past its last own one).

Geometry only; loops over breaks (a handful), never over points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import theilslopes

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.centerline import (
    MAX_TURN_RAD,
    MIN_BRANCH_ANGLE_RAD,
    SMOOTH_SPACINGS,
    densify_uv,
)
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
        shared: per break, (m, 2) [start, end] places along `full_uv` (arc length,
            metres) of the stretches no beam is measured along (`shared_stretches`).
        window_m: the length of centreline a station's width averages over, metres.
    """

    full_uv: list[FloatArray]
    spans: list[tuple[int, int]]
    band_m: float
    spacing_m: float
    shared: list[FloatArray]
    window_m: float


@dataclass(frozen=True)
class Reaches:
    """How far across the breaks of one scan their beams reach.

    Attributes:
        half_widths_m: per break, half its (rough) width, metres.
        sigma_m: the footprint's standard deviation across a break, metres.
        spacing_m: the point spacing, metres.
    """

    half_widths_m: list[float]
    sigma_m: float
    spacing_m: float

    def band_m(self, k: int) -> float:
        """How far from break k's centreline the beams measured for it lie."""
        return self.half_widths_m[k] + 3 * self.sigma_m + self.spacing_m

    def mouth_m(self, k: int) -> float:
        """How far from break k's centreline its mouth shows in a beam's depth."""
        return self.half_widths_m[k] + 3 * self.sigma_m


def along_across(
    line: FloatArray, points: FloatArray, step_m: float
) -> tuple[FloatArray, FloatArray]:
    """(n,) arc length along a (k, 2) polyline of the foot of each 2D point and its
    signed offset across, to within step_m / 2; continued straight past its ends."""
    dense, arc, tangents = densify_uv(line, step_m)
    _, j = cKDTree(dense).query(points)
    rel = points - dense[j]
    t = tangents[j]
    return arc[j] + np.einsum("ij,ij->i", rel, t), rel[:, 1] * t[:, 0] - rel[:, 0] * t[:, 1]


def shared_stretches(
    full_uv: list[FloatArray], beams_uv: list[FloatArray], reaches: Reaches, window_m: float
) -> list[FloatArray]:
    """Per break, the (m, 2) [start, end] stretches along its whole path `full_uv[k]`
    (arc length, metres) where a beam within its band (`Reaches.band_m`) lies in
    another break's mouth (`Reaches.mouth_m`); `beams_uv[k]` (n_k, 2) the beams that
    may be measured for it. Two stretches less than a station's `window_m` apart are
    one: no station between them would hold only the break's own beams (at an X
    the beams nearest the other break's path are not the break's at all). Loops
    over pairs of breaks, never over points."""
    step = reaches.spacing_m / 4
    out = []
    for k, line in enumerate(full_uv):
        along, across = along_across(line, beams_uv[k], step)
        band = np.abs(across) <= reaches.band_m(k)
        hit = np.zeros(len(along), dtype=bool)
        for j, other in enumerate(full_uv):
            if j != k and band.any():
                hit[band] |= distance_to_line(other, beams_uv[k][band], step) <= reaches.mouth_m(j)
        out.append(_intervals(np.sort(along[hit]), window_m))
    return out


def _intervals(sorted_s: FloatArray, gap_m: float) -> FloatArray:
    """(m, 2) [first, last] of the runs of sorted values no more than `gap_m` apart."""
    if not len(sorted_s):
        return np.zeros((0, 2))
    cut = np.flatnonzero(np.diff(sorted_s) > gap_m)
    return np.column_stack([sorted_s[np.r_[0, cut + 1]], sorted_s[np.r_[cut, len(sorted_s) - 1]]])


def outside(
    line: FloatArray, stretches: FloatArray, points: FloatArray, step_m: float
) -> BoolArray:
    """(n,) True for the 2D points whose place along `line` lies in none of the
    (m, 2) `stretches`."""
    along, _ = along_across(line, points, step_m)
    return ~within(along, stretches)


def within(s: FloatArray, stretches: FloatArray) -> BoolArray:
    """(n,) True where the arc lengths `s` lie in one of the (m, 2) [start, end]
    `stretches`."""
    if not len(stretches):
        return np.zeros(len(s), dtype=bool)
    return ((s[:, None] >= stretches[:, 0]) & (s[:, None] <= stretches[:, 1])).any(axis=1)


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
        full, span = junctions.full_uv[k], junctions.spans[k]
        pad = junctions.window_m / 2
        shared = junctions.shared[k] + np.array([-pad, pad])
        ends = within(along_across(full, line[[0, -1]], junctions.spacing_m / 4)[0], shared)
        cut = (span[0] > 0 or bool(ends[0]), span[1] < len(full) - 1 or bool(ends[1]))
        line, widths = _extended(line, b.width_profile_m, full, cut)
        # A station whose window reaches into a shared stretch read part of it.
        inside = within(along_across(full, line, junctions.spacing_m / 4)[0], shared)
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
    line: FloatArray, widths: FloatArray, full: FloatArray, cut: tuple[bool, bool]
) -> tuple[FloatArray, FloatArray]:
    """The measured line (k, 2) with the samples of its whole path `full` beyond its
    ends, at the ends `cut` says its measurement stopped short of (its span, or a
    stretch it shares); the new samples' widths are NaN (`bridged_widths` fills them)."""
    head = full if cut[0] else full[:0]
    tail = full if cut[1] else full[:0]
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


def joined_end_to_end(
    paths: list[FloatArray], reaches_m: list[float], spacing_m: float
) -> tuple[list[FloatArray], list[list[int]]]:
    """Paths (each (k, 2)) two of whose ends meet, within the two reaches, and which
    run on straight through there (within MAX_TURN_RAD) joined into one: the arms of
    an X whose beams fell into separate regions, or two pieces of one break cut where
    another crosses it (breaks that touch end to end at a sharper angle stay two).
    Straightest pairs first, each end joined once. Returns the paths and, per path,
    the indices of the paths it was joined from. Loops over pairs of paths (a
    handful), never over points."""
    ends = [_ends(p, spacing_m) for p in paths]
    candidates = []
    for a in range(len(paths)):
        for b in range(a + 1, len(paths)):
            for ea, (pa, da) in enumerate(ends[a]):
                for eb, (pb, db) in enumerate(ends[b]):
                    gap = float(np.linalg.norm(pa - pb))
                    straight = -float(da @ db)
                    if gap <= reaches_m[a] + reaches_m[b] and straight >= np.cos(MAX_TURN_RAD):
                        candidates.append((straight, a, ea, b, eb))
    out: list[FloatArray | None] = list(paths)
    # Which path each original path now lies in, and at which end of it.
    owner = list(range(len(paths)))
    used: set[tuple[int, int]] = set()
    for _, a, ea, b, eb in sorted(candidates, reverse=True):
        if (a, ea) in used or (b, eb) in used or owner[a] == owner[b]:
            continue
        used |= {(a, ea), (b, eb)}
        first, second = out[owner[a]], out[owner[b]]
        assert first is not None and second is not None
        pa, pb = ends[a][ea][0], ends[b][eb][0]
        # Orient the two so that the meeting ends are the first's last, the second's first.
        if np.linalg.norm(first[0] - pa) < np.linalg.norm(first[-1] - pa):
            first = first[::-1]
        if np.linalg.norm(second[-1] - pb) < np.linalg.norm(second[0] - pb):
            second = second[::-1]
        keep, gone = owner[a], owner[b]
        out[keep], out[gone] = np.vstack([first, second]), None
        owner = [keep if o == gone else o for o in owner]
    kept = [k for k, p in enumerate(out) if p is not None]
    return [p for p in out if p is not None], [
        [i for i, o in enumerate(owner) if o == k] for k in kept
    ]


def _ends(path: FloatArray, spacing_m: float) -> list[tuple[FloatArray, FloatArray]]:
    """The (position, outward unit direction) of both ends of a (k, 2) path, the
    direction over twice the smoothing window (or the whole path, if shorter)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    reach = 2 * SMOOTH_SPACINGS * spacing_m
    inner = (
        path[int(np.searchsorted(arc, min(reach, arc[-1])))],
        path[int(np.searchsorted(arc, max(arc[-1] - reach, 0.0)))],
    )
    out = []
    for end, towards in ((path[0], inner[0]), (path[-1], inner[1])):
        step = end - towards
        out.append((end, step / max(float(np.linalg.norm(step)), 1e-12)))
    return out


def without_duplicates(
    paths: list[FloatArray], reaches_m: list[float], spacing_m: float
) -> tuple[list[FloatArray], list[int]]:
    """Paths (each (k, 2)) with the stretches that trace another path again cut off.

    At the card's step the longest geodesic of a region may run from one break into
    another that crosses it, whose beams are then traced again as a path of their
    own. A duplicate is an end stretch of a path lying within the other's reach,
    longer than the two reaches (more than two breaks that meet share at their node)
    and running along it (within MIN_BRANCH_ANGLE_RAD: a branch leaves at more). It
    stays with the path that runs straight along it: it is cut from the other one
    where that one turns into it (by more than MIN_BRANCH_ANGLE_RAD against its own
    stretch as long before it), else from the shorter of the two. A path left no
    longer than its reach is dropped: it was the other's tip. Returns the paths left
    and their indices in `paths`. Loops over pairs of paths (a handful), never over
    points."""
    step = spacing_m / 4
    out = [p.copy() for p in paths]
    order = np.argsort([_length(p) for p in paths], kind="stable").tolist()
    for n, k in enumerate(order):
        for j in order[n + 1 :]:
            if len(out[k]) < 2 or len(out[j]) < 2:
                continue
            longer = reaches_m[j] + reaches_m[k]
            mine = _duplicated(out[k], out[j], longer, reaches_m[j], step)
            if mine is None:
                continue
            theirs = _duplicated(out[j], out[k], longer, reaches_m[k], step)
            if theirs is not None and _turns_into(out[j], theirs):
                out[j] = out[j][theirs[0] : theirs[1]]
            else:
                out[k] = out[k][mine[0] : mine[1]]
    kept = [k for k, p in enumerate(out) if len(p) >= 2 and _length(p) > reaches_m[k]]
    return [out[k] for k in kept], kept


def _duplicated(
    path: FloatArray, other: FloatArray, longer_m: float, reach_m: float, step_m: float
) -> tuple[int, int] | None:
    """The (start, stop) slice of `path` left once its end stretches longer than
    `longer_m` that lie within `reach_m` of `other` and run along it are cut off;
    None where it has none."""
    near = distance_to_line(other, path, step_m) <= reach_m
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    lo, hi = 0, len(path)
    for reverse in (False, True):
        flags = near[::-1] if reverse else near
        run = len(flags) if flags.all() else int(np.argmin(flags))
        if run < 2:
            continue
        index = np.arange(len(path) - run, len(path)) if reverse else np.arange(run)
        if np.ptp(arc[index]) <= longer_m or not _along(path[index], other, step_m):
            continue
        if reverse:
            hi = min(hi, len(path) - run + 1)
        else:
            lo = max(lo, run - 1)
    if (lo, hi) == (0, len(path)):
        return None
    return (lo, hi) if hi > lo else (0, 0)


def _turns_into(path: FloatArray, kept: tuple[int, int]) -> bool:
    """Whether `path` turns by more than MIN_BRANCH_ANGLE_RAD into the stretch outside
    its `kept` slice: the chord of that stretch against the chord of as long a stretch
    of the path before it (False where the path has not as much before it)."""
    lo, hi = kept
    if hi <= lo:
        return False
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    # The cut stretch runs from `cut` to `end`; as long a stretch before it, back
    # from `cut` to `before`.
    if hi < len(path):
        cut, end = hi - 1, len(path) - 1
        start = 2 * arc[cut] - arc[end]
        if start < 0:
            return False
        before = int(np.searchsorted(arc, start))
    else:
        cut, end = lo, 0
        start = 2 * arc[cut] - arc[end]
        if start > arc[-1]:
            return False
        before = min(int(np.searchsorted(arc, start)), len(path) - 1)
    into, prior = path[end] - path[cut], path[cut] - path[before]
    norms = float(np.linalg.norm(into) * np.linalg.norm(prior))
    return norms > 0 and float(into @ prior) / norms < np.cos(MIN_BRANCH_ANGLE_RAD)


def _along(stretch: FloatArray, other: FloatArray, step_m: float) -> bool:
    """Whether the (k, 2) `stretch` runs along `other` within MIN_BRANCH_ANGLE_RAD: its
    chord against the chord of its feet on `other`."""
    dense = densify_uv(other, step_m)[0]
    _, j = cKDTree(dense).query(stretch[[0, -1]])
    own, feet = stretch[-1] - stretch[0], dense[j[1]] - dense[j[0]]
    norms = float(np.linalg.norm(own) * np.linalg.norm(feet))
    return norms > 0 and abs(float(own @ feet)) / norms >= np.cos(MIN_BRANCH_ANGLE_RAD)


def _length(path: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
