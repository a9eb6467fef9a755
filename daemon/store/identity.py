"""Break identity: which known break each break measured in a new scan continues.

Pure geometry on centrelines (no database). Two centrelines overlap where
their points lie within a buffer distance of each other's polyline; the
buffer is max(5 mm, the wider of the two median widths), since a centreline
moves by about a width between scans as the break's edges are resampled.

A new break and a known break are *linked* when at least half of either
centreline lies within the buffer of the other: one-way coverage of the
shorter one is enough, so a break that grows longer (or is seen only in part)
still links. Links are then resolved, longest shared length first (ties:
smaller mean distance), into:

- continues: a one-to-one pairing; the new break takes the known break's label.
- split: a new break linked only to known breaks already continued by another
  new break; it gets a new label and remembers the break it split from.
- merge: a known break linked only to new breaks that already continue other
  known breaks; it is absorbed by the break that the new break with which it
  shares the most length continues, and is not matched again.
- new: a new break without links.
- not seen: a known break without links keeps its label, unchanged, and is
  matched against in later scans.

The common monitoring case, every break measured again a little moved, is
settled without the exact point-to-polyline distances: bounds on them (the
vertex at the same fraction along the other line, the other line's bounding
box) decide every candidate pair's link, and links that pair breaks one to
one need no ordering. Anything the bounds leave open (crossing breaks, a
merge, a split, coverage near the threshold) goes through the exact
computation. The results are the same either way; tests/test_store_identity.py
keeps the matcher without the fast path as the oracle.

This module does not name breaks (record.py gives labels, never reusing one).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import FloatArray

# The scatter of a centreline between scans of a hairline crack is a few mm.
MIN_MATCH_BUFFER_M = 0.005
# Fraction of a centreline within the buffer of the other that links the two.
MIN_OVERLAP = 0.5
# Centrelines are thinned to this many evenly picked vertices for matching: the
# chord error of a 200 mm crack bent to a 100 mm radius is then 0.2 mm, far
# inside the buffer, and the work per pair drops with the square of it.
MAX_MATCH_POINTS = 16


@dataclass(frozen=True)
class Matching:
    """How the new breaks of a scan relate to the known breaks of the target.

    Indices are into the sequences given to `match_breaks`.

    Attributes:
        continues: per new break, the known break it continues, or None.
        split_from: per new break, the known break it split off (only where
            `continues` is None), or None for a break with no link at all.
        merged: (known break, new break) pairs: the known break is absorbed by
            the break the new break continues.
    """

    continues: tuple[int | None, ...]
    split_from: tuple[int | None, ...]
    merged: tuple[tuple[int, int], ...]


def match_breaks(
    new_centrelines: Sequence[FloatArray],
    new_widths_m: Sequence[float],
    known_centrelines: Sequence[FloatArray],
    known_widths_m: Sequence[float],
    *,
    min_buffer_m: float = MIN_MATCH_BUFFER_M,
    min_overlap: float = MIN_OVERLAP,
) -> Matching:
    """Relate each new break to the known ones (module docstring for the rules)."""
    n_new, n_known = len(new_centrelines), len(known_centrelines)
    none: tuple[None, ...] = (None,) * n_new
    if n_new == 0 or n_known == 0:
        return Matching(continues=none, split_from=none, merged=())
    buffer = np.maximum(
        np.maximum.outer(
            np.asarray(new_widths_m, dtype=np.float64),
            np.asarray(known_widths_m, dtype=np.float64),
        ),
        min_buffer_m,
    )
    # All lines padded to one length (with their last point, which changes neither
    # box nor length), so both directions of every pair go through one _distances.
    pts, mask = _thin_and_pad([*new_centrelines, *known_centrelines])
    # Reduced over the leading axis of a point-major copy: numpy's fast layout for it.
    by_point = np.ascontiguousarray(pts.transpose(1, 0, 2))
    lo, hi = by_point.min(axis=0), by_point.max(axis=0)
    new_lo, new_hi, known_lo, known_hi = lo[:n_new], hi[:n_new], lo[n_new:], hi[n_new:]
    # Boxes further apart than the buffer share no point within it: skip those pairs.
    gap = np.maximum(
        0.0, np.maximum(known_lo[None] - new_hi[:, None], new_lo[:, None] - known_hi[None])
    )
    pi, pj = np.nonzero(np.sqrt(np.einsum("ijk,ijk->ij", gap, gap)) < buffer)
    if len(pi) == 0:
        return Matching(continues=none, split_from=none, merged=())

    # Both directions of every pair: the first len(pi) rows new to known, the rest known to new.
    lines = np.concatenate([pi, pj + n_new])
    other = np.concatenate([pj + n_new, pi])
    pair_buffer = np.tile(buffer[pi, pj], 2)
    count = mask.sum(1)
    padded = _Padded(pts=pts, mask=mask, count=count, lo=lo, hi=hi)
    bounded = _bounded_links(padded, lines, other, pair_buffer, min_overlap)
    if bounded is not None:
        li, lj = pi[bounded].tolist(), pj[bounded].tolist()
        if len(set(li)) == len(li) and len(set(lj)) == len(lj):
            # One-to-one links continue each other whatever their order: nothing splits
            # or merges, so the shared lengths that order them are not needed.
            continues_fast: list[int | None] = [None] * n_new
            for i, j in zip(li, lj, strict=True):
                continues_fast[i] = j
            return Matching(continues=tuple(continues_fast), split_from=none, merged=())

    starts, vectors, len2 = _segments(pts)
    d = _distances(pts[lines], starts[other], vectors[other], len2[other])
    m = mask[lines]
    count = count[lines]
    cov = ((d <= pair_buffer[:, None]) & m).sum(1) / count
    p = len(pi)
    cov_new, cov_known = cov[:p], cov[p:]
    mean_new = np.where(m[:p], d[:p], 0.0).sum(1) / count[:p]
    length = np.sqrt(len2).sum(axis=1)[lines]
    shared = 0.5 * (cov_new * length[:p] + cov_known * length[p:])

    linked = (cov_new >= min_overlap) | (cov_known >= min_overlap)
    pi, pj, shared, mean_new = pi[linked], pj[linked], shared[linked], mean_new[linked]
    order = np.lexsort((mean_new, -shared))
    links = list(zip(pi[order].tolist(), pj[order].tolist(), strict=True))

    return _matching(links, n_new)


def _matching(links: list[tuple[int, int]], n_new: int) -> Matching:
    """The matching from the links (new, known), strongest first: each new break
    continues the first known one not yet continued, else splits from its first."""
    continues: list[int | None] = [None] * n_new
    continued_by: dict[int, int] = {}
    for i, j in links:
        if continues[i] is None and j not in continued_by:
            continues[i] = j
            continued_by[j] = i
    split_from: list[int | None] = [None] * n_new
    merged: list[tuple[int, int]] = []
    absorbed: set[int] = set()
    # Links come strongest first, so the first hit is the largest shared length.
    for i, j in links:
        if continues[i] is None and split_from[i] is None:
            split_from[i] = j
        elif j not in continued_by and j not in absorbed:
            merged.append((j, i))
            absorbed.add(j)
    return Matching(continues=tuple(continues), split_from=tuple(split_from), merged=tuple(merged))


@dataclass(frozen=True, eq=False)
class _Padded:
    """Polylines padded to one length: points (n, K, 3), the real points' mask (n, K),
    their counts (n,) and their bounding boxes' corners (n, 3)."""

    pts: FloatArray
    mask: npt.NDArray[np.bool_]
    count: npt.NDArray[np.intp]
    lo: FloatArray
    hi: FloatArray


def _bounded_links(
    padded: _Padded,
    lines: npt.NDArray[np.intp],
    other: npt.NDArray[np.intp],
    buffer_m: FloatArray,
    min_overlap: float,
) -> npt.NDArray[np.bool_] | None:
    """Per pair, whether it is linked, where cheap bounds on the distances settle it for all.

    Rows as in match_breaks: line `lines[r]` against polyline `other[r]`, both
    directions of each pair. A point is surely within the buffer when it is
    near the vertex at the same fraction along the other line, taken either
    way round (the common case: a break measured again, a little moved); it
    is surely outside when it is that far from the other line's bounding box,
    which holds the whole polyline. None when some pair's bounds disagree on
    the link: only the exact distances decide it then.
    """
    pts, mask, count, lo, hi = padded.pts, padded.mask, padded.count, padded.lo, padded.hi
    n, k = pts.shape[:2]
    last_line, last_other = count[lines] - 1, (count[other] - 1)[:, None]
    fraction = np.arange(k) / np.maximum(last_line, 1)[:, None]
    forward = np.minimum(np.rint(fraction * last_other), last_other).astype(np.intp)
    # Flat indices into (n * k, 3): numpy's fast path for a gather.
    vertex = np.stack([forward, last_other - forward]) + (other * k)[:, None]
    flat = pts.reshape(n * k, 3)
    points = pts[lines]
    diff = points[None] - flat[vertex]
    near2 = np.einsum("cpkj,cpkj->cpk", diff, diff).min(axis=0)
    # The exact distance is a difference of squares of coordinates relative to the
    # polyline's start: its rounding is a few ulp of the pair's squared extent.
    span = np.maximum(hi[lines], hi[other]) - np.minimum(lo[lines], lo[other])
    buffer2 = buffer_m * buffer_m
    slack = 64.0 * np.finfo(np.float64).eps * (np.einsum("pj,pj->p", span, span) + buffer2)
    m = mask[lines]
    surely = ((near2 <= (buffer2 - slack)[:, None]) & m).sum(1) / count[lines] >= min_overlap
    p = len(lines) // 2
    linked = surely[:p] | surely[p:]
    if linked.all():
        return linked
    rows = np.flatnonzero(np.tile(~linked, 2))
    points, box = points[rows], other[rows]
    outside = np.maximum(0.0, np.maximum(lo[box][:, None] - points, points - hi[box][:, None]))
    box2 = np.einsum("pkj,pkj->pk", outside, outside)
    maybe = ((box2 <= (buffer2 + slack)[rows, None]) & m[rows]).sum(1) / count[lines[rows]]
    q = len(rows) // 2
    if ((maybe[:q] >= min_overlap) | (maybe[q:] >= min_overlap)).any():
        return None
    return linked


def mean_distance_to_polyline(points: FloatArray, polyline: FloatArray) -> float:
    """Mean over `points` (k, 3) of the distance to the polyline through `polyline` (m, 3)."""
    pts = np.asarray(points, dtype=np.float64)[None]
    starts, vectors, len2 = _segments(_pad_points([np.asarray(polyline, dtype=np.float64)])[0])
    return float(_distances(pts, starts, vectors, len2).mean())


def _distances(
    points: FloatArray, starts: FloatArray, vectors: FloatArray, len2: FloatArray
) -> FloatArray:
    """(p, k) distance of each of p sets of k points to the matching one of p polylines.

    `starts`, `vectors` (p, s, 3) and `len2` (p, s) describe each polyline's
    segments; zero-length segments (padding, repeated points) count as points.
    """
    # Relative to each polyline's first point, so the squares below stay small.
    origin = starts[:, :1, :]
    p, s = points - origin, starts - origin
    # (p, k, s) products by batched matmul: no (p, k, s, 3) array is ever built.
    along = p @ vectors.transpose(0, 2, 1) - np.einsum("psj,psj->ps", s, vectors)[:, None, :]
    rel2 = (
        np.einsum("pkj,pkj->pk", p, p)[:, :, None]
        - 2.0 * (p @ s.transpose(0, 2, 1))
        + np.einsum("psj,psj->ps", s, s)[:, None, :]
    )
    inverse = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0)[:, None, :]
    t = np.clip(along * inverse, 0.0, 1.0)
    # |rel - t v|^2 = |rel|^2 - 2 t (rel . v) + t^2 |v|^2. It cancels to ~1e-17 m^2
    # on a line's scale, nanometres against a millimetre buffer.
    d2 = rel2 + t * (t * len2[:, None, :] - 2.0 * along)
    return np.sqrt(np.maximum(d2.min(axis=2), 0.0))


def _pad_points(lines: Sequence[FloatArray]) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """(n, K, 3) points, each line padded with its last point, and the (n, K) real-point mask."""
    k = max(len(c) for c in lines)
    lengths = np.array([len(c) for c in lines])
    index = np.minimum(np.arange(k)[None, :], lengths[:, None] - 1)
    stacked = np.concatenate(lines)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return stacked[offsets[:, None] + index], np.arange(k)[None, :] < lengths[:, None]


def _segments(points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Segment starts and vectors (n, S, 3) and squared lengths (n, S) of padded polylines.

    A one-point line is one zero-length segment; the padding of shorter lines
    gives zero-length segments at their last point, which add no nearer point.
    """
    if points.shape[1] == 1:
        starts, vectors = points, np.zeros_like(points)
    else:
        starts, vectors = points[:, :-1], np.diff(points, axis=1)
    return starts, vectors, np.einsum("nsj,nsj->ns", vectors, vectors)


def _thin_and_pad(lines: Sequence[FloatArray]) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Each line thinned to MAX_MATCH_POINTS evenly picked vertices, padded with its last one.

    (n, K, 3) points and the (n, K) real-point mask, for all lines in one pass.
    The picks are those of np.linspace(0, length - 1, MAX_MATCH_POINTS).round().
    """
    lengths = np.fromiter((len(c) for c in lines), dtype=np.intp, count=len(lines))
    width = min(int(lengths.max()), MAX_MATCH_POINTS)
    last = (lengths - 1)[:, None]
    # All lines' picks at once (a site's centrelines change length from scan to scan):
    # linspace's arithmetic, k * step, whose last pick rounds to length - 1 all the same.
    step = (lengths - 1) / (MAX_MATCH_POINTS - 1)
    thinned = np.rint(np.arange(MAX_MATCH_POINTS)[None, :] * step[:, None]).astype(np.intp)
    padded = np.minimum(np.arange(width)[None, :], last)
    index = np.where(last >= MAX_MATCH_POINTS, thinned[:, :width], padded)
    offsets = (np.cumsum(lengths) - lengths)[:, None]
    mask = np.arange(width)[None, :] < np.minimum(lengths, MAX_MATCH_POINTS)[:, None]
    return np.concatenate(lines)[offsets + index], mask
