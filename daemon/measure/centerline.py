"""Skeleton of a break region on the reference plane: its centreline paths, branches split.

A region (the beams of one break, or of breaks that meet) becomes a graph on
the plane: its beams' mouths joined by their short Delaunay edges (neighbours)
and by the Euclidean minimum spanning tree's (which bridges the gaps between
fragments of one break by the shortest links). The main centreline is the
longest geodesic of that graph: the band of nodes on a shortest path between
the two nodes farthest apart, smoothed by a local linear fit along it and moved
to the middle of the beams around it. The beams farther than the break's reach
(half its width plus a spacing) from it fall into groups, and each group that
leads away from the path is a break of its own (`_leads_away`): it reaches
far past the reach (MIN_BRANCH_SPACINGS spacings, or its reach), or it is
several spacings long and its distance from the path grows along it at
MIN_BRANCH_ANGLE_RAD or more, which a ragged edge beside the path (mixed
pixels, noise) does not. A branch is traced the same way and joined to the
path it branches from at the junction node, where its own line, continued,
meets that path (a branch leaving at 20 degrees starts several spacings back
from where its beams leave its parent's reach). Of the three arms that meet at
a node, the two that run on most nearly straight become one break and the
third the branch; two branches of one path whose nodes coincide and which run
on straight through it are one break crossing the path (an X is two breaks,
not four arms). Finally a path is cut where it turns by more than MAX_TURN_RAD
within its smoothing window: there the geodesic ran from one break into
another that meets it.

`kept_spans` says which stretch of each path its own beams may be measured
along: not the ends inside another path's reach where that one runs on (a
branch's root lies in its parent's mouth).

Measuring across a path is `profile.py`'s job. Geometry only: loops over paths
(a handful) and centring rounds, never over points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import Delaunay, QhullError, cKDTree

from crackwatch.drivers.arrays import FloatArray, IntArray

# A group of beams is a branch when it reaches this many point spacings (or
# its reach) beyond the reach: a noise spike or a ragged edge is a spacing or two.
MIN_BRANCH_SPACINGS = 4.0
# ...or when it is that long and leads away from the path at this angle or more
# (half the shallowest branch angle the simulator's scenes hold, 20 degrees): a
# ragged edge runs beside the path, its distance from it the same all along.
MIN_BRANCH_ANGLE_RAD = np.deg2rad(10.0)
# A branch's line is continued to its parent over at most this many times the
# gap between its first beams and the parent: where a branch leading away at
# MIN_BRANCH_ANGLE_RAD meets it.
MAX_NODE_REACH = 1.0 / np.sin(MIN_BRANCH_ANGLE_RAD)
# Paths are smoothed over this many spacings (or the break's width, if wider).
SMOOTH_SPACINGS = 6.0
# Neighbouring beams on the plane: a diagonal of the grid, with slack for
# oblique incidence, which stretches the cells.
NEIGHBOUR_SPACINGS = 2.0
# The geodesic between a wide break's far corners runs across it; these many
# rounds move the path to the middle of the beams around it.
CENTRING_ROUNDS = 3
# A break does not turn by more than this within a smoothing window (the
# paper's deformed breaks kink by 10-20 degrees); a sharper turn is where the
# path runs from one break into another that meets it.
MAX_TURN_RAD = np.deg2rad(50.0)
# Branches of branches: depth of the recursion (a region is a small tree).
MAX_LEVELS = 3


def neighbour_graph(uv: FloatArray, spacing_m: float) -> sparse.csr_matrix:
    """Symmetric sparse graph of 2D points (n, 2): their Delaunay edges up to
    NEIGHBOUR_SPACINGS spacings long, plus the Euclidean minimum spanning tree's,
    so the fragments of one break are joined across their gaps by the shortest links."""
    n = len(uv)
    if n < 2:
        return sparse.csr_matrix((n, n))
    try:
        simplices = Delaunay(uv).simplices
        edges = np.vstack([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
    except (QhullError, ValueError):
        # Collinear (or too few) points: the chain in order along their line.
        centred = uv - uv.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        order = np.argsort(centred @ axis)
        edges = np.column_stack([order[:-1], order[1:]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    # A zero weight is no edge to csgraph: coincident mouths get a tiny one.
    weight = np.linalg.norm(uv[edges[:, 0]] - uv[edges[:, 1]], axis=1) + 1e-12
    full = sparse.coo_matrix((weight, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    tree = csgraph.minimum_spanning_tree(full)
    short = weight <= NEIGHBOUR_SPACINGS * spacing_m
    near = sparse.coo_matrix(
        (weight[short], (edges[short, 0], edges[short, 1])), shape=(n, n)
    ).tocsr()
    graph = near.maximum(tree)
    return graph.maximum(graph.T).tocsr()


def main_path(graph: sparse.csr_matrix) -> tuple[IntArray, FloatArray]:
    """The nodes along the longest geodesic of a connected graph and their distance
    from its first end: every node on a shortest path between the two nodes farthest
    apart (a band, where a wide break offers several), ordered along it."""
    n = graph.shape[0]
    if n == 1:
        return np.zeros(1, dtype=np.intp), np.zeros(1)
    d0 = csgraph.shortest_path(graph, directed=False, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1.0)))
    da = csgraph.shortest_path(graph, directed=False, indices=a)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1.0)))
    db = csgraph.shortest_path(graph, directed=False, indices=b)
    on_path = np.flatnonzero(da + db <= da[b] * (1 + 1e-9) + 1e-12)
    order = np.argsort(da[on_path], kind="stable")
    return on_path[order], da[on_path][order]


def smooth_path(uv: FloatArray, s: FloatArray, window_m: float, step_m: float) -> FloatArray:
    """A polyline through points `uv` at increasing distances `s` along a path, resampled
    every `step_m` and smoothed by a straight line fitted over `window_m` along it at
    each sample (a local linear fit, so the ends are not pulled inward as by a
    running mean)."""
    if len(uv) == 1 or s[-1] <= s[0]:
        return uv[:1].copy()
    grid = np.linspace(s[0], s[-1], max(2, int(np.ceil((s[-1] - s[0]) / step_m)) + 1))
    # The points of each step are averaged first: where a wide break offers
    # several at one distance, they lie across it, and interpolating between
    # them would zigzag from edge to edge.
    bins = np.clip(np.rint((s - s[0]) / (grid[1] - grid[0])).astype(np.intp), 0, len(grid) - 1)
    count = np.bincount(bins, minlength=len(grid))
    filled = count > 0
    mean = np.column_stack(
        [np.bincount(bins, uv[:, i], minlength=len(grid))[filled] / count[filled] for i in range(2)]
    )
    xy = np.column_stack([np.interp(grid, grid[filled], mean[:, i]) for i in range(2)])
    t = grid - grid[0]
    terms = np.column_stack([np.ones_like(t), t, t * t, xy, t[:, None] * xy])
    cumulative = np.vstack([np.zeros((1, terms.shape[1])), np.cumsum(terms, axis=0)])
    step = float(t[1] - t[0])
    width = min(len(t) - 1, 2 * max(1, round(window_m / 2 / max(step, 1e-12))))
    # Near an end the window slides rather than shrinks: the last stretch's line,
    # not the last (corner) beam, places the end.
    lo = np.clip(np.arange(len(t)) - width // 2, 0, len(t) - 1 - width)
    sums = cumulative[lo + width + 1] - cumulative[lo]
    n, s1, s2 = sums[:, 0:1], sums[:, 1:2], sums[:, 2:3]
    mean_t, mean_xy = s1 / n, sums[:, 3:5] / n
    var = s2 / n - mean_t**2
    cov = sums[:, 5:7] / n - mean_t * mean_xy
    slope = np.divide(cov, var, out=np.zeros_like(cov), where=var > 1e-18)
    return mean_xy + slope * (t[:, None] - mean_t)


def densify_uv(line: FloatArray, step_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Samples of a (k, 2) polyline every <= step_m: points, arc length, unit tangents."""
    if len(line) == 1:
        return line.copy(), np.zeros(1), np.array([[1.0, 0.0]])
    seg = np.diff(line, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 0
    seg, seg_len = seg[keep], seg_len[keep]
    starts = line[:-1][keep]
    if len(seg) == 0:
        return line[:1].copy(), np.zeros(1), np.array([[1.0, 0.0]])
    n_per = np.maximum(1, np.ceil(seg_len / step_m).astype(int))
    index = np.repeat(np.arange(len(seg)), n_per)
    k = np.arange(n_per.sum()) - np.repeat(np.cumsum(n_per) - n_per, n_per)
    t = k / n_per[index]
    points = np.vstack([starts[index] + t[:, None] * seg[index], line[-1:]])
    arc = np.concatenate([np.concatenate([[0.0], np.cumsum(seg_len)])[index] + t * seg_len[index],
                          [seg_len.sum()]])  # fmt: skip
    tangents = seg[np.append(index, len(seg) - 1)] / seg_len[np.append(index, len(seg) - 1), None]
    return points, arc, tangents


def distance_to(line: FloatArray, points: FloatArray, step_m: float) -> FloatArray:
    """(n,) distance of 2D points to a (k, 2) polyline (to within step_m / 2)."""
    dense, _, _ = densify_uv(line, step_m)
    return cKDTree(dense).query(points)[0]


def _reach_m(area_m2: FloatArray, length_m: float, spacing_m: float) -> float:
    """Half the break's width (its area over its length) plus a spacing."""
    return float(area_m2.sum()) / max(length_m, spacing_m) / 2 + spacing_m


def trace_paths(
    uv: FloatArray, area_m2: FloatArray, spacing_m: float, depth_m: FloatArray | None = None
) -> list[FloatArray]:
    """Centreline paths (each (k, 2), on the plane) of a region's beams at `uv` (n, 2)
    standing for plane areas `area_m2`, `depth_m` below it (None: all alike); the main
    path first, then its branches. A branch's path starts at its junction node on
    the path it branches from."""
    # What each beam holds of a break (its share of the section's integral)
    # weighs it in the line a short branch's few beams give its junction.
    weight = area_m2 if depth_m is None else area_m2 * np.maximum(depth_m, 0.0)
    traced: list[_Traced] = []
    queue: list[tuple[IntArray, int | None, int]] = [(np.arange(len(uv)), None, 0)]
    while queue:
        members, parent, level = queue.pop(0)
        pts = uv[members]
        graph = neighbour_graph(pts, spacing_m)
        path, reach, lag = _traced_path(pts, area_m2[members], graph, spacing_m)
        node = None
        if parent is not None:
            # Its beams start beyond the parent's reach, which the gap spans.
            gap = traced[parent].reach + reach + spacing_m
            beams = (pts, weight[members])
            path, foot = _joined(path, traced[parent].path, beams, gap, lag * spacing_m)
            if foot is not None:
                parent_path, path, swapped = _paired(traced[parent].path, path, foot, lag)
                if swapped:
                    # The parent's path ran round the corner into the branch: both
                    # are traced again from the beams nearest to each.
                    both = traced[parent].members
                    near_parent = distance_to(parent_path, uv[both], spacing_m / 2) <= (
                        distance_to(path, uv[both], spacing_m / 2)
                    )
                    own, members = both[near_parent], both[~near_parent]
                    if len(own) >= 2 and len(members) >= 2:
                        parent_path, reach_p, lag_p = _traced_path(
                            uv[own], area_m2[own], neighbour_graph(uv[own], spacing_m), spacing_m
                        )
                        traced[parent] = dataclasses.replace(
                            traced[parent], reach=reach_p, lag=lag_p
                        )
                        pts = uv[members]
                        graph = neighbour_graph(pts, spacing_m)
                        path, reach, lag = _traced_path(pts, area_m2[members], graph, spacing_m)
                        gap = reach_p + reach + spacing_m
                        beams = (pts, weight[members])
                        path, foot = _joined(path, parent_path, beams, gap, lag * spacing_m)
                traced[parent] = dataclasses.replace(traced[parent], path=parent_path)
                node = None if foot is None else path[0]
        traced.append(_Traced(path, reach, lag, parent, node, members))
        if level + 1 >= MAX_LEVELS:
            continue
        # Beams near any path traced so far are explained (after re-pairing at a
        # junction this break's own beams may lie on its parent).
        gap_m = np.min([distance_to(t.path, pts, spacing_m / 2) for t in traced], axis=0)
        far = gap_m > reach
        if far.sum() < 2:
            continue
        coo = graph.tocoo()
        keep = far[coo.row] & far[coo.col]
        sub = sparse.coo_matrix(
            (coo.data[keep], (coo.row[keep], coo.col[keep])), shape=graph.shape
        ).tocsr()
        _, labels = csgraph.connected_components(sub, directed=False)
        labels = np.where(far, labels, -1)
        for label in np.unique(labels[far]):
            branch = np.flatnonzero(labels == label)
            if _leads_away(pts[branch], gap_m[branch], reach, spacing_m):
                queue.append((members[branch], len(traced) - 1, level + 1))
    traced = _crossings_joined(traced)
    return [piece for t in traced for piece in split_at_turns(t.path, t.lag)]


@dataclass(frozen=True, eq=False)
class _Traced:
    """One traced path: its reach (half its width plus a spacing), smoothing lag in
    samples, the index of the path it branches from, its junction node there and
    the beams it was traced through (indices into the region's)."""

    path: FloatArray
    reach: float
    lag: int
    parent: int | None
    node: FloatArray | None
    members: IntArray


def _traced_path(
    pts: FloatArray, area_m2: FloatArray, graph: sparse.csr_matrix, spacing_m: float
) -> tuple[FloatArray, float, int]:
    """The smoothed, centred longest geodesic of a group's beams, its reach and lag."""
    nodes, along = main_path(graph)
    length = float(along[-1] - along[0])
    reach = _reach_m(area_m2, length, spacing_m)
    window = max(SMOOTH_SPACINGS * spacing_m, 2 * reach)
    lag = round(window / spacing_m)
    path = smooth_path(pts[nodes], along, window, spacing_m)
    for round_ in range(CENTRING_ROUNDS):
        # The first round gathers the whole break from a path along its
        # edge; later ones only the break's own beams (within half a spacing
        # of its edges), not the root of a branch beside it.
        near = 2 * reach if round_ == 0 else reach - spacing_m / 2
        path = _centred(path, pts, near, window, spacing_m)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        path = smooth_path(path, arc, window, spacing_m)
    return path, reach, lag


def _leads_away(pts: FloatArray, gap_m: FloatArray, reach_m: float, spacing_m: float) -> bool:
    """Whether beams `pts` (n, 2), `gap_m` from the paths traced so far and all beyond
    `reach_m`, are a break of their own (module docstring) rather than a ragged edge."""
    rise = float(gap_m.max()) - reach_m
    if rise >= max(MIN_BRANCH_SPACINGS * spacing_m, reach_m):
        return True
    if len(pts) < 3:
        return False
    centred = pts - pts.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    extent = float(np.ptp(centred @ axis))
    return (
        extent >= MIN_BRANCH_SPACINGS * spacing_m
        and rise >= 2 * spacing_m
        and float(np.ptp(gap_m)) >= extent * np.sin(MIN_BRANCH_ANGLE_RAD)
    )


def _crossings_joined(traced: list[_Traced]) -> list[_Traced]:
    """Pairs of branches of one path that meet it at one node and run on straight
    through it (within MAX_TURN_RAD) joined into one path: a break crossing it.
    Straightest pairs first; loops over branches (a handful)."""
    candidates = []
    for a, ta in enumerate(traced):
        for b in range(a + 1, len(traced)):
            tb = traced[b]
            if ta.node is None or tb.node is None or ta.parent != tb.parent:
                continue
            if np.linalg.norm(ta.node - tb.node) > ta.reach + tb.reach:
                continue
            lag = max(ta.lag, tb.lag)
            straight = float(-_heading(ta.path, lag) @ _heading(tb.path, lag))
            if straight >= np.cos(MAX_TURN_RAD):
                candidates.append((straight, a, b))
    used: set[int] = set()
    out = list(traced)
    for _, a, b in sorted(candidates, reverse=True):
        if a in used or b in used:
            continue
        used |= {a, b}
        ta, tb = traced[a], traced[b]
        out[a] = dataclasses.replace(
            ta,
            path=np.vstack([ta.path[::-1], tb.path]),
            reach=max(ta.reach, tb.reach),
            lag=max(ta.lag, tb.lag),
            node=None,
        )
    return [t for i, t in enumerate(out) if not (i in used and out[i] is traced[i])]


def _heading(arm: FloatArray, lag: int) -> FloatArray:
    """Unit direction from an arm's first sample to the one `lag` samples on."""
    step = arm[min(lag, len(arm) - 1)] - arm[0]
    return step / max(float(np.linalg.norm(step)), 1e-12)


def _centred(
    path: FloatArray, pts: FloatArray, reach_m: float, window_m: float, step_m: float
) -> FloatArray:
    """`path` moved across itself to the median offset of the points `pts` within
    `reach_m` of it over `window_m` along it (the median: a branch's root beside
    the path, a minority of the window's beams, does not pull it off its break)."""
    if len(path) < 2:
        return path
    dense, arc, tangents = densify_uv(path, step_m / 4)
    dist, j = cKDTree(dense).query(pts)
    near = dist <= reach_m
    rel = pts[near] - dense[j[near]]
    t = tangents[j[near]]
    u = arc[j[near]] + np.einsum("ij,ij->i", rel, t)
    v = rel[:, 1] * t[:, 0] - rel[:, 0] * t[:, 1]
    order = np.argsort(u)
    u, v = u[order], v[order]
    path_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    lo = np.searchsorted(u, path_arc - window_m / 2)
    hi = np.searchsorted(u, path_arc + window_m / 2)
    seen = hi > lo
    if not np.any(seen):
        return path
    # Each window's offsets as one padded row (NaN past its end): one nanmedian.
    index = lo[seen, None] + np.arange(int((hi - lo).max()))[None, :]
    rows = np.where(index < hi[seen, None], v[np.minimum(index, len(v) - 1)], np.nan)
    offset = np.interp(path_arc, path_arc[seen], np.nanmedian(rows, axis=1))
    path_t = np.gradient(path, path_arc, axis=0)
    path_t /= np.maximum(np.linalg.norm(path_t, axis=1, keepdims=True), 1e-12)
    return path + offset[:, None] * np.column_stack([-path_t[:, 1], path_t[:, 0]])


def split_at_turns(path: FloatArray, lag: int) -> list[FloatArray]:
    """`path` (k, 2), sampled evenly, cut where it turns by more than MAX_TURN_RAD
    between the chords `lag` samples before and after a sample: two breaks that
    meet, which the longest geodesic follows from one into the other."""
    lag = max(lag, 1)
    pieces, out = [path], []
    while pieces:
        piece = pieces.pop()
        if len(piece) < 2 * lag + 1:
            out.append(piece)
            continue
        before = piece[lag:-lag] - piece[: -2 * lag]
        after = piece[2 * lag :] - piece[lag:-lag]
        norms = np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1)
        cosine = np.einsum("ij,ij->i", before, after) / np.maximum(norms, 1e-18)
        worst = int(np.argmin(cosine))
        if cosine[worst] >= np.cos(MAX_TURN_RAD):
            out.append(piece)
            continue
        cut = worst + lag
        pieces += [piece[: cut + 1], piece[cut:]]
    return sorted(out, key=len, reverse=True)


def joined_across(
    paths: list[FloatArray], reaches_m: list[float], spacing_m: float
) -> list[FloatArray]:
    """Each (k, 2) path whose free end stops short of another path's side (a T
    whose stem's beams near the other break failed the detection, so that the two
    are separate regions) continued along its line to the node where it meets that
    path: within the two reaches and two spacings of it, the meeting point no
    farther than twice that. Ends already on another path (a node, a cut at a
    turn) are left as they are. Loops over pairs of paths (a handful)."""
    out = list(paths)
    for k, path in enumerate(paths):
        if len(path) < 2:
            continue
        sample_m = float(np.median(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        on = max(1, round(2 * SMOOTH_SPACINGS * spacing_m / max(sample_m, 1e-12)))
        for end in (0, -1):
            outward = path if end == 0 else path[::-1]
            direction = outward[0] - outward[min(on, len(outward) - 1)]
            direction = direction / max(float(np.linalg.norm(direction)), 1e-12)
            gaps = [
                float(cKDTree(other).query(outward[0])[0]) if j != k else np.inf
                for j, other in enumerate(paths)
            ]
            if min(gaps) <= spacing_m:
                continue
            hits = []
            for j, other in enumerate(paths):
                bound = reaches_m[j] + reaches_m[k] + 2 * spacing_m
                if gaps[j] > bound:
                    continue
                hit = _ray_hit(outward[0], direction, other, 2 * bound)
                if hit is not None:
                    hits.append((float(np.linalg.norm(hit - outward[0])), hit))
            if hits:
                node = min(hits, key=lambda h: h[0])[1]
                out[k] = np.vstack([node, out[k]]) if end == 0 else np.vstack([out[k], node])
    return out


def kept_spans(
    paths: list[FloatArray], reaches_m: list[float], step_m: float
) -> list[tuple[int, int] | None]:
    """Per (k, 2) path, the (first, last) sample indices of the stretch left once the
    ends that lie within another path's reach, where that one runs on past them,
    are cut off: a branch starts in its parent's mouth, and the beams there are the
    parent's. None where nothing is left (a spur inside its parent). An end shared
    with another path's end (a path cut at a turn) is kept. Loops over pairs of
    paths (a handful), never over points."""
    out: list[tuple[int, int] | None] = []
    for k, path in enumerate(paths):
        inside = np.zeros(len(path), dtype=bool)
        for j, other in enumerate(paths):
            if j == k or len(other) < 2:
                continue
            dense, arc, _ = densify_uv(other, step_m)
            d, i = cKDTree(dense).query(path)
            runs_on = (arc[i] > reaches_m[j]) & (arc[i] < arc[-1] - reaches_m[j])
            inside |= (d <= reaches_m[j]) & runs_on
        outside = np.flatnonzero(~inside)
        out.append((int(outside[0]), int(outside[-1])) if len(outside) else None)
    return out


def trimmed_at_junctions(
    paths: list[FloatArray], reaches_m: list[float], step_m: float
) -> list[FloatArray | None]:
    """Each (k, 2) path cut to its `kept_spans` stretch (None where nothing is left)."""
    return [
        None if span is None else path[span[0] : span[1] + 1]
        for path, span in zip(paths, kept_spans(paths, reaches_m, step_m), strict=True)
    ]


def _joined(
    path: FloatArray,
    parent: FloatArray,
    beams: tuple[FloatArray, FloatArray],
    gap_m: float,
    window_m: float,
) -> tuple[FloatArray, int | None]:
    """`path` (traced through `beams`, their points (n, 2) and weights) started at
    its junction node on the parent (the index of the parent's sample there
    returned), when one of its ends lies within `gap_m` of the parent (a branch
    starts in its parent's mouth); else `path` and None. The node is where its line,
    continued, meets the parent (`_node`); failing that, the parent's sample
    nearest to the end."""
    tree = cKDTree(parent)
    d, j = tree.query(path[[0, -1]])
    end = int(np.argmin(d))
    if d[end] > gap_m:
        return path, None
    outward = path if end == 0 else path[::-1]
    foot = int(j[end])
    hit, first = _node(outward, parent, beams, gap_m, window_m)
    if hit is None:
        return np.vstack([parent[foot][None, :], outward]), foot
    foot = int(tree.query(hit)[1])
    # From the node the path runs straight to where it was read from: nearer,
    # it ran along the far edge of the branch's first beams.
    sample_m = float(np.median(np.linalg.norm(np.diff(outward, axis=0), axis=1)))
    root = densify_uv(np.vstack([parent[foot], outward[first]]), max(sample_m, 1e-9))[0]
    return np.vstack([root[:-1], outward[first:]]), foot


def _node(
    outward: FloatArray,
    parent: FloatArray,
    beams: tuple[FloatArray, FloatArray],
    gap_m: float,
    window_m: float,
) -> tuple[FloatArray | None, int]:
    """Where a branch's line meets its parent: the path `outward` (from its end near
    the parent) continued from where it is clear of the parent by `gap_m`, over two
    windows on; a path never that clear (a short branch at a coarse step) by the line
    of its beams within two windows of its end. Nearer the parent, a shallow
    branch's first beams are those of its far edge, which leave the parent's reach
    first: its path runs shallower there than the branch. Returns the node (None
    where the line misses the parent) and the sample of `outward` it was read from."""
    tree = cKDTree(parent)
    gap = tree.query(outward)[0]
    clear = np.flatnonzero(gap >= gap_m)
    if len(clear) and len(outward) - clear[0] >= 2:
        first = int(clear[0])
        sample_m = float(np.median(np.linalg.norm(np.diff(outward, axis=0), axis=1)))
        on = first + max(1, round(2 * window_m / max(sample_m, 1e-12)))
        origin = outward[first]
        direction = origin - outward[min(on, len(outward) - 1)]
        origin_gap = float(gap[first])
    else:
        first = 0
        pts, weight = beams
        near = np.linalg.norm(pts - outward[0], axis=1) <= 2 * window_m
        local, w = pts[near], weight[near]
        if len(local) < 3 or len(outward) < 2 or not w.sum() > 0:
            return None, first
        origin = (w[:, None] * local).sum(axis=0) / w.sum()
        rel = local - origin
        direction = np.linalg.eigh((w[:, None] * rel).T @ rel)[1][:, -1]
        if direction @ (outward[0] - outward[-1]) < 0:
            direction = -direction
        origin_gap = float(tree.query(origin)[0])
    norm = float(np.linalg.norm(direction))
    if norm == 0:
        return None, first
    return _ray_hit(origin, direction / norm, parent, MAX_NODE_REACH * origin_gap), first


def _ray_hit(
    origin: FloatArray, direction: FloatArray, polyline: FloatArray, limit_m: float
) -> FloatArray | None:
    """The nearest point within `limit_m` where the ray from `origin` along the unit
    `direction` crosses the (k, 2) polyline, or None. Vectorised over its segments."""
    if len(polyline) < 2:
        return None
    a, seg = polyline[:-1], np.diff(polyline, axis=0)
    rel = a - origin
    denom = direction[0] * seg[:, 1] - direction[1] * seg[:, 0]
    ok = np.abs(denom) > 1e-15
    safe = np.where(ok, denom, 1.0)
    t = (rel[:, 0] * seg[:, 1] - rel[:, 1] * seg[:, 0]) / safe
    u = (rel[:, 0] * direction[1] - rel[:, 1] * direction[0]) / safe
    hit = ok & (t >= 0) & (t <= limit_m) & (u >= 0) & (u <= 1)
    if not hit.any():
        return None
    return origin + float(t[hit].min()) * direction


def _paired(
    parent: FloatArray, branch: FloatArray, foot: int, lag: int
) -> tuple[FloatArray, FloatArray, bool]:
    """Of the three arms that meet at `parent[foot]` (the parent before and after
    it, and `branch`, which starts there), the two that run on most nearly
    straight make one break; the third is the branch. Returns (parent, branch,
    whether the arms changed roles)."""
    before, after = parent[: foot + 1][::-1], parent[foot:]
    if len(before) < 2 or len(after) < 2 or len(branch) < 2:
        return parent, branch, False
    h_before, h_after, h_branch = (_heading(arm, lag) for arm in (before, after, branch))
    # Straight through is headings opposite: -dot = 1.
    straight = (-h_before @ h_after, -h_before @ h_branch, -h_after @ h_branch)
    best = int(np.argmax(straight))
    if best == 1:
        return np.vstack([before[::-1], branch[1:]]), after, True
    if best == 2:
        return np.vstack([branch[::-1], after[1:]]), before, True
    return parent, branch, False
