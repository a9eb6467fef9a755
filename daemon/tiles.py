"""Exact alpha shapes by tiles: the untiled engine's faces from bounded, parallel Delaunays.

Why it is exact (issue 9): the cloud is cut into tiles over its two widest coordinate axes;
each tile triangulates its core plus every point within a margin m >= alpha around it. A
tetrahedron of the tile's triangulation with R <= alpha whose circumcentre lies in the core
has its closed circumball inside the tile's region, which holds every point of the cloud
there, so it is a tetrahedron of the whole cloud's Delaunay triangulation; conversely each
such global tetrahedron appears in the tile owning its circumcentre. So the interior
tetrahedra, and the boundary faces (faces of exactly one interior tetrahedron), are those
of `crackwatch.daemon.reconstruct.alpha_shape` on the same points and alpha.

Rules, stated once:

- Ownership: tile (i, j) owns a circumcentre (cu, cv) with u_i <= cu < u_{i+1} and
  v_ij <= cv < v_i(j+1) (half-open); the outer edges are -inf and +inf, so the cores
  partition the whole plane (and cover the bounding box grown by alpha). A circumcentre
  exactly on a border belongs to the upper tile.
- Bit-identical centres: every tile computes a tetrahedron's R and circumcentre from the
  same float64 coordinates (input minus the cloud's mean, as the untiled engine) with its
  vertices in ascending input order, so a tetrahedron has the same R and centre in every
  tile that holds it: one owner, no duplicates to remove, the same interior verdict.
  R is computed with the engine's own formula (`reconstruct._radii`): bit-identical to the
  untiled CGAL path, which also sorts vertices; the untiled Qhull path takes Qhull's vertex
  order, so a tetrahedron with R within float64 round-off (~1e-16 relative) of alpha could
  be classified differently there.
- Margin: `margin_m` defaults to alpha; a margin below alpha raises InputError (it is not
  grown silently: a user-set margin is a memory budget). Points are selected into a
  tile's region with a slack of 0.1% of the margin, since extra points never change the
  owned tetrahedra and the slack absorbs round-off of the circumcentres.
- Exact duplicates: each tile keeps the lowest input index of a group of identical points
  (identical points always fall in the same tiles); the others stay unreferenced vertices
  counted inside through the kept one. The untiled engine keeps whichever copy its
  triangulator keeps, so with duplicates the face sets agree after mapping every vertex to
  its group's lowest index.
- Cospherical points: the Delaunay triangulation is then not unique. CGAL's (symbolic
  perturbation) depends on the point set only, so CGAL tiles reproduce the untiled CGAL
  faces even on exact lattices. Qhull's depends on its insertion order: a degenerate cell
  with R <= alpha may be triangulated differently in a tile than in the whole cloud
  (another valid triangulation of the cell's flat facets), and a cell cut by a tile border
  could be triangulated inconsistently by its two tiles. Jittered (real) scans have no such
  cells; use the CGAL backend for exact lattices.

Boundary faces without a global merge of tetrahedra: a tile emits each face of an owned
interior tetrahedron whose neighbour in the tile's triangulation is not an owned interior
one. If a vertex of that face lies deeper than alpha inside the core, no other tile can own
a tetrahedron on that face (its circumball would reach that vertex), so the face is
boundary; the few others ("border faces") are matched across tiles: a face emitted once is
boundary, twice is interior. The parent never holds the tetrahedra, only faces, streamed
into the mesh's one int64 array. Non-manifold edges likewise: every mesh face on a vertex
deeper than alpha in a core is emitted by that tile, so an edge with such an end is counted
there, and only the edges near borders go to the parent.

Automatic alpha is `tiles_alpha` (the same search over per-tile radii); this module runs
its passes. Tiles are processed in this process, in a local process pool or on a Dask
cluster (`dask.distributed` is an optional import).

What this module does not do: `AlphaShape.interval` / `n_tetrahedra` are the tiles' (see
`tiled_alpha_shape`); the parent still holds O(n) data (the points, the mesh's faces, the
vertex index), so its memory grows with the scan while the workers' stays flat.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.delaunay import (
    DEFAULT_QHULL_OPTIONS,
    IndexArray,
    resolve_backend,
    tetrahedralize,
)
from crackwatch.daemon.pages import with_small_pages
from crackwatch.daemon.reconstruct import (
    _FACES_BY_SIGN,
    CHUNK_SIMPLICES,
    PLANAR_REL,
    AlphaShape,
    _cross,
    _dot,
    _norm2,
    _radii,
    flatness,
)
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

__all__ = [
    "DEFAULT_MAX_TILE_POINTS",
    "TILED_ABOVE_POINTS",
    "TilePlan",
    "TileRunner",
    "dask_client",
    "owner_tiles",
    "plan_tiles",
    "tile_runner",
    "tiled_alpha_shape",
]


# Core points per tile for tiles="auto": a worker then peaks near 210 MB (Qhull), and at 1M
# points 50k tiles ran 8% faster than 100k ones (smaller Delaunays, ~9% margin points).
DEFAULT_MAX_TILE_POINTS = 50_000

# Points above which the pipeline tiles a scan even unasked: the untiled engine then needs
# more than about 4 GB (2.2 GB at 1M points, growing faster than the count).
TILED_ABOVE_POINTS = 2_000_000

# Region slack relative to the margin; see the module doc.
SELECT_SLACK = 1e-3

# Points per block in the parent's whole-cloud passes (validation): bounds temporaries to
# tens of MB whatever the size of the scan.
CHUNK_POINTS = 1_048_576

# Tiles in flight per worker: enough to keep workers busy while bounding the parent's
# memory to a few tiles' arrays instead of all of them.
IN_FLIGHT_PER_WORKER = 2

# Seconds to wait for a Dask scheduler before calling its address bad.
DASK_CONNECT_TIMEOUT_S = 10.0

ResultT = TypeVar("ResultT")


@dataclass(frozen=True, eq=False)
class TilePlan:
    """How a cloud is cut into tiles.

    Attributes:
        axes: the two coordinate axes (0 x, 1 y, 2 z) the tiles are laid over.
        mean: (3,) the cloud's mean: every tile works on input minus this, like the engine.
        u_edges: (nx + 1,) strip edges along axes[0], centred metres, -inf and +inf at ends.
        v_edges: (nx, ny + 1) tile edges along axes[1] within each strip, same convention.
        alpha: metres. margin_m: metres, >= alpha.
    """

    axes: tuple[int, int]
    mean: FloatArray
    u_edges: FloatArray
    v_edges: FloatArray
    alpha: float
    margin_m: float

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny): strips along axes[0], tiles per strip along axes[1]."""
        return (self.v_edges.shape[0], self.v_edges.shape[1] - 1)


@dataclass(frozen=True, eq=False)
class _TileResult:
    """A tile's contribution in tile-local point indices (its region's points, ascending)."""

    faces: IndexArray
    border_faces: IndexArray
    shallow_edges: IndexArray
    n_nonmanifold_deep: int
    inside: IndexArray
    dropped: IndexArray
    n_interior: int
    n_proven: int
    r_min_m: float
    r_max_m: float


def plan_tiles(
    points: npt.ArrayLike,
    alpha: float,
    tiles: Literal["auto"] | tuple[int, int] = "auto",
    *,
    margin_m: float | None = None,
    max_tile_points: int = DEFAULT_MAX_TILE_POINTS,
    min_tiles: int = 1,
) -> TilePlan:
    """The tiling of `points` ((n, 3), metres) for `alpha`.

    The strip edges are point coordinates at equal-count quantiles along the widest axis,
    the tile edges within each strip likewise along the second widest, so tiles hold equal
    numbers of core points whatever the density (an oblique panel too). "auto" picks
    max(ceil(n / max_tile_points), min_tiles) tiles, split between the axes in proportion
    to the extents, never thinner than two margins.

    Raises:
        InputError: bad alpha, margin, tiles or max_tile_points.
        GeometryError: see `reconstruct.alpha_shape` (points validation).
    """
    return _plan(_validated_cloud(points), alpha, tiles, margin_m, max_tile_points, min_tiles)


def _plan(
    pts: FloatArray,
    alpha: float,
    tiles: Literal["auto"] | tuple[int, int],
    margin_m: float | None,
    max_tile_points: int,
    min_tiles: int,
) -> TilePlan:
    """`plan_tiles` on already validated points."""
    alpha = _checked_alpha(alpha)
    margin = alpha if margin_m is None else margin_m
    if isinstance(margin, bool) or not isinstance(margin, int | float | np.floating):
        raise InputError(f"tiled_alpha_shape: margin_m must be metres, got {margin!r}")
    if not (np.isfinite(margin) and margin >= alpha):
        raise InputError(
            f"tiled_alpha_shape: margin_m must be finite and >= alpha ({alpha} m), got {margin!r}"
        )
    if isinstance(max_tile_points, bool) or not isinstance(max_tile_points, int):
        raise InputError(
            f"tiled_alpha_shape: max_tile_points must be an int, got {max_tile_points!r}"
        )
    if max_tile_points < 4:
        raise InputError(f"tiled_alpha_shape: max_tile_points must be >= 4, got {max_tile_points}")
    mean = pts.mean(axis=0)
    extent = pts.max(axis=0) - pts.min(axis=0)
    order = np.argsort(-extent, kind="stable")
    axes = (int(order[0]), int(order[1]))
    du, dv = float(extent[axes[0]]), float(extent[axes[1]])
    if tiles == "auto":
        n_tiles = max(math.ceil(pts.shape[0] / max_tile_points), int(min_tiles), 1)
        nx = max(1, round(math.sqrt(n_tiles * du / max(dv, 1e-300))))
        nx = min(nx, n_tiles, max(1, int(du / (2.0 * float(margin)))))
        ny = min(max(1, math.ceil(n_tiles / nx)), max(1, int(dv / (2.0 * float(margin)))))
    else:
        if (
            not isinstance(tiles, tuple)
            or len(tiles) != 2
            or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in tiles)
        ):
            raise InputError(
                f"tiled_alpha_shape: tiles must be 'auto' or (nx, ny) positive ints, got {tiles!r}"
            )
        nx, ny = tiles
    # Only the two tiled coordinates, centred: a full centred copy would be (n, 3).
    u, v = pts[:, axes[0]] - mean[axes[0]], pts[:, axes[1]] - mean[axes[1]]
    u_edges = np.r_[-np.inf, _quantile_edges(u, nx), np.inf]
    v_edges = np.empty((nx, ny + 1))
    for i in range(nx):
        in_strip = v[_half_open(u, u_edges[i], u_edges[i + 1])]
        inner = _quantile_edges(in_strip, ny) if in_strip.size else np.zeros(ny - 1)
        v_edges[i] = np.r_[-np.inf, inner, np.inf]
    return TilePlan(axes, mean, u_edges, v_edges, alpha, float(margin))


def owner_tiles(plan: TilePlan, centres_m: FloatArray) -> npt.NDArray[np.intp]:
    """(k,) flat tile index (i * ny + j) owning each centred point (k, 3): the module's rule."""
    u, v = centres_m[:, plan.axes[0]], centres_m[:, plan.axes[1]]
    i = np.searchsorted(plan.u_edges, u, side="right") - 1
    j = np.empty_like(i)
    for s in range(plan.shape[0]):
        here = i == s
        j[here] = np.searchsorted(plan.v_edges[s], v[here], side="right") - 1
    return i * plan.shape[1] + j


@with_small_pages
def tiled_alpha_shape(
    points: npt.ArrayLike,
    alpha: float | Literal["auto"],
    *,
    tiles: Literal["auto"] | tuple[int, int] | TilePlan = "auto",
    margin_m: float | None = None,
    workers: int | None = None,
    dask_address: Any = None,
    backend: str = "auto",
    max_tile_points: int = DEFAULT_MAX_TILE_POINTS,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
    max_components: int = 1,
    max_outside: float = 0.0,
) -> AlphaShape:
    """The alpha shape of `points` at `alpha` (metres, or "auto"), computed tile by tile.

    The same object as `alpha_shape(points, alpha)`: mesh vertices are the input points in
    input order, faces outward, the same face set (module doc for the rules). `tiles` is
    "auto" (see `plan_tiles`), (nx, ny), or a `TilePlan` made for this alpha. Tiles run in
    this process (`workers=1`), in a process pool of `workers` (default os.cpu_count()), or,
    with `dask_address` (a scheduler address or a `distributed.Client`), on Dask. Pool
    workers start from a forkserver, which imports the caller's main module: a script
    calling this with workers > 1 needs the `if __name__ == "__main__":` guard.

    "auto" is the untiled engine's automatic alpha (`max_components`, `max_outside`; no
    `manifold`), found over tiles by `tiles_alpha.tiled_auto_alpha`: `margin_m`, if given,
    bounds the search (an alpha above it is refused), else it is guessed and grown. The
    mesh then costs a second pass over the tiles at the alpha found.

    Differences from the untiled result: `interval` is (0.6 r_min, 1.3 r_max) over the
    tiles' own triangulations (tile hulls have slivers as the cloud's hull has);
    `n_tetrahedra` counts the tetrahedra with R <= margin that the tiles prove to be
    Delaunay tetrahedra of the whole cloud, not all of them; `n_components` is None for a
    fixed alpha; for "auto" `search_interval` ends at the margin searched, not at the
    99th-percentile radius (which needs every radius).

    Raises:
        InputError: bad alpha, margin, tiles, workers, backend, search options; dask
            requested but not installed or its scheduler unreachable.
        GeometryError: see `reconstruct.alpha_shape`; for "auto" also when the alpha is
            above the margin (see `tiles_alpha`).
    """
    if isinstance(workers, bool) or not (workers is None or isinstance(workers, int)):
        raise InputError(f"tiled_alpha_shape: workers must be a positive int, got {workers!r}")
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"tiled_alpha_shape: workers must be >= 1, got {workers}")
    chosen = resolve_backend(backend)
    if isinstance(alpha, str) and alpha == "auto":
        return _tiled_auto_shape(
            points, tiles, margin_m, n_workers, dask_address, chosen, max_tile_points,
            qhull_options, max_components, max_outside,
        )  # fmt: skip
    if isinstance(tiles, TilePlan) and tiles.alpha != _checked_alpha(alpha):
        raise InputError(
            f"tiled_alpha_shape: the tile plan is for alpha {tiles.alpha} m, not {alpha} m"
        )
    with tile_runner(n_workers, dask_address) as runner:
        pts = _validated_cloud(points)
        plan = (
            tiles
            if isinstance(tiles, TilePlan)
            else _plan(pts, alpha, tiles, margin_m, max_tile_points, n_workers)
        )
        args = (plan.mean, plan.alpha, plan.margin_m, chosen, qhull_options)
        return _merge(pts, plan, runner.run(_tile_task, _tile_jobs(pts, plan), args), chosen)


def _tiled_auto_shape(
    points: npt.ArrayLike,
    tiles: Literal["auto"] | tuple[int, int] | TilePlan,
    margin_m: float | None,
    n_workers: int,
    dask_address: Any,
    backend: str,
    max_tile_points: int,
    qhull_options: str,
    max_components: int,
    max_outside: float,
) -> AlphaShape:
    """`tiled_alpha_shape` for "auto": the tiled search, then the shape at its alpha."""
    # Imported here: tiles_alpha builds on this module's tile machinery.
    from crackwatch.daemon.tiles_alpha import check_search_options, tiled_auto_alpha

    if isinstance(tiles, TilePlan):
        raise InputError("tiled_alpha_shape: a TilePlan is made for a fixed alpha, not 'auto'")
    check_search_options(max_components, max_outside)
    if margin_m is not None and not (
        isinstance(margin_m, int | float | np.floating)
        and not isinstance(margin_m, bool)
        and np.isfinite(margin_m)
        and margin_m > 0
    ):
        raise InputError(f"tiled_alpha_shape: margin_m must be positive metres, got {margin_m!r}")
    # One pool (or Dask connection) for both passes and any margin doublings.
    with tile_runner(n_workers, dask_address) as runner:
        pts = _validated_cloud(points)
        alpha, steps, search = tiled_auto_alpha(
            pts,
            runner,
            tiles=tiles,
            margin_m=None if margin_m is None else float(margin_m),
            backend=backend,
            max_tile_points=max_tile_points,
            qhull_options=qhull_options,
            max_components=int(max_components),
            max_outside=float(max_outside),
        )
        plan = _plan(pts, alpha, tiles, None, max_tile_points, n_workers)
        args = (plan.mean, plan.alpha, plan.margin_m, backend, qhull_options)
        shape = _merge(pts, plan, runner.run(_tile_task, _tile_jobs(pts, plan), args), backend)
    return dataclasses.replace(
        shape,
        search=steps,
        search_interval=(float(search.point_alpha_m.max()), search.margin_m),
        n_components=int(search.n_components(alpha)),
    )


Job = tuple[npt.NDArray[np.intp], FloatArray, FloatArray, tuple[int, int]]


def _tile_jobs(pts: FloatArray, plan: TilePlan) -> Iterator[Job]:
    """Per tile: the region's input indices (ascending), their points, core bounds, axes."""
    ax_u, ax_v = plan.axes
    mean_u, mean_v = plan.mean[ax_u], plan.mean[ax_v]
    sorted_u = pts[:, ax_u] - mean_u
    scale = max(float(np.abs(sorted_u).max()), float(np.abs(pts[:, ax_v] - mean_v).max()))
    reach = plan.margin_m * (1.0 + SELECT_SLACK) + 1e-12 * scale
    by_u = np.argsort(sorted_u, kind="stable").astype(_index_type(pts.shape[0]))
    sorted_u = sorted_u[by_u]
    nx, ny = plan.shape
    for i in range(nx):
        u_lo, u_hi = plan.u_edges[i], plan.u_edges[i + 1]
        a = np.searchsorted(sorted_u, u_lo - reach, side="left")
        b = np.searchsorted(sorted_u, u_hi + reach, side="right")
        strip = by_u[a:b]
        strip_v = pts[strip, ax_v] - mean_v
        for j in range(ny):
            v_lo, v_hi = plan.v_edges[i, j], plan.v_edges[i, j + 1]
            idx = np.sort(strip[(strip_v >= v_lo - reach) & (strip_v <= v_hi + reach)])
            yield idx, pts[idx], np.array([u_lo, u_hi, v_lo, v_hi]), plan.axes


@dataclass(frozen=True, eq=False)
class _TileDelaunay:
    """A tile region's Delaunay in region-local indices, every row sorted ascending.

    `sub` holds the region's distinct points (centred), `keep` their region indices;
    `dropped` (region point, region point it coincides with) pairs exact duplicates and
    the near duplicates the triangulator merged. Empty tetrahedra arrays for a region with
    fewer than 4 distinct points or a flat one (it owns no tetrahedron with finite R).
    """

    sub: FloatArray
    keep: IndexArray
    dropped: IndexArray
    simplices: IndexArray
    neighbors: IndexArray
    radius_m: FloatArray
    positive: BoolArray
    r_min_m: float
    r_max_m: float


def _tile_delaunay(
    tile_pts: FloatArray, mean: FloatArray, backend: str, qhull_options: str
) -> _TileDelaunay:
    """Triangulate a tile's region: duplicates folded, rows sorted, radii by the engine."""
    k = tile_pts.shape[0]
    # astype: an unpickled array carries a non-canonical float64 descriptor, which diode
    # rejects ("Unknown array dtype"); the copy gets numpy's own.
    centred = tile_pts.astype(np.float64) - mean
    _, first, inverse = np.unique(centred, axis=0, return_index=True, return_inverse=True)
    keep = np.sort(first)
    canonical = first[inverse.ravel()]
    dup = np.flatnonzero(canonical != np.arange(k))
    dropped = [np.c_[dup, canonical[dup]]]
    sub = centred[keep]
    sv = np.linalg.svd(sub - sub.mean(axis=0), compute_uv=False) if sub.shape[0] >= 4 else None
    if sv is None or sv[2] <= PLANAR_REL * sv[0]:
        no_tets = np.empty((0, 4), dtype=np.int32)
        return _TileDelaunay(
            sub, keep, _stack(dropped, 2), no_tets, no_tets, np.empty(0), np.empty(0, bool),
            np.inf, 0.0,
        )  # fmt: skip
    tet = tetrahedralize(sub, backend, qhull_options)
    simplices, neighbors = tet.simplices, tet.neighbors
    if tet.backend != "cgal":  # CGAL's rows come sorted; Qhull's do not
        perm = np.argsort(simplices, axis=1)
        simplices = np.take_along_axis(simplices, perm, axis=1)
        neighbors = np.take_along_axis(neighbors, perm, axis=1)
        del perm
    if tet.dropped.size:
        dropped.append(keep[tet.dropped])
    radius, positive, face_min, face_max = _radii(sub, simplices)
    finite = np.isfinite(radius)
    return _TileDelaunay(
        sub=sub,
        keep=keep,
        dropped=_stack(dropped, 2),
        simplices=simplices,
        neighbors=neighbors,
        radius_m=radius,
        positive=positive,
        r_min_m=float(min(radius.min(), face_min)),
        r_max_m=float(max(radius.max(where=finite, initial=0.0), face_max)),
    )


def _proven_owned(
    tri: _TileDelaunay, bounds: FloatArray, axes: tuple[int, int], margin_m: float
) -> BoolArray:
    """(m,) the tile's tetrahedra with R <= margin and their circumcentre in its core.

    These are tetrahedra of the whole cloud's Delaunay (module doc), each owned by one tile.
    """
    proven = np.flatnonzero(tri.radius_m <= margin_m)
    centre = _circumcentres(tri.sub, tri.simplices[proven])
    inside = _half_open(centre[:, axes[0]], bounds[0], bounds[1])
    inside &= _half_open(centre[:, axes[1]], bounds[2], bounds[3])
    owned = np.zeros(tri.radius_m.size, dtype=bool)
    owned[proven[inside]] = True
    return owned


def _deep_points(
    sub: FloatArray, bounds: FloatArray, axes: tuple[int, int], depth_m: float
) -> BoolArray:
    """(k,) points farther than depth_m (with the selection slack) inside the core.

    A tetrahedron owned by another tile with R <= depth_m has its circumcentre outside
    this core and its vertices within R of it, so none of them is such a point.
    """
    reach = depth_m * (1.0 + SELECT_SLACK)
    u, v = sub[:, axes[0]], sub[:, axes[1]]
    deep = (u > bounds[0] + reach) & (u < bounds[1] - reach)
    deep &= (v > bounds[2] + reach) & (v < bounds[3] - reach)
    return deep


@with_small_pages
def _tile_task(
    tile_pts: FloatArray,
    bounds: FloatArray,
    axes: tuple[int, int],
    mean: FloatArray,
    alpha: float,
    margin_m: float,
    backend: str,
    qhull_options: str,
) -> _TileResult:
    """One tile: Delaunay of its region, owned interior tetrahedra, their open faces."""
    tri = _tile_delaunay(tile_pts, mean, backend, qhull_options)
    proven = _proven_owned(tri, bounds, axes, margin_m)
    owned = proven & (tri.radius_m <= alpha)
    simplices, neighbors = tri.simplices, tri.neighbors
    # A hull face (nb == -1) reads owned[-1]: masked by nb < 0.
    open_side = ~owned[neighbors] | (neighbors < 0)
    open_side &= owned[:, None]
    t, local = np.nonzero(open_side)
    del open_side
    order = _FACES_BY_SIGN[(~tri.positive[t]).view(np.int8), local]
    faces = simplices[t[:, None], order]
    deep = _deep_points(tri.sub, bounds, axes, alpha)
    final = deep[faces].any(axis=1)
    # Every mesh face on a deep vertex is a final face of this tile (module doc), so an
    # edge with a deep end is counted here; the others are counted in the parent.
    edges = np.sort(faces[final][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    deep_edge = deep[edges].any(axis=1)
    used = np.zeros(tri.sub.shape[0], dtype=bool)
    used[simplices[owned].ravel()] = True
    keep = tri.keep
    index_type = _index_type(tile_pts.shape[0])
    return _TileResult(
        faces=keep[faces[final]].astype(index_type),
        border_faces=keep[faces[~final]].astype(index_type),
        shallow_edges=keep[edges[~deep_edge]].astype(index_type),
        n_nonmanifold_deep=_count_overused(_edge_keys(edges[deep_edge])),
        inside=keep[used].astype(index_type),
        dropped=tri.dropped.astype(index_type),
        n_interior=int(np.count_nonzero(owned)),
        n_proven=int(np.count_nonzero(proven)),
        r_min_m=tri.r_min_m,
        r_max_m=tri.r_max_m,
    )


def _merge(
    pts: FloatArray,
    plan: TilePlan,
    results: Iterator[tuple[npt.NDArray[np.intp], _TileResult]],
    backend: str,
) -> AlphaShape:
    """The mesh from the tiles' faces, streamed into one int64 array (trimesh's own type).

    The parent holds the faces once: no per-tile list to concatenate, no int32 stage
    to convert, and no edge table of the whole mesh (tiles count the non-manifold edges
    away from their borders).
    """
    n = pts.shape[0]
    faces = _GrowingRows(n // 2)
    border, shallow, dropped = [], [], []
    inside = np.zeros(n, dtype=bool)
    n_interior = n_proven = n_nonmanifold = 0
    r_min, r_max = np.inf, 0.0
    for idx, res in results:
        faces.append(idx[res.faces])
        border.append(idx[res.border_faces])
        shallow.append(idx[res.shallow_edges])
        dropped.append(idx[res.dropped])
        inside[idx[res.inside]] = True
        n_interior += res.n_interior
        n_proven += res.n_proven
        n_nonmanifold += res.n_nonmanifold_deep
        r_min, r_max = min(r_min, res.r_min_m), max(r_max, res.r_max_m)
    drop = _stack(dropped, 2)
    inside[drop[:, 0]] |= inside[drop[:, 1]]
    all_border = _stack(border, 3)
    if all_border.shape[0]:
        # An interior face between two tiles is emitted by both, a boundary face once.
        _, first, counts = np.unique(
            np.sort(all_border, axis=1), axis=0, return_index=True, return_counts=True
        )
        all_border = all_border[np.sort(first[counts == 1])]
        faces.append(all_border)
    border_edges = np.sort(all_border[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    shallow.append(border_edges)
    n_nonmanifold += _count_overused(_edge_keys(_stack(shallow, 2)))
    del border, shallow, all_border, border_edges
    mesh = trimesh.Trimesh(vertices=pts, faces=faces.rows(), process=False)
    return AlphaShape(
        mesh=mesh,
        alpha=plan.alpha,
        interval=(0.6 * r_min, 1.3 * r_max),
        search_interval=None,
        vertex_index=np.arange(n, dtype=np.intp),
        n_interior_tetrahedra=n_interior,
        n_tetrahedra=n_proven,
        n_components=None,
        n_points_outside=int(n - np.count_nonzero(inside)),
        n_nonmanifold_edges=n_nonmanifold,
        search=[],
        backend=backend,
    )


class _GrowingRows:
    """(k, 3) int64 rows appended in place; grows by realloc, which moves no pages."""

    def __init__(self, capacity: int) -> None:
        self._data = np.empty((max(capacity, 16), 3), dtype=np.int64)
        self._size = 0

    def append(self, rows: IndexArray) -> None:
        end = self._size + rows.shape[0]
        if end > self._data.shape[0]:
            # realloc of an mmapped block remaps it: no second copy is ever resident.
            self._data.resize((max(end, self._data.shape[0] * 3 // 2), 3), refcheck=False)
        self._data[self._size : end] = rows
        self._size = end

    def rows(self) -> npt.NDArray[np.int64]:
        """The rows appended, trimmed in place; the buffer is handed over."""
        self._data.resize((self._size, 3), refcheck=False)
        return self._data


def _edge_keys(edges: IndexArray) -> npt.NDArray[np.int64]:
    """(k,) one int64 per (k, 2) edge with sorted ends (indices below 2**31)."""
    e = edges.astype(np.int64)
    return (e[:, 0] << 32) | e[:, 1]


def _count_overused(keys: npt.NDArray[np.int64]) -> int:
    """Distinct keys present more than twice: edges shared by more than two faces."""
    if keys.size < 3:
        return 0
    keys = np.sort(keys)
    # In sorted order, a value used three or more times equals the one two places on.
    triple = keys[2:][keys[2:] == keys[:-2]]
    return int(np.count_nonzero(np.r_[True, triple[1:] != triple[:-1]])) if triple.size else 0


def _index_type(n: int) -> type[np.signedinteger[Any]]:
    """int32 for indices below 2**31 (half the memory), else intp."""
    return np.int32 if n < 2**31 else np.intp


@dataclass(frozen=True, eq=False)
class TileRunner:
    """Where tiles run: this process (`pool` and `client` None), a process pool, or Dask."""

    n_workers: int
    pool: ProcessPoolExecutor | None = None
    client: Any = None

    def run(
        self, task: Callable[..., ResultT], jobs: Iterator[Job], args: tuple[Any, ...]
    ) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
        """(region indices, task(points, bounds, axes, *args)) per tile, as they complete."""
        if self.client is not None:
            return _run_dask(task, jobs, args, self.client)
        if self.pool is None:
            return ((idx, task(p, bounds, axes, *args)) for idx, p, bounds, axes in jobs)
        return _run_pool(task, jobs, args, self.pool, self.n_workers)


@contextlib.contextmanager
def tile_runner(n_workers: int, dask_address: Any = None) -> Iterator[TileRunner]:
    """A `TileRunner` for `workers` / `dask_address` as `tiled_alpha_shape` takes them.

    The pool's workers are started at once (they import while the parent validates and
    plans) from a forkserver that has this package imported, so a worker starts with it.
    """
    if dask_address is not None:
        client, own = dask_client(dask_address)
        try:
            yield TileRunner(n_workers, client=client)
        finally:
            if own:
                client.close()
        return
    if n_workers == 1:
        yield TileRunner(1)
        return
    # forkserver, not fork: a forked worker would inherit (and keep resident) the parent's
    # whole cloud and any threads it runs; the server starts workers from a clean process.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["__main__", "crackwatch.daemon.tiles_alpha"])
    with ProcessPoolExecutor(max_workers=n_workers, mp_context=context) as pool:
        for _ in range(n_workers):
            pool.submit(int)
        yield TileRunner(n_workers, pool=pool)


def _run_pool(
    task: Callable[..., ResultT],
    jobs: Iterator[Job],
    args: tuple[Any, ...],
    pool: ProcessPoolExecutor,
    n_workers: int,
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """Tiles through a process pool, at most IN_FLIGHT_PER_WORKER per worker at a time."""
    limit = IN_FLIGHT_PER_WORKER * n_workers
    pending: dict[Future[ResultT], npt.NDArray[np.intp]] = {}
    for idx, tile_pts, bounds, axes in jobs:
        pending[pool.submit(task, tile_pts, bounds, axes, *args)] = idx
        while len(pending) >= limit:
            yield from _drain(pending)
    while pending:
        yield from _drain(pending)


def _drain(
    pending: dict[Future[ResultT], npt.NDArray[np.intp]],
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """The results of the futures done first, removed from `pending`."""
    done, _ = wait(pending, return_when=FIRST_COMPLETED)
    for fut in done:
        yield pending.pop(fut), fut.result()


def _run_dask(
    task: Callable[..., ResultT], jobs: Iterator[Job], args: tuple[Any, ...], client: Any
) -> Iterator[tuple[npt.NDArray[np.intp], ResultT]]:
    """Tiles on a Dask cluster: the same task function, futures bounded like the pool."""
    from distributed import as_completed

    limit = IN_FLIGHT_PER_WORKER * max(1, len(client.scheduler_info().get("workers", {})))
    indices: dict[Any, npt.NDArray[np.intp]] = {}
    queue = as_completed()
    for idx, tile_pts, bounds, axes in jobs:
        fut = client.submit(task, client.scatter(tile_pts), bounds, axes, *args, pure=False)
        indices[fut] = idx
        queue.add(fut)
        while len(indices) >= limit:
            done = next(queue)
            yield indices.pop(done), done.result()
    for done in queue:
        yield indices.pop(done), done.result()


def dask_client(address: Any) -> tuple[Any, bool]:
    """A `distributed.Client` for an address (or the client given) and whether we own it.

    Raises:
        InputError: dask.distributed is not installed, or no scheduler answers at the
            address within DASK_CONNECT_TIMEOUT_S.
    """
    try:
        from distributed import Client
    except ImportError as exc:
        raise InputError(
            "tiled_alpha_shape: dask_address needs dask.distributed"
            " (pip install 'dask[distributed]')"
        ) from exc
    if isinstance(address, Client):
        return address, False
    try:
        return Client(address, timeout=DASK_CONNECT_TIMEOUT_S), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"dask scheduler {address!r}: cannot connect ({detail})") from None


def _circumcentres(pts: FloatArray, simplices: IndexArray) -> FloatArray:
    """(k, 3) circumcentres, chunked like `reconstruct._radii` and in the same arithmetic."""
    out = np.empty((simplices.shape[0], 3))
    xyz = np.ascontiguousarray(pts.T)
    for start in range(0, simplices.shape[0], CHUNK_SIMPLICES):
        s = simplices[start : start + CHUNK_SIMPLICES].T
        p0 = [coord[s[0]] for coord in xyz]
        a, b, c = ([coord[s[j]] - o for coord, o in zip(xyz, p0, strict=True)] for j in (1, 2, 3))
        aa, bb, cc = _norm2(a), _norm2(b), _norm2(c)
        bxc, cxa, axb = _cross(b, c), _cross(c, a), _cross(a, b)
        twice_det = 2.0 * _dot(a, bxc)
        for j in range(3):
            num = aa * bxc[j] + bb * cxa[j] + cc * axb[j]
            out[start : start + s.shape[1], j] = p0[j] + num / twice_det
    return out


def _half_open(x: FloatArray, lo: float, hi: float) -> BoolArray:
    """lo <= x < hi: the ownership rule of the module doc."""
    return (x >= lo) & (x < hi)


def _quantile_edges(x: FloatArray, parts: int) -> FloatArray:
    """parts - 1 inner edges at equal-count quantiles; actual values of x, ascending."""
    if parts <= 1:
        return np.empty(0)
    return np.quantile(x, np.arange(1, parts) / parts, method="inverted_cdf")


def _stack(arrays: list[IndexArray], columns: int) -> IndexArray:
    """Row-wise concatenation, (0, columns) when nothing was collected."""
    arrays = [a for a in arrays if a.size]
    return np.concatenate(arrays) if arrays else np.empty((0, columns), dtype=np.int32)


def _validated_cloud(points: npt.ArrayLike) -> FloatArray:
    """`reconstruct._validated_points` without copies of the cloud.

    A float64 (n, 3) input is used as is (the mesh's vertices then share its memory).
    Flatness is judged as the engine does, on the singular values of the centred cloud,
    but those come from a QR factorization block by block (the stacked R factors, factored
    again, have the cloud's singular values), so no centred (n, 3) copy is made.

    Raises:
        InputError: not a numeric (n, 3) array.
        GeometryError: fewer than 4 points, non-finite coordinates, flat cloud.
    """
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"tiled_alpha_shape: points must be a numeric (n, 3) array ({exc})"
        ) from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"tiled_alpha_shape: points must have shape (n, 3), got {pts.shape}")
    n = pts.shape[0]
    if n < 4:
        raise GeometryError(f"tiled_alpha_shape: need at least 4 points for a 3D shape, got {n}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise GeometryError(
            f"tiled_alpha_shape: {int(bad.sum())} points have non-finite coordinates "
            f"(first: point {int(np.argmax(bad))})"
        )
    del bad
    mean = pts.mean(axis=0)
    r = np.empty((0, 3))
    for start in range(0, n, CHUNK_POINTS):
        r = np.linalg.qr(np.vstack([r, pts[start : start + CHUNK_POINTS] - mean]), mode="r")
    flat = flatness(np.linalg.svd(r, compute_uv=False))
    if flat is not None:
        raise GeometryError(f"tiled_alpha_shape: the points are {flat}; a 3D shape needs volume")
    return pts


def _checked_alpha(alpha: Any) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise InputError(f"tiled_alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    if not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"tiled_alpha_shape: alpha must be positive and finite, got {alpha!r}")
    return float(alpha)
