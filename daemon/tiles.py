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
boundary, twice is interior. The parent never holds the tetrahedra, only faces.

What this module does not do: automatic alpha (the components criterion needs the global
spanning forest; not built), and `AlphaShape.interval` / `n_tetrahedra` are the tiles'
(see `tiled_alpha_shape`). Tiles are processed in a local process pool or on a Dask
cluster; `dask.distributed` is an optional import.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.delaunay import (
    DEFAULT_QHULL_OPTIONS,
    IndexArray,
    resolve_backend,
    tetrahedralize,
)
from crackwatch.daemon.reconstruct import (
    _FACES_BY_SIGN,
    CHUNK_SIMPLICES,
    PLANAR_REL,
    AlphaShape,
    _count_nonmanifold_edges,
    _cross,
    _dot,
    _norm2,
    _radii,
    _validated_points,
)
from crackwatch.drivers.errors import InputError

__all__ = ["DEFAULT_MAX_TILE_POINTS", "TilePlan", "owner_tiles", "plan_tiles", "tiled_alpha_shape"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

# Core points per tile for tiles="auto": a worker then peaks near 210 MB (Qhull), and at 1M
# points 50k tiles ran 8% faster than 100k ones (smaller Delaunays, ~9% margin points).
DEFAULT_MAX_TILE_POINTS = 50_000

# Region slack relative to the margin; see the module doc.
SELECT_SLACK = 1e-3

# Tiles in flight per worker: enough to keep workers busy while bounding the parent's
# memory to a few tiles' arrays instead of all of them.
IN_FLIGHT_PER_WORKER = 2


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
    return _plan(_validated_points(points), alpha, tiles, margin_m, max_tile_points, min_tiles)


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
    centred = pts - mean
    extent = centred.max(axis=0) - centred.min(axis=0)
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
    u, v = centred[:, axes[0]], centred[:, axes[1]]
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


def tiled_alpha_shape(
    points: npt.ArrayLike,
    alpha: float,
    *,
    tiles: Literal["auto"] | tuple[int, int] | TilePlan = "auto",
    margin_m: float | None = None,
    workers: int | None = None,
    dask_address: Any = None,
    backend: str = "auto",
    max_tile_points: int = DEFAULT_MAX_TILE_POINTS,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
) -> AlphaShape:
    """The alpha shape of `points` at a fixed `alpha` (metres), computed tile by tile.

    The same object as `alpha_shape(points, alpha)`: mesh vertices are the input points in
    input order, faces outward, the same face set (module doc for the rules). `tiles` is
    "auto" (see `plan_tiles`), (nx, ny), or a `TilePlan` made for this alpha. Tiles run in
    this process (`workers=1`), in a process pool of `workers` (default os.cpu_count()), or,
    with `dask_address` (a scheduler address or a `distributed.Client`), on Dask. Pool
    workers start from a forkserver, which imports the caller's main module: a script
    calling this with workers > 1 needs the `if __name__ == "__main__":` guard.

    Differences from the untiled result: `interval` is (0.6 r_min, 1.3 r_max) over the
    tiles' own triangulations (tile hulls have slivers as the cloud's hull has);
    `n_tetrahedra` counts the tetrahedra with R <= margin that the tiles prove to be
    Delaunay tetrahedra of the whole cloud, not all of them; `n_components` is None.

    Raises:
        InputError: bad alpha, margin, tiles, workers, backend; dask requested but not
            installed.
        GeometryError: see `reconstruct.alpha_shape`.
    """
    if isinstance(workers, bool) or not (workers is None or isinstance(workers, int)):
        raise InputError(f"tiled_alpha_shape: workers must be a positive int, got {workers!r}")
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"tiled_alpha_shape: workers must be >= 1, got {workers}")
    chosen = resolve_backend(backend)
    pts = _validated_points(points)
    if isinstance(tiles, TilePlan):
        if tiles.alpha != _checked_alpha(alpha):
            raise InputError(
                f"tiled_alpha_shape: the tile plan is for alpha {tiles.alpha} m, not {alpha} m"
            )
        plan = tiles
    else:
        plan = _plan(pts, alpha, tiles, margin_m, max_tile_points, n_workers)
    jobs = _tile_jobs(pts, plan)
    args = (plan.mean, plan.alpha, plan.margin_m, chosen, qhull_options)
    if dask_address is not None:
        results = _run_dask(jobs, args, dask_address)
    elif n_workers == 1:
        results = (
            (idx, _tile_task(tile_pts, bounds, axes, *args)) for idx, tile_pts, bounds, axes in jobs
        )
    else:
        results = _run_pool(jobs, args, n_workers)
    return _merge(pts, plan, results, chosen)


Job = tuple[npt.NDArray[np.intp], FloatArray, FloatArray, tuple[int, int]]


def _tile_jobs(pts: FloatArray, plan: TilePlan) -> Iterator[Job]:
    """Per tile: the region's input indices (ascending), their points, core bounds, axes."""
    centred_u = pts[:, plan.axes[0]] - plan.mean[plan.axes[0]]
    centred_v = pts[:, plan.axes[1]] - plan.mean[plan.axes[1]]
    scale = float(np.abs(np.r_[centred_u, centred_v]).max())
    reach = plan.margin_m * (1.0 + SELECT_SLACK) + 1e-12 * scale
    by_u = np.argsort(centred_u, kind="stable")
    sorted_u = centred_u[by_u]
    nx, ny = plan.shape
    for i in range(nx):
        u_lo, u_hi = plan.u_edges[i], plan.u_edges[i + 1]
        a = np.searchsorted(sorted_u, u_lo - reach, side="left")
        b = np.searchsorted(sorted_u, u_hi + reach, side="right")
        strip = by_u[a:b]
        strip_v = centred_v[strip]
        for j in range(ny):
            v_lo, v_hi = plan.v_edges[i, j], plan.v_edges[i, j + 1]
            idx = np.sort(strip[(strip_v >= v_lo - reach) & (strip_v <= v_hi + reach)])
            yield idx, pts[idx], np.array([u_lo, u_hi, v_lo, v_hi]), plan.axes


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
    k = tile_pts.shape[0]
    # astype: an unpickled array carries a non-canonical float64 descriptor, which diode
    # rejects ("Unknown array dtype"); the copy gets numpy's own.
    centred = tile_pts.astype(np.float64) - mean
    empty = np.empty((0, 3), dtype=np.int32)
    if k < 4:
        return _TileResult(
            empty, empty, np.empty(0, np.int32), np.empty((0, 2), np.int32), 0, 0, np.inf, 0.0
        )
    _, first, inverse = np.unique(centred, axis=0, return_index=True, return_inverse=True)
    keep = np.sort(first)
    canonical = first[inverse.ravel()]
    dup = np.flatnonzero(canonical != np.arange(k))
    dropped = [np.c_[dup, canonical[dup]]]
    sub = centred[keep]
    sv = np.linalg.svd(sub - sub.mean(axis=0), compute_uv=False) if sub.shape[0] >= 4 else None
    if sv is None or sv[2] <= PLANAR_REL * sv[0]:
        # A flat region holds no tetrahedron with finite R, so it owns no interior one.
        return _TileResult(
            empty, empty, np.empty(0, np.int32), _stack(dropped, 2), 0, 0, np.inf, 0.0
        )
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
    r_min = float(min(radius.min(), face_min))
    r_max = float(max(radius.max(where=finite, initial=0.0), face_max))

    proven = np.flatnonzero(radius <= margin_m)
    centre = _circumcentres(sub, simplices[proven])
    owned_proven = _half_open(centre[:, axes[0]], bounds[0], bounds[1])
    owned_proven &= _half_open(centre[:, axes[1]], bounds[2], bounds[3])
    del centre
    owned = np.zeros(radius.size, dtype=bool)
    owned[proven[owned_proven & (radius[proven] <= alpha)]] = True
    del proven, radius

    # A hull face (nb == -1) reads owned[-1]: masked by nb < 0.
    open_side = ~owned[neighbors] | (neighbors < 0)
    open_side &= owned[:, None]
    t, local = np.nonzero(open_side)
    del open_side
    order = _FACES_BY_SIGN[(~positive[t]).view(np.int8), local]
    faces = simplices[t[:, None], order]
    reach = alpha * (1.0 + SELECT_SLACK)
    u, v = sub[:, axes[0]], sub[:, axes[1]]
    deep = (u > bounds[0] + reach) & (u < bounds[1] - reach)
    deep &= (v > bounds[2] + reach) & (v < bounds[3] - reach)
    final = deep[faces].any(axis=1)
    used = np.zeros(sub.shape[0], dtype=bool)
    used[simplices[owned].ravel()] = True
    index_type = np.int32 if k < 2**31 else np.intp
    return _TileResult(
        faces=keep[faces[final]].astype(index_type),
        border_faces=keep[faces[~final]].astype(index_type),
        inside=keep[used].astype(index_type),
        dropped=_stack(dropped, 2).astype(index_type),
        n_interior=int(np.count_nonzero(owned)),
        n_proven=int(np.count_nonzero(owned_proven)),
        r_min_m=r_min,
        r_max_m=r_max,
    )


def _merge(
    pts: FloatArray,
    plan: TilePlan,
    results: Iterator[tuple[npt.NDArray[np.intp], _TileResult]],
    backend: str,
) -> AlphaShape:
    n = pts.shape[0]
    index_type = np.int32 if n < 2**31 else np.intp
    faces, border, dropped = [], [], []
    inside = np.zeros(n, dtype=bool)
    n_interior = n_proven = 0
    r_min, r_max = np.inf, 0.0
    for idx, res in results:
        faces.append(idx[res.faces].astype(index_type))
        border.append(idx[res.border_faces].astype(index_type))
        dropped.append(idx[res.dropped])
        inside[idx[res.inside]] = True
        n_interior += res.n_interior
        n_proven += res.n_proven
        r_min, r_max = min(r_min, res.r_min_m), max(r_max, res.r_max_m)
    drop = _stack(dropped, 2)
    inside[drop[:, 0]] |= inside[drop[:, 1]]
    all_border = _stack(border, 3)
    if all_border.shape[0]:
        # An interior face between two tiles is emitted by both, a boundary face once.
        _, first, counts = np.unique(
            np.sort(all_border, axis=1), axis=0, return_index=True, return_counts=True
        )
        faces.append(all_border[np.sort(first[counts == 1])])
    mesh_faces = _stack(faces, 3)
    mesh = trimesh.Trimesh(vertices=pts, faces=mesh_faces, process=False)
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
        n_nonmanifold_edges=_count_nonmanifold_edges(mesh_faces),
        search=[],
        backend=backend,
    )


def _run_pool(
    jobs: Iterator[Job], args: tuple[Any, ...], n_workers: int
) -> Iterator[tuple[npt.NDArray[np.intp], _TileResult]]:
    """Tiles through a process pool, at most IN_FLIGHT_PER_WORKER per worker at a time."""
    limit = IN_FLIGHT_PER_WORKER * n_workers
    # forkserver, not fork: a forked worker would inherit (and keep resident) the parent's
    # whole cloud and any threads it runs; the server starts workers from a clean process.
    context = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=n_workers, mp_context=context) as pool:
        pending: dict[Future[_TileResult], npt.NDArray[np.intp]] = {}
        for idx, tile_pts, bounds, axes in jobs:
            pending[pool.submit(_tile_task, tile_pts, bounds, axes, *args)] = idx
            while len(pending) >= limit:
                yield from _drain(pending)
        while pending:
            yield from _drain(pending)


def _drain(
    pending: dict[Future[_TileResult], npt.NDArray[np.intp]],
) -> Iterator[tuple[npt.NDArray[np.intp], _TileResult]]:
    """The results of the futures done first, removed from `pending`."""
    done, _ = wait(pending, return_when=FIRST_COMPLETED)
    for fut in done:
        yield pending.pop(fut), fut.result()


def _run_dask(
    jobs: Iterator[Job], args: tuple[Any, ...], address: Any
) -> Iterator[tuple[npt.NDArray[np.intp], _TileResult]]:
    """Tiles on a Dask cluster: the same task function, futures bounded like the pool."""
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise InputError(
            "tiled_alpha_shape: dask_address needs dask.distributed"
            " (pip install 'dask[distributed]')"
        ) from exc
    own = not isinstance(address, Client)
    client = Client(address) if own else address
    try:
        limit = IN_FLIGHT_PER_WORKER * max(1, len(client.scheduler_info().get("workers", {})))
        indices: dict[Any, npt.NDArray[np.intp]] = {}
        queue = as_completed()
        for idx, tile_pts, bounds, axes in jobs:
            fut = client.submit(
                _tile_task, client.scatter(tile_pts), bounds, axes, *args, pure=False
            )
            indices[fut] = idx
            queue.add(fut)
            while len(indices) >= limit:
                done = next(queue)
                yield indices.pop(done), done.result()
        for done in queue:
            yield indices.pop(done), done.result()
    finally:
        if own:
            client.close()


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


def _checked_alpha(alpha: Any) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise InputError(f"tiled_alpha_shape: alpha must be metres (a number), got {alpha!r}")
    if not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"tiled_alpha_shape: alpha must be positive and finite, got {alpha!r}")
    return float(alpha)
