"""3D alpha shapes of a point cloud: the reconstruction step of the paper, made precise.

The engine's one front. `alpha_shape(points, alpha)` triangulates the points (Delaunay:
Qhull, or CGAL when the optional `diode` package imports), keeps the tetrahedra with
circumradius R <= alpha (the interior) and returns their boundary faces as a mesh oriented
outward, with alpha given in metres or chosen automatically ("auto": the smallest alpha at
which no point is left outside and the interior is one face-connected piece; the paper's
predicate, stated in docs/alpha-shapes.md). With `tiles` (or `workers`, `dask_address`,
or a cloud above TILED_ABOVE_POINTS points) the same faces come from bounded tiles run in
parallel (docs/tiling.md).

Inside: `kernels` (radii, centres), `delaunay` (backends), `faces`, `components`,
`search` (the automatic alpha), `complex` (the untiled alpha complex), `tiling`,
`runner`, `tiled` and `tiled_search` (the tiled engine), `checks` (the one validator and
argument check), `pages` (numpy's page advice while the kernels run).

What this package does not do: it does not repair the mesh, does no I/O, and knows nothing
of scans, breaks or the store: arrays in, a trimesh out.
"""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.alpha.checks import (
    DEFAULT_MAX_TILE_POINTS,
    AlphaOptions,
    Mode,
    checked_alpha,
    checked_mode,
    checked_tiles,
    checked_workers,
    validated_points,
)
from crackwatch.daemon.alpha.complex import AlphaComplex, alpha_complex, complex_of
from crackwatch.daemon.alpha.delaunay import DEFAULT_QHULL_OPTIONS, cgal_available, resolve_backend
from crackwatch.daemon.alpha.pages import small_pages, with_small_pages
from crackwatch.daemon.alpha.runner import tile_runner
from crackwatch.daemon.alpha.search import SearchStep
from crackwatch.daemon.alpha.shape import AlphaShape
from crackwatch.daemon.alpha.tiled import tiled_auto_shape, tiled_shape
from crackwatch.daemon.alpha.tiling import TILED_ABOVE_POINTS, TilePlan, make_plan, owner_tiles
from crackwatch.drivers.errors import InputError

__all__ = [
    "DEFAULT_MAX_TILE_POINTS",
    "DEFAULT_QHULL_OPTIONS",
    "TILED_ABOVE_POINTS",
    "AlphaComplex",
    "AlphaOptions",
    "AlphaShape",
    "SearchStep",
    "TilePlan",
    "alpha_complex",
    "alpha_shape",
    "cgal_available",
    "owner_tiles",
    "plan_tiles",
    "small_pages",
    "with_small_pages",
]

Tiles = Literal["auto"] | tuple[int, int] | TilePlan


@with_small_pages
def alpha_shape(  # noqa: PLR0913 - the front takes each knob a caller turns; the rest is AlphaOptions
    points: npt.ArrayLike,
    alpha: float | Literal["auto"] = "auto",
    *,
    mode: Mode = "solid",
    tiles: Tiles | None = None,
    workers: int | None = None,
    dask_address: Any = None,
    backend: str = "auto",
    options: AlphaOptions | None = None,
) -> AlphaShape:
    """The alpha shape of `points` ((n, 3), metres) at `alpha` (metres) or chosen by "auto".

    A given alpha is used as is, even outside the paper's interval [A, B] (below A the mesh
    is empty, above the largest finite radius it is the convex hull less flat slivers).
    "auto" picks the smallest candidate with the predicate of docs/alpha-shapes.md, set by
    `options` (`max_outside`, `max_components`, `manifold`, `lam`, `mu`).

    `mode="solid"` (the paper's) returns the boundary of the interior tetrahedra, closed,
    oriented outward. `mode="surface"` is for what a scanner sees where the solid
    degenerates (a thin noisy sheet sampled coarser than its noise has only slivers, and
    the solid's automatic alpha is many point spacings): the solid's boundary faces that
    face `options.viewpoint_m` (the scanner) and the singular triangles of the alpha
    complex (radius of the smallest circumsphere <= alpha, that sphere empty, no interior
    tetrahedron on them: CGAL's GENERAL mode), every face's normal towards the viewpoint.
    Its "auto" is the smallest triangle value at which at most `max_outside` of the points
    are on no triangle of the complex and the triangles form at most `max_components`
    vertex-connected components; the result's `kind` and `orientation` say which mode.

    `tiles`: None computes the shape whole unless `workers` or `dask_address` is given or
    the cloud has more than TILED_ABOVE_POINTS points (and the options allow tiles); "auto"
    or (nx, ny) (or a `TilePlan` from `plan_tiles`, for a fixed alpha) tiles it. Tiles run
    in this process (`workers=1`), in a process pool of `workers` (default: every core),
    or on Dask (`dask_address`: a scheduler address or a `distributed.Client`). Pool
    workers start from a forkserver, which imports the caller's main module: a script
    calling this with workers > 1 needs the `if __name__ == "__main__":` guard. A tiled
    shape has the same faces and alpha; its `interval` and `n_tetrahedra` are the tiles'
    own, `n_components` is None for a fixed alpha and its `search_interval` ends at the
    margin searched. `backend` is "auto" (CGAL when diode is installed), "qhull" or "cgal".

    Raises:
        InputError: a bad argument (named); tiles asked with `manifold`, non-default lam,
            mu or mode="surface"; dask asked but not installed or its scheduler unreachable.
        GeometryError: fewer than 4 points, non-finite coordinates, planar or collinear
            points, a failed triangulation; for "auto" also when no alpha passes.
    """
    value = checked_alpha(alpha)
    chosen_mode = checked_mode(mode)
    n_workers = checked_workers(workers)
    opts = AlphaOptions() if options is None else options
    if not isinstance(opts, AlphaOptions):
        raise InputError(f"alpha_shape: options must be an AlphaOptions, got {opts!r}")
    if tiles is not None and not isinstance(tiles, TilePlan):
        checked_tiles(tiles)
    chosen = resolve_backend(backend)
    asked = tiles is not None or n_workers is not None or dask_address is not None
    tileable = not opts.manifold and opts.paper_interval
    if asked and not tileable:
        raise InputError(
            "alpha_shape: tiles do not offer manifold=True or lam, mu other than 0.6, 1.3"
        )
    if asked and chosen_mode == "surface":
        raise InputError("alpha_shape: mode='surface' is not offered with tiles, workers or dask")
    tileable = tileable and chosen_mode == "solid"
    pts = validated_points(points, copy=False)
    if not asked and not (tileable and pts.shape[0] > TILED_ABOVE_POINTS):
        # The untiled complex keeps its own copy: the mesh must not change with the input.
        pts = pts.copy() if pts is points else pts
        cx = complex_of(pts, chosen, opts.qhull_options)
        return _surface(cx, value, opts) if chosen_mode == "surface" else _solid(cx, value, opts)
    count = (os.cpu_count() or 1) if n_workers is None else n_workers
    layout: Tiles = "auto" if tiles is None else tiles
    with tile_runner(count, dask_address) as runner:
        if value == "auto":
            return tiled_auto_shape(pts, layout, runner, chosen, opts)
        return tiled_shape(pts, value, layout, runner, chosen, opts)


def _solid(cx: AlphaComplex, alpha: float | Literal["auto"], opts: AlphaOptions) -> AlphaShape:
    """mode="solid" on the untiled complex."""
    if alpha == "auto":
        found, steps = cx.auto(
            opts.lam, opts.mu, opts.max_components, opts.manifold, opts.max_outside
        )
        return cx.shape(found, lam=opts.lam, mu=opts.mu, search=steps, count_components=True)
    return cx.shape(alpha, lam=opts.lam, mu=opts.mu)


def _surface(cx: AlphaComplex, alpha: float | Literal["auto"], opts: AlphaOptions) -> AlphaShape:
    """mode="surface" on the untiled complex."""
    view = np.asarray(opts.viewpoint_m, dtype=np.float64)
    if alpha == "auto":
        found, steps = cx.surface_auto(opts.lam, opts.mu, opts.max_components, opts.max_outside)
        return cx.surface(found, view, lam=opts.lam, mu=opts.mu, search=steps)
    return cx.surface(alpha, view, lam=opts.lam, mu=opts.mu)


def plan_tiles(
    points: npt.ArrayLike,
    alpha: float,
    tiles: Literal["auto"] | tuple[int, int] = "auto",
    *,
    options: AlphaOptions | None = None,
    min_tiles: int = 1,
) -> TilePlan:
    """The tiling of `points` ((n, 3), metres) for a fixed `alpha` (docs/tiling.md).

    "auto" picks max(ceil(n / options.max_tile_points), min_tiles) tiles of equal point
    counts over the two widest axes; `options.margin_m` defaults to alpha.

    Raises:
        InputError: bad alpha, margin (below alpha) or tiles.
        GeometryError: see `alpha_shape` (points validation).
    """
    value = checked_alpha(alpha)
    if value == "auto":
        raise InputError("alpha_shape: a TilePlan is made for a fixed alpha, not 'auto'")
    opts = AlphaOptions() if options is None else options
    pts = validated_points(points, copy=False)
    return make_plan(pts, value, tiles, opts.margin_m, opts.max_tile_points, min_tiles)
