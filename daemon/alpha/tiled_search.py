"""Automatic alpha over tiles: the untiled engine's search, exactly, from per-tile radii.

Below a margin m, every global Delaunay tetrahedron with R <= m is owned, whole, by one
tile, so the three functions the search needs (per-point alphas, sorted radii, the sorted
weights of a minimum spanning forest of the face adjacency) are gathered from tiles: each
tile reports its owned radii and per-point minima, and its spanning forest reduced to the
supernodes that touch faces possibly shared with another tile; the parent matches those
faces and completes the forest (docs/tiling.md). The search itself is `search.first_fit`
over candidates <= m. If the answer is above m, a margin the caller gave is refused; a
margin guessed here (PROBE_FACTOR times the automatic alpha of the sparsest tile's core) is
doubled and the search repeated, at most MAX_MARGIN_DOUBLINGS times.

The paper's interval [0.6 r_min, 1.3 r_max] never binds for the default lam and mu (a
tetrahedron's R is at least its faces' r, so every finite R lies in it): other lam, mu and
`manifold=True` (a walk over whole meshes) are not offered over tiles.

What this module does not do: it does not build the mesh (`tiled` does, with the alpha
found here) and holds no tetrahedra in the parent: per point one float, per owned
tetrahedron with R <= m two floats (its radius and, at most, one forest weight).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components

from crackwatch.daemon.alpha.checks import AlphaOptions
from crackwatch.daemon.alpha.complex import alpha_complex
from crackwatch.daemon.alpha.components import spanning_forest
from crackwatch.daemon.alpha.delaunay import OPPOSITE, IndexArray
from crackwatch.daemon.alpha.runner import TileRunner
from crackwatch.daemon.alpha.search import (
    NotCovered,
    SearchStep,
    TooManyComponents,
    accept,
    allowed_outside,
    components_reason,
    first_fit,
    outside_reason,
)
from crackwatch.daemon.alpha.tiling import (
    TilePlan,
    TileSettings,
    deep_points,
    make_plan,
    proven_owned,
    stack,
    tile_delaunay,
    tile_jobs,
)
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError

# First margin over the probe tile's own automatic alpha: the whole cloud's alpha is
# usually a little larger (sparser places, components joined across tiles).
PROBE_FACTOR = 2.0

# Margin doublings before giving up: each costs one more pass over all tiles.
MAX_MARGIN_DOUBLINGS = 3


@dataclass(frozen=True, eq=False)
class SearchPiece:
    """One tile's share of the search, in region-local point indices."""

    point_ids: IndexArray
    point_alpha_m: FloatArray
    dropped: IndexArray
    radii_m: FloatArray
    forest_m: FloatArray
    n_super: int
    super_edges: IndexArray
    super_weights_m: FloatArray
    cross_faces: IndexArray
    cross_super: IndexArray
    cross_radius_m: FloatArray


@dataclass(frozen=True, eq=False)
class TiledSearch:
    """The whole cloud's search functions for alpha <= margin_m, gathered from tiles.

    Attributes:
        point_alpha_m: (n,) smallest alpha at which each point is inside; inf above margin.
        radii_m: sorted finite radii <= margin of the global Delaunay tetrahedra.
        forest_m: sorted edge weights <= margin of a global minimum spanning forest.
        margin_m: the margin the tiles used.
    """

    point_alpha_m: FloatArray
    radii_m: FloatArray
    forest_m: FloatArray
    margin_m: float

    @property
    def filtration_m(self) -> FloatArray:
        """Distinct radii <= margin: the candidates."""
        s = self.radii_m
        return s[np.r_[True, s[1:] != s[:-1]]] if s.size else s

    def n_components(self, alpha: float | FloatArray) -> npt.NDArray[np.intp]:
        """Face-connected components of the interior tetrahedra at each alpha <= margin."""
        a = np.asarray(alpha, dtype=np.float64)
        n_inner = np.searchsorted(self.radii_m, a, side="right")
        return n_inner - np.searchsorted(self.forest_m, a, side="right")

    def auto(self, max_components: int, max_outside: float) -> tuple[float, list[SearchStep]]:
        """`AlphaComplex.auto` (no manifold) over candidates <= margin.

        Raises:
            AboveMargin: the answer, if any, is above the margin.
        """
        allowed = allowed_outside(max_outside, self.point_alpha_m.size)
        cand = self.filtration_m
        try:
            found = first_fit(cand, self.point_alpha_m, allowed, self.n_components, max_components)
        except NotCovered:
            n_out = int(np.count_nonzero(self.point_alpha_m > self.margin_m))
            raise AboveMargin(f"at alpha = margin {outside_reason(n_out, allowed)}") from None
        except TooManyComponents as exc:
            reason = components_reason(int(exc.counts[-1]), max_components)
            raise AboveMargin(f"at alpha = margin {reason}") from None
        return accept(found, cand, self.point_alpha_m)


class AboveMargin(Exception):
    """The automatic alpha is not below the margin searched (message: why)."""


def tiled_auto_alpha(
    pts: FloatArray,
    runner: TileRunner,
    tiles: Any,
    backend: str,
    options: AlphaOptions,
) -> tuple[float, list[SearchStep], TiledSearch]:
    """The untiled engine's automatic alpha of validated points `pts`, found over tiles.

    Returns the alpha, the search steps (as `AlphaComplex.auto` gives them) and the
    gathered search functions. Tiles run on `runner`; `tiles` is "auto" or (nx, ny), the
    plan made for the margin; `backend` is concrete; `options.margin_m` bounds the search.

    Raises:
        GeometryError: the automatic alpha is above a `margin_m` the caller gave, or
            above the margin after MAX_MARGIN_DOUBLINGS doublings.
    """
    margin_m = options.margin_m
    margin = _probe_margin(pts, backend, options) if margin_m is None else float(margin_m)
    doublings = 0
    while True:
        plan = make_plan(pts, margin, tiles, None, options.max_tile_points, runner.n_workers)
        search = gather_search(pts, plan, backend, runner, options.qhull_options)
        try:
            alpha, steps = search.auto(options.max_components, options.max_outside)
        except AboveMargin as exc:
            if margin_m is not None:
                raise GeometryError(
                    f"tiled automatic alpha: the alpha is above margin_m = {margin} m"
                    f" ({exc}); give a larger margin_m"
                ) from None
            if doublings == MAX_MARGIN_DOUBLINGS:
                raise GeometryError(
                    f"tiled automatic alpha: no alpha up to the margin {margin} m"
                    f" ({MAX_MARGIN_DOUBLINGS} doublings of the first guess) passes: {exc}"
                ) from None
            margin, doublings = 2.0 * margin, doublings + 1
            continue
        return alpha, steps, search


def gather_search(
    pts: FloatArray,
    plan: TilePlan,
    backend: str,
    runner: TileRunner,
    qhull_options: str,
) -> TiledSearch:
    """Run the search task on every tile of `plan` (margin = plan.margin_m) and merge."""
    settings = TileSettings(plan.mean, plan.margin_m, plan.margin_m, backend, qhull_options)
    pieces = runner.run(search_task, tile_jobs(pts, plan), (settings,))
    return merge_search(pts.shape[0], plan.margin_m, pieces)


def _probe_margin(pts: FloatArray, backend: str, options: AlphaOptions) -> float:
    """PROBE_FACTOR x the untiled automatic alpha of the sparsest tile's core points."""
    n_tiles = max(1, math.ceil(pts.shape[0] / options.max_tile_points))
    # A nominal tiny margin: the plan's only use of it is the tiles' minimum thickness.
    plan = make_plan(pts, 1e-300, "auto", None, options.max_tile_points, n_tiles)
    centred = pts - plan.mean
    u, v = centred[:, plan.axes[0]], centred[:, plan.axes[1]]
    u_edges = np.clip(plan.u_edges, u.min(), u.max())
    v_edges = np.clip(plan.v_edges, v.min(), v.max())
    area = np.diff(u_edges)[:, None] * np.diff(v_edges, axis=1)
    i, j = np.unravel_index(int(np.argmax(area)), area.shape)
    core = (u >= plan.u_edges[i]) & (u < plan.u_edges[i + 1])
    core &= (v >= plan.v_edges[i, j]) & (v < plan.v_edges[i, j + 1])
    probe = pts[core]
    del centred, u, v, core
    try:
        cx = alpha_complex(probe, options.qhull_options, backend)
    except GeometryError as exc:
        raise GeometryError(
            f"tiled automatic alpha: cannot guess a margin from the sparsest tile ({exc});"
            " give margin_m"
        ) from None
    try:
        alpha, _ = cx.auto(max_components=options.max_components, max_outside=options.max_outside)
    except GeometryError:
        alpha = float(np.max(cx.point_alpha_m, where=np.isfinite(cx.point_alpha_m), initial=0.0))
    if not (np.isfinite(alpha) and alpha > 0):
        raise GeometryError("tiled automatic alpha: the probe tile gives no finite alpha")
    return PROBE_FACTOR * alpha


def search_task(
    tile_pts: FloatArray, bounds: FloatArray, axes: tuple[int, int], settings: TileSettings
) -> SearchPiece:
    """One tile's per-point alphas, radii and reduced spanning forest (docs/tiling.md)."""
    margin_m = settings.margin_m
    tri = tile_delaunay(tile_pts, settings)
    ids = np.flatnonzero(proven_owned(tri, bounds, axes, margin_m))
    n_owned = ids.size
    radius = tri.radius_m[ids]
    simplices = tri.simplices[ids]
    keep = tri.keep

    point_alpha = np.full(tri.sub.shape[0], np.inf)
    np.minimum.at(point_alpha, simplices.ravel(), np.repeat(radius, 4))
    used = np.flatnonzero(np.isfinite(point_alpha))

    # Neighbours as owned numbers; -1 for the hull, a non-owned or an unproven tetrahedron.
    local = np.full(tri.radius_m.size + 1, -1, dtype=np.intp)
    local[ids] = np.arange(n_owned)
    nb = local[tri.neighbors[ids]]  # a hull neighbour -1 reads local[-1] == -1
    del local
    u, k = np.nonzero(nb > np.arange(n_owned)[:, None])
    v = nb[u, k]
    forest_u, forest_v, forest_w = spanning_forest(n_owned, u, v, np.maximum(radius[u], radius[v]))
    del u, v, k

    t, k = np.nonzero(nb < 0)
    del nb
    faces = simplices[t[:, None], OPPOSITE[k]]
    may_cross = ~deep_points(tri.sub, bounds, axes, margin_m)[faces].any(axis=1)
    t, faces = t[may_cross], faces[may_cross]
    terminal = np.zeros(n_owned, dtype=bool)
    terminal[t] = True
    final_w, super_of, edges, weights = contract(n_owned, forest_u, forest_v, forest_w, terminal)
    return SearchPiece(
        point_ids=keep[used],
        point_alpha_m=point_alpha[used],
        dropped=tri.dropped,
        radii_m=np.sort(radius),
        forest_m=final_w,
        n_super=int(super_of.max(initial=-1)) + 1,
        super_edges=edges,
        super_weights_m=weights,
        cross_faces=keep[faces],
        cross_super=super_of[t],
        cross_radius_m=radius[t],
    )


def contract(
    n_nodes: int, u: IndexArray, v: IndexArray, w: FloatArray, terminal: BoolArray
) -> tuple[FloatArray, IndexArray, IndexArray, FloatArray]:
    """Contract the forest's terminal-free supernodes along their lightest edges.

    Returns the weights of the contracted edges (final forest weights), each node's
    supernode among those holding a terminal (-1 for the others), and the remaining
    forest edges between those supernodes with their weights. Edges are ordered by
    (weight, position) once, so a node's first edge in that order is its lightest and the
    edges chosen in one round form a forest. An edge between two terminal supernodes is
    never chosen again: it is set aside (by its nodes) and relabelled at the end.
    """
    order = np.argsort(w, kind="stable")
    u, v, w = u[order], v[order], w[order]
    node_u, node_v = u, v
    label = np.arange(n_nodes)
    term = terminal.copy()
    final: list[FloatArray] = []
    aside: list[tuple[IndexArray, IndexArray, FloatArray]] = []
    while u.size:
        both = term[u] & term[v]
        if both.any():
            aside.append((node_u[both], node_v[both], w[both]))
            free = ~both
            u, v, w, node_u, node_v = u[free], v[free], w[free], node_u[free], node_v[free]
            if not u.size:
                break
        ends = np.c_[u, v].ravel()
        loose = ~term[ends]
        position = np.repeat(np.arange(u.size), 2)[loose]
        _, first = np.unique(ends[loose], return_index=True)
        lightest = np.unique(position[first])
        final.append(w[lightest])
        n_super = term.size
        graph = csr_array(
            (np.ones(lightest.size), (u[lightest], v[lightest])), shape=(n_super, n_super)
        )
        n_new, merged = connected_components(graph, directed=False)
        term = np.bincount(merged, weights=term, minlength=n_new) > 0
        rest = np.ones(u.size, dtype=bool)
        rest[lightest] = False
        u, v, w = merged[u[rest]], merged[v[rest]], w[rest]
        node_u, node_v = node_u[rest], node_v[rest]
        label = merged[label]
    compact = np.full(term.size, -1, dtype=np.intp)
    compact[term] = np.arange(int(np.count_nonzero(term)))
    super_of = compact[label]
    a = np.concatenate([x for x, _, _ in aside]) if aside else np.empty(0, dtype=np.intp)
    b = np.concatenate([y for _, y, _ in aside]) if aside else np.empty(0, dtype=np.intp)
    kept_w = np.concatenate([z for _, _, z in aside]) if aside else np.empty(0)
    return (
        np.concatenate(final) if final else np.empty(0),
        super_of,
        np.c_[super_of[a], super_of[b]],
        kept_w,
    )


def merge_search(
    n: int, margin_m: float, pieces: Iterator[tuple[npt.NDArray[np.intp], SearchPiece]]
) -> TiledSearch:
    """Per-point alphas, radii and the spanning forest of the whole cloud from the tiles."""
    point_alpha = np.full(n, np.inf)
    radii: list[FloatArray] = []
    forest: list[FloatArray] = []
    dropped: list[IndexArray] = []
    super_edges: list[IndexArray] = []
    super_w: list[FloatArray] = []
    cross: list[IndexArray] = []
    cross_super: list[IndexArray] = []
    cross_r: list[FloatArray] = []
    offset = 0
    for idx, p in pieces:
        np.minimum.at(point_alpha, idx[p.point_ids], p.point_alpha_m)
        dropped.append(idx[p.dropped])
        radii.append(p.radii_m)
        forest.append(p.forest_m)
        super_edges.append(p.super_edges + offset)
        super_w.append(p.super_weights_m)
        cross.append(idx[p.cross_faces])
        cross_super.append(p.cross_super + offset)
        cross_r.append(p.cross_radius_m)
        offset += p.n_super
    drop = stack(dropped, 2)
    point_alpha[drop[:, 0]] = point_alpha[drop[:, 1]]

    faces = stack(cross, 3)
    s, r = np.concatenate(cross_super), np.concatenate(cross_r)
    order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
    faces, s, r = faces[order], s[order], r[order]
    pair = np.flatnonzero((faces[1:] == faces[:-1]).all(axis=1))
    a = np.r_[stack(super_edges, 2)[:, 0], s[pair]]
    b = np.r_[stack(super_edges, 2)[:, 1], s[pair + 1]]
    w = np.r_[np.concatenate(super_w), np.maximum(r[pair], r[pair + 1])]
    del faces, s, r, order, pair
    # Two tiles can share several faces between the same two supernodes: keep the lightest
    # (a sparse matrix would add them up).
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((w, hi, lo))
    lo, hi, w = lo[order], hi[order], w[order]
    first = np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])] & (lo != hi)
    _, _, top_w = spanning_forest(offset, lo[first], hi[first], w[first])
    forest.append(top_w)
    all_radii = np.concatenate(radii)
    all_radii.sort()
    all_forest = np.concatenate(forest)
    all_forest.sort()
    return TiledSearch(point_alpha, all_radii, all_forest, float(margin_m))
