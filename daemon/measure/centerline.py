"""Skeleton of a break region on the reference plane: its centreline paths, branches split.

A region (the beams of one break, or of breaks that meet) becomes a graph on
the plane: its beams' mouths joined by their short Delaunay edges (neighbours)
and by the Euclidean minimum spanning tree's (which bridges the gaps between
fragments of one break by the shortest links). The main centreline is the
longest geodesic of that graph: the band of nodes on a shortest path between
the two nodes farthest apart, smoothed by a local linear fit along it and moved
to the middle of the beams around it. The beams farther than the break's reach
(half its width plus a spacing) from it fall into groups, and each group that
leads away from the path far enough to be a break of its own
(MIN_BRANCH_SPACINGS spacings, or its reach, past the reach) is a branch,
traced the same way and joined to the path it branches from; of the three
arms that meet there, the two that run on most nearly straight become one
break and the third the branch. The other groups are the ragged edges of the
region (mixed pixels, noise), not breaks. Finally a path is cut where it turns
by more than MAX_TURN_RAD within its smoothing window: there the geodesic ran
from one break into another that meets it.

Measuring across a path is `profile.py`'s job. Geometry only: loops over paths
(a handful) and centring rounds, never over points.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import Delaunay, QhullError, cKDTree

from crackwatch.drivers.arrays import FloatArray, IntArray

# A group of beams is a branch when it reaches this many point spacings (or
# its reach) beyond the reach: a noise spike or a ragged edge is a spacing or two.
MIN_BRANCH_SPACINGS = 4.0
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


def trace_paths(uv: FloatArray, area_m2: FloatArray, spacing_m: float) -> list[FloatArray]:
    """Centreline paths (each (k, 2), on the plane) of a region's beams at `uv` (n, 2)
    standing for plane areas `area_m2`; the main path first, then its branches."""
    paths: list[FloatArray] = []
    lags: list[int] = []
    reaches: list[float] = []
    queue: list[tuple[IntArray, int | None, int]] = [(np.arange(len(uv)), None, 0)]
    while queue:
        members, parent, level = queue.pop(0)
        pts = uv[members]
        graph = neighbour_graph(pts, spacing_m)
        nodes, along = main_path(graph)
        length = float(along[-1] - along[0])
        reach = _reach_m(area_m2[members], length, spacing_m)
        window = max(SMOOTH_SPACINGS * spacing_m, 2 * reach)
        lag = round(window / spacing_m)
        path = smooth_path(pts[nodes], along, window, spacing_m)
        for round_ in range(CENTRING_ROUNDS):
            # The first round gathers the whole break from a path along its
            # edge; later ones only the break, not a branch beside it.
            path = _centred(path, pts, (2 if round_ == 0 else 1) * reach, window, spacing_m)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
            path = smooth_path(path, arc, window, spacing_m)
        if parent is not None:
            # Its beams start beyond the parent's reach, which the gap spans.
            path, foot = _joined(path, paths[parent], reaches[parent] + reach + spacing_m)
            if foot is not None:
                paths[parent], path = _paired(paths[parent], path, foot, lag)
        paths.append(path)
        lags.append(lag)
        reaches.append(reach)
        if level + 1 >= MAX_LEVELS:
            continue
        # Beams near any path traced so far are explained (after re-pairing at a
        # junction this break's own beams may lie on its parent).
        gap = np.min([distance_to(p, pts, spacing_m / 2) for p in paths], axis=0)
        far = gap > reach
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
            # A branch leads away from the path; a ragged edge runs beside it.
            if gap[branch].max() >= reach + max(MIN_BRANCH_SPACINGS * spacing_m, reach):
                queue.append((members[branch], len(paths) - 1, level + 1))
    return [piece for p, lag in zip(paths, lags, strict=True) for piece in split_at_turns(p, lag)]


def _centred(
    path: FloatArray, pts: FloatArray, reach_m: float, window_m: float, step_m: float
) -> FloatArray:
    """`path` moved across itself to the mean offset of the points `pts` within
    `reach_m` of it, averaged over `window_m` along it."""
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
    cumulative = np.concatenate([[0.0], np.cumsum(v)])
    path_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    lo = np.searchsorted(u, path_arc - window_m / 2)
    hi = np.searchsorted(u, path_arc + window_m / 2)
    count = hi - lo
    if not np.any(count > 0):
        return path
    mean = (cumulative[hi] - cumulative[lo]) / np.maximum(count, 1)
    offset = np.interp(path_arc, path_arc[count > 0], mean[count > 0])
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


def trimmed_at_junctions(
    paths: list[FloatArray], reaches_m: list[float], step_m: float
) -> list[FloatArray | None]:
    """Each (k, 2) path without the stretches at its ends that lie within another
    path's reach where that one runs on past them: a branch starts in its parent's
    mouth, and the beams there are the parent's. None where nothing is left (a spur
    inside its parent). An end shared with another path's end (a path cut at a
    turn) is kept. Loops over pairs of paths (a handful), never over points."""
    out: list[FloatArray | None] = []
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
        out.append(path[outside[0] : outside[-1] + 1] if len(outside) else None)
    return out


def _joined(path: FloatArray, parent: FloatArray, gap_m: float) -> tuple[FloatArray, int | None]:
    """`path` started at the parent's nearest sample (index returned), when one of its
    ends lies within `gap_m` of it (a branch starts in its parent's mouth); else
    `path` and None."""
    d, j = cKDTree(parent).query(path[[0, -1]])
    end = int(np.argmin(d))
    if d[end] > gap_m:
        return path, None
    outward = path if end == 0 else path[::-1]
    return np.vstack([parent[j[end]][None, :], outward]), int(j[end])


def _paired(
    parent: FloatArray, branch: FloatArray, foot: int, lag: int
) -> tuple[FloatArray, FloatArray]:
    """Of the three arms that meet at `parent[foot]` (the parent before and after
    it, and `branch`, which starts there), the two that run on most nearly
    straight make one break; the third is the branch. Returns (parent, branch)."""
    before, after = parent[: foot + 1][::-1], parent[foot:]
    if len(before) < 2 or len(after) < 2 or len(branch) < 2:
        return parent, branch

    def heading(arm: FloatArray) -> FloatArray:
        step = arm[min(lag, len(arm) - 1)] - arm[0]
        return step / max(float(np.linalg.norm(step)), 1e-12)

    h_before, h_after, h_branch = heading(before), heading(after), heading(branch)
    # Straight through is headings opposite: -dot = 1.
    straight = (-h_before @ h_after, -h_before @ h_branch, -h_after @ h_branch)
    best = int(np.argmax(straight))
    if best == 1:
        return np.vstack([before[::-1], branch[1:]]), after
    if best == 2:
        return np.vstack([branch[::-1], after[1:]]), before
    return parent, branch
