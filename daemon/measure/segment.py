"""Segmentation: which points of the reconstructed surface belong to which break.

A break is a connected region of the alpha-shape surface lying deeper below the
reference plane than the surface noise explains, inside the panel's outline.

- The depth threshold is derived from the measured noise: the Gaussian quantile
  at which fewer than one of the n points is expected to exceed it by chance.
  A region grows from those points through neighbours deeper than a lower
  growth threshold (hysteresis, `growth_threshold_m`): a narrow break seen
  through a wide footprint (a V as wide as the footprint reads a third of its
  depth) passes the first only in places, and would fall apart into fragments.
- Connectivity is the mesh's: two candidate points are neighbours when an edge
  of the reconstructed surface joins them.
- The panel's outline is the 2D convex hull of the face's inliers on the plane,
  shrunk by one point spacing, so the background and the panel's sides (whose
  beams cross the plane outside the face) are never taken for a break.
- A region is dropped when it has fewer than `MIN_REGION_POINTS` points after
  the fragments of one break are merged (`merge_fragments`): noise spikes pass
  the threshold alone, a break is several beams long (a break narrower than
  the spacing may show as single beams, in line).

This module only groups points; measuring them is `profile.py`'s job.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull
from scipy.special import ndtri

from crackwatch.drivers.arrays import BoolArray, FloatArray, IntArray
from crackwatch.drivers.errors import GeometryError

MIN_REGION_POINTS = 3
# Expected number of a face beam's neighbours that pass the growth threshold.
GROWTH_RATE = 0.2


def detection_threshold_m(noise_sigma_m: float, n_points: int) -> float:
    """Depth above which a point is not surface noise, metres.

    The one-sided Gaussian quantile for a false-alarm rate of 1 / n points,
    never below 3 sigma.
    """
    k = max(3.0, float(-ndtri(1.0 / max(n_points, 2))))
    return k * noise_sigma_m


def growth_threshold_m(noise_sigma_m: float, mean_degree: float) -> float:
    """Depth above which a point joins a break it touches, metres (hysteresis).

    The Gaussian quantile at which a beam of the face has, among its
    `mean_degree` neighbours, GROWTH_RATE of one deeper than it by chance: a
    break's edge then gathers clusters of noise of GROWTH_RATE / (1 - GROWTH_RATE)
    beams per edge beam on average (a subcritical branching process), while the
    beams of a break too faint to pass `detection_threshold_m` everywhere still
    join its deeper ones. Never above 3 sigma (the face's band).
    """
    k = float(-ndtri(GROWTH_RATE / max(mean_degree, 1.0)))
    return min(3.0, max(k, 0.0)) * noise_sigma_m


def inside_outline(uv: FloatArray, outline_uv: FloatArray, margin_m: float) -> BoolArray:
    """(n,) True where 2D points `uv` lie inside the convex hull of `outline_uv`,
    at least `margin_m` from its edges.

    The margin keeps out beams that graze the panel's edge: a column of beams
    is not straight on the plane, so a beam that missed the panel can cross
    the plane inside the hull of the beams that hit it, by less than a spacing.
    """
    try:
        hull = ConvexHull(outline_uv)
    except Exception as exc:
        raise GeometryError(f"the panel's outline is degenerate: {exc}") from None
    # Rows of `equations` are (unit normal, offset) with normal . x + offset <= 0 inside.
    signed = uv @ hull.equations[:, :2].T + hull.equations[:, 2]
    return np.all(signed <= -margin_m, axis=1)


def connected_regions(
    candidate: BoolArray,
    edges: IntArray,
    min_points: int = MIN_REGION_POINTS,
    seed: BoolArray | None = None,
) -> list[IntArray]:
    """Connected groups of candidate points, joined by (m, 2) point-index edges.

    With `seed` (n,), only the groups holding at least one seed point are kept
    (hysteresis: `candidate` is the weak test, `seed` the strong one).
    Returns index arrays (into the points) of the groups with at least
    `min_points` points, largest first.
    """
    n = len(candidate)
    keep = candidate[edges[:, 0]] & candidate[edges[:, 1]]
    e = edges[keep]
    graph = sparse.coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = csgraph.connected_components(graph, directed=False)
    labels = np.where(candidate, labels, -1)
    ids, counts = np.unique(labels[candidate], return_counts=True)
    if seed is not None:
        seeded = np.unique(labels[seed & candidate])
        keep_ids = np.isin(ids, seeded)
        ids, counts = ids[keep_ids], counts[keep_ids]
    ids = ids[counts >= min_points]
    counts = counts[counts >= min_points]
    order = np.argsort(-counts, kind="stable")
    sort_idx = np.argsort(labels, kind="stable")
    sorted_labels = labels[sort_idx]
    return [
        sort_idx[np.searchsorted(sorted_labels, i) : np.searchsorted(sorted_labels, i, "right")]
        for i in ids[order]
    ]


# Fragments of one break line up end to end: the gap between an end of one and
# an end of the other is at most this many spacings...
MERGE_GAP_SPACINGS = 6.0
# ...and the step across the gap keeps within this angle of both ends' directions.
MERGE_ANGLE_RAD = np.deg2rad(30.0)
# Fragments of one or two beams (specks) have no direction of their own: two
# of them join only within this many spacings.
SPECK_GAP_SPACINGS = 3.0
# An end's direction is read from the points within this many spacings of it.
END_SPACINGS = 4.0


def _ends(uv: FloatArray, spacing_m: float) -> list[tuple[FloatArray, FloatArray | None]]:
    """The two ends of a fragment: position and outward unit direction (None if unknown)."""
    centre = uv.mean(axis=0)
    if len(uv) < 3:
        return [(centre, None)]
    axis = np.linalg.eigh(np.cov((uv - centre).T))[1][:, -1]
    t = (uv - centre) @ axis
    out = []
    for sign, index in ((-1.0, int(np.argmin(t))), (1.0, int(np.argmax(t)))):
        near = uv[np.abs(t - t[index]) <= END_SPACINGS * spacing_m]
        position = uv[index]
        direction = axis * sign
        if len(near) >= 3 and np.ptp(near @ axis) > spacing_m:
            local = np.linalg.eigh(np.cov((near - near.mean(axis=0)).T))[1][:, -1]
            direction = local if local @ direction > 0 else -local
        out.append((position, direction))
    return out


def _aligned(step: FloatArray, direction: FloatArray | None) -> bool:
    if direction is None:
        return True
    norm = float(np.linalg.norm(step))
    return norm == 0 or float(step @ direction) / norm >= np.cos(MERGE_ANGLE_RAD)


def _joins(
    step: FloatArray, dir_a: FloatArray | None, dir_b: FloatArray | None, spacing_m: float
) -> bool:
    """Whether two fragment ends `step` apart (from a to b) are pieces of one break."""
    if dir_a is not None and dir_b is not None:
        return _aligned(step, dir_a) and _aligned(-step, dir_b)
    if dir_a is None and dir_b is None:
        # Two specks with no direction: only when they are next to each other.
        return float(np.linalg.norm(step)) <= SPECK_GAP_SPACINGS * spacing_m
    # A speck joins a fragment near the line the fragment's end runs along:
    # within a spacing of it, or half the cone two fragments may join in.
    direction, toward = (dir_a, step) if dir_a is not None else (dir_b, -step)
    along = float(toward @ direction)
    lateral = abs(float(toward[0] * direction[1] - toward[1] * direction[0]))
    return along > 0 and lateral <= spacing_m + along * np.tan(MERGE_ANGLE_RAD / 2)


def merge_fragments(
    regions: list[IntArray], uv: FloatArray, spacing_m: float, strong: BoolArray | None = None
) -> list[IntArray]:
    """Join regions that are pieces of one break: end to end, in line, with a short gap.

    A break narrower than the footprint and the spacing, or a V whose shallow
    sides do not pass the threshold, shows as runs of beams separated by beams
    that miss it; the runs follow one line, possibly curved. Two regions merge
    when an end of one lies within MERGE_GAP_SPACINGS spacings of an end of the
    other and the step between them keeps within MERGE_ANGLE_RAD of both ends'
    outward directions; a speck of one or two beams joins a fragment's end
    only near its line (a spacing, or half that angle, from it). With `strong` (n,), a
    region's ends and directions are read from its points that pass it (the
    detection threshold) as well as from all of them, and either may join: the
    beams a region gathered by growth are noise at its sides as much as break, and
    can turn a short piece's direction, while its strong beams alone can be too few
    to give one. Loops over regions (tens), never over points.
    """
    ends = [_ends(uv[r], spacing_m) for r in regions]
    if strong is not None:
        ends = [
            e + _ends(uv[r[strong[r]]], spacing_m) if strong[r].any() else e
            for e, r in zip(ends, regions, strict=True)
        ]
    parent = list(range(len(regions)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    gap_limit = MERGE_GAP_SPACINGS * spacing_m
    for i in range(len(regions)):
        for j in range(i + 1, len(regions)):
            for p_a, dir_a in ends[i]:
                for p_b, dir_b in ends[j]:
                    step = p_b - p_a
                    if np.linalg.norm(step) > gap_limit:
                        continue
                    if _joins(step, dir_a, dir_b, spacing_m):
                        parent[root(j)] = root(i)
    groups: dict[int, list[IntArray]] = {}
    for i, r in enumerate(regions):
        groups.setdefault(root(i), []).append(r)
    merged = [np.concatenate(g) for g in groups.values()]
    return sorted(merged, key=len, reverse=True)
