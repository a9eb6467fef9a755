"""Automatic alpha over tiles: the untiled engine's search, exactly, from per-tile radii.

The untiled search (`reconstruct.AlphaComplex.auto`, without `manifold`) needs three
functions of alpha over the whole cloud's Delaunay tetrahedra: the per-point alphas (the
smallest R of a tetrahedron on each point), the sorted radii (the candidates, and
#{R <= alpha}), and the sorted edge weights of a minimum spanning forest of the face
adjacency weighted by max(R_u, R_v) (components(alpha) = #{R <= alpha} - #{forest edges
<= alpha}). Below a margin m all three come from tiles (module doc of `tiles`): every
global tetrahedron with R <= m is owned, whole, by exactly one tile.

- Per-point alphas: each tile reports, for every point of an owned tetrahedron with
  R <= m, the smallest such R; the parent takes the minimum over tiles. A per-point alpha
  <= m is then exact; one above m reads inf.
- Radii: each tile reports its owned radii <= m.
- Spanning forest, without sending the adjacency: two owned tetrahedra of one tile that
  share a face are neighbours in its triangulation (local edges); a face of an owned
  tetrahedron whose neighbour there is not owned, and with no vertex deeper than m in the
  core, may be shared with a tetrahedron owned by another tile (a cross face; a deeper
  vertex rules that out, see `tiles._deep_points`). Owned tetrahedra with a cross face are
  terminals. The tile takes the minimum spanning forest of its local edges (an edge
  outside it is the heaviest on a cycle, so outside the global forest too), then contracts
  Boruvka-style every supernode without a terminal along its lightest forest edge: all of
  its edges are local, so by the cut property that edge is in a global minimum spanning
  forest, and its weight is final. What is left, a small forest between supernodes that
  hold terminals, and the cross faces (keyed by their sorted input indices) go to the
  parent, which matches the cross faces (a face of two owned tetrahedra joins them at
  max(R)), takes the spanning forest of that small graph and adds its weights to the
  final ones. The multiset of forest weights is the untiled one, so the component count
  agrees at every alpha <= m.

The search itself is the untiled one over candidates <= m. If the answer is above m (more
points outside than allowed at m, or too many components at every candidate <= m), a
margin the caller gave is refused with a GeometryError, and a margin chosen here is
doubled and the search repeated (at most MAX_MARGIN_DOUBLINGS times). The first margin is
PROBE_FACTOR times the automatic alpha of one tile's core alone (the sparsest one).

The paper's interval [0.6 r_min, 1.3 r_max] never binds for the default lam and mu (a
tetrahedron's R is at least its faces' r, so every finite R lies in it); `lam` and `mu`
are therefore not parameters here, and `manifold=True` (a walk over whole meshes) is not
offered.

What this module does not do: it does not build the mesh (`tiles.tiled_alpha_shape` does,
with the alpha found here) and holds no tetrahedra in the parent: per point one float,
per owned tetrahedron with R <= m two floats (its radius and, at most, one forest weight).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from crackwatch.daemon.delaunay import DEFAULT_QHULL_OPTIONS, IndexArray, resolve_backend
from crackwatch.daemon.reconstruct import (
    SearchStep,
    _accepted_reason,
    _allowed_outside,
    _components_reason,
    _outside_reason,
    alpha_complex,
)
from crackwatch.daemon.tiles import (
    DEFAULT_MAX_TILE_POINTS,
    TilePlan,
    TileRunner,
    _deep_points,
    _plan,
    _proven_owned,
    _stack,
    _tile_delaunay,
    _tile_jobs,
)
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

__all__ = ["MAX_MARGIN_DOUBLINGS", "PROBE_FACTOR", "TiledSearch", "tiled_auto_alpha"]


# First margin over the probe tile's own automatic alpha: the whole cloud's alpha is
# usually a little larger (sparser places, components joined across tiles).
PROBE_FACTOR = 2.0

# Margin doublings before giving up: each costs one more pass over all tiles.
MAX_MARGIN_DOUBLINGS = 3

# Face k of a sorted tetrahedron (v0 < v1 < v2 < v3) is the sorted triple without v_k.
_OPPOSITE = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], dtype=np.intp)


@dataclass(frozen=True, eq=False)
class _SearchPiece:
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
            _AboveMargin: the answer, if any, is above the margin.
        """
        n = self.point_alpha_m.size
        allowed = _allowed_outside(max_outside, n)
        cover = float(np.partition(self.point_alpha_m, n - 1 - allowed)[n - 1 - allowed])
        if not cover <= self.margin_m:
            n_out = int(np.count_nonzero(self.point_alpha_m > self.margin_m))
            raise _AboveMargin(f"at alpha = margin {_outside_reason(n_out, allowed)}")
        cand = self.filtration_m
        steps: list[SearchStep] = []
        start = int(np.searchsorted(cand, cover, side="left"))
        if start > 0:
            below = float(cand[start - 1])
            n_out = int(np.count_nonzero(self.point_alpha_m > below))
            steps.append(SearchStep(below, False, _outside_reason(n_out, allowed)))
        comp = self.n_components(cand[start:])
        fits = comp <= max_components
        if not fits.any():
            raise _AboveMargin(
                f"at alpha = margin {_components_reason(int(comp[-1]), max_components)}"
            )
        first = int(np.argmax(fits))
        if first > 0:
            steps.append(
                SearchStep(
                    float(cand[start + first - 1]),
                    False,
                    _components_reason(int(comp[first - 1]), max_components),
                )
            )
        alpha = float(cand[start + first])
        n_out = int(np.count_nonzero(self.point_alpha_m > alpha))
        steps.append(SearchStep(alpha, True, _accepted_reason(n_out, int(comp[first]), False)))
        return alpha, steps


class _AboveMargin(Exception):
    """The automatic alpha is not below the margin searched (message: why)."""


def tiled_auto_alpha(
    pts: FloatArray,
    runner: TileRunner | None = None,
    *,
    tiles: Any = "auto",
    margin_m: float | None = None,
    backend: str = "auto",
    max_tile_points: int = DEFAULT_MAX_TILE_POINTS,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
    max_components: int = 1,
    max_outside: float = 0.0,
) -> tuple[float, list[SearchStep], TiledSearch]:
    """The untiled engine's automatic alpha of validated points `pts`, found over tiles.

    Returns the alpha, the search steps (as `AlphaComplex.auto` gives them) and the
    gathered search functions. Tiles run on `runner` (None: in this process); `tiles` is
    "auto" or (nx, ny), the plan made for the margin. Called by
    `tiles.tiled_alpha_shape(points, "auto")`, which validates.

    Raises:
        GeometryError: the automatic alpha is above a `margin_m` the caller gave, or
            above the margin after MAX_MARGIN_DOUBLINGS doublings.
    """
    chosen = resolve_backend(backend)
    runner = TileRunner(1) if runner is None else runner
    margin = (
        _probe_margin(pts, chosen, max_tile_points, max_components, max_outside, qhull_options)
        if margin_m is None
        else margin_m
    )
    doublings = 0
    while True:
        plan = _plan(pts, margin, tiles, None, max_tile_points, runner.n_workers)
        search = gather_search(pts, plan, chosen, runner, qhull_options)
        try:
            alpha, steps = search.auto(max_components, max_outside)
        except _AboveMargin as exc:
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
    runner: TileRunner | None = None,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
) -> TiledSearch:
    """Run the search task on every tile of `plan` (margin = plan.margin_m) and merge."""
    args = (plan.mean, plan.margin_m, backend, qhull_options)
    runner = TileRunner(1) if runner is None else runner
    pieces = runner.run(_search_task, _tile_jobs(pts, plan), args)
    return _merge_search(pts.shape[0], plan.margin_m, pieces)


def _probe_margin(
    pts: FloatArray,
    backend: str,
    max_tile_points: int,
    max_components: int,
    max_outside: float,
    qhull_options: str,
) -> float:
    """PROBE_FACTOR x the untiled automatic alpha of the sparsest tile's core points."""
    n_tiles = max(1, math.ceil(pts.shape[0] / max_tile_points))
    # A nominal tiny margin: the plan's only use of it is the tiles' minimum thickness.
    plan = _plan(pts, 1e-300, "auto", None, max_tile_points, n_tiles)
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
        cx = alpha_complex(probe, qhull_options, backend)
    except GeometryError as exc:
        raise GeometryError(
            f"tiled automatic alpha: cannot guess a margin from the sparsest tile ({exc});"
            " give margin_m"
        ) from None
    try:
        alpha, _ = cx.auto(max_components=max_components, max_outside=max_outside)
    except GeometryError:
        alpha = float(np.max(cx.point_alpha_m, where=np.isfinite(cx.point_alpha_m), initial=0.0))
    if not (np.isfinite(alpha) and alpha > 0):
        raise GeometryError("tiled automatic alpha: the probe tile gives no finite alpha")
    return PROBE_FACTOR * alpha


def _search_task(
    tile_pts: FloatArray,
    bounds: FloatArray,
    axes: tuple[int, int],
    mean: FloatArray,
    margin_m: float,
    backend: str,
    qhull_options: str,
) -> _SearchPiece:
    """One tile's per-point alphas, radii and reduced spanning forest (module doc)."""
    tri = _tile_delaunay(tile_pts, mean, backend, qhull_options)
    ids = np.flatnonzero(_proven_owned(tri, bounds, axes, margin_m))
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
    forest_u, forest_v, forest_w = _spanning_forest(n_owned, u, v, np.maximum(radius[u], radius[v]))
    del u, v, k

    t, k = np.nonzero(nb < 0)
    del nb
    faces = simplices[t[:, None], _OPPOSITE[k]]
    may_cross = ~_deep_points(tri.sub, bounds, axes, margin_m)[faces].any(axis=1)
    t, faces = t[may_cross], faces[may_cross]
    terminal = np.zeros(n_owned, dtype=bool)
    terminal[t] = True
    final_w, super_of, edges, weights = _contract(n_owned, forest_u, forest_v, forest_w, terminal)
    return _SearchPiece(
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


def _spanning_forest(
    n_nodes: int, u: IndexArray, v: IndexArray, w: FloatArray
) -> tuple[IndexArray, IndexArray, FloatArray]:
    """Edges (u, v, w) of a minimum spanning forest of the graph; w > 0."""
    if u.size == 0:
        return u, v, w
    graph = csr_array((w, (u, v)), shape=(n_nodes, n_nodes))
    forest = minimum_spanning_tree(graph, overwrite=True).tocoo()
    return forest.row.astype(np.intp), forest.col.astype(np.intp), forest.data


def _contract(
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


def _merge_search(
    n: int, margin_m: float, pieces: Iterator[tuple[npt.NDArray[np.intp], _SearchPiece]]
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
    drop = _stack(dropped, 2)
    point_alpha[drop[:, 0]] = point_alpha[drop[:, 1]]

    faces = _stack(cross, 3)
    s, r = np.concatenate(cross_super), np.concatenate(cross_r)
    order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
    faces, s, r = faces[order], s[order], r[order]
    pair = np.flatnonzero((faces[1:] == faces[:-1]).all(axis=1))
    a = np.r_[_stack(super_edges, 2)[:, 0], s[pair]]
    b = np.r_[_stack(super_edges, 2)[:, 1], s[pair + 1]]
    w = np.r_[np.concatenate(super_w), np.maximum(r[pair], r[pair + 1])]
    del faces, s, r, order, pair
    # Two tiles can share several faces between the same two supernodes: keep the lightest
    # (a sparse matrix would add them up).
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((w, hi, lo))
    lo, hi, w = lo[order], hi[order], w[order]
    first = np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])] & (lo != hi)
    _, _, top_w = _spanning_forest(offset, lo[first], hi[first], w[first])
    forest.append(top_w)
    all_radii = np.concatenate(radii)
    all_radii.sort()
    all_forest = np.concatenate(forest)
    all_forest.sort()
    return TiledSearch(point_alpha, all_radii, all_forest, float(margin_m))


def check_search_options(max_components: Any, max_outside: Any) -> None:
    """The untiled engine's checks of the search options, with the tiled function's name."""
    if isinstance(max_components, bool) or not isinstance(max_components, int | np.integer):
        raise InputError(
            f"tiled_alpha_shape: max_components must be an integer, got {max_components!r}"
        )
    if max_components < 1:
        raise InputError(f"tiled_alpha_shape: max_components must be >= 1, got {max_components}")
    if not (isinstance(max_outside, int | float) and 0.0 <= max_outside < 1.0):
        raise InputError(
            f"tiled_alpha_shape: max_outside must be a fraction in [0, 1), got {max_outside!r}"
        )
