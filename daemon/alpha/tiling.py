"""The tiling of a cloud: tile plans, the points of each tile's region, tile Delaunays.

A plan cuts the cloud over its two widest axes into tiles of equal point counts; each
tile's region is its core grown by a margin >= alpha; a tile triangulates its region and
proves which of its tetrahedra are tetrahedra of the whole cloud's Delaunay and its own
(R <= margin, circumcentre in its core). The rules (ownership, bit-identical centres,
margins, duplicates) and why they make tiles exact are in docs/tiling.md.

What this module does not do: it classifies nothing and builds no mesh (`tiled`), and
runs nothing in parallel (`runner`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.alpha.checks import checked_tiles
from crackwatch.daemon.alpha.delaunay import IndexArray, tetrahedralize
from crackwatch.daemon.alpha.kernels import PLANAR_REL, circumcentres, radii
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import InputError

# Points above which a scan is tiled even unasked (`alpha_shape` with tiles=None): the
# untiled engine's memory grows faster than the point count.
TILED_ABOVE_POINTS = 2_000_000

# Region slack relative to the margin (docs/tiling.md).
SELECT_SLACK = 1e-3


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


def make_plan(
    pts: FloatArray,
    alpha: float,
    tiles: Literal["auto"] | tuple[int, int],
    margin_m: float | None,
    max_tile_points: int,
    min_tiles: int,
) -> TilePlan:
    """The tiling of validated points `pts` ((n, 3), metres) for `alpha` (metres).

    The strip edges are point coordinates at equal-count quantiles along the widest axis,
    the tile edges within each strip likewise along the second widest, so tiles hold equal
    numbers of core points whatever the density (an oblique panel too). "auto" picks
    max(ceil(n / max_tile_points), min_tiles) tiles, split between the axes in proportion
    to the extents, never thinner than two margins. `margin_m` (metres, checked by
    `AlphaOptions`) defaults to alpha and must not be below it: it is not grown silently,
    as a margin given is a memory budget.

    Raises:
        InputError: a margin below alpha, or bad tiles.
    """
    margin = alpha if margin_m is None else float(margin_m)
    if not margin >= alpha:
        raise InputError(
            f"alpha_shape: margin_m must be finite and >= alpha ({alpha} m), got {margin_m!r}"
        )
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
        nx, ny = checked_tiles(tiles)
    # Only the two tiled coordinates, centred: a full centred copy would be (n, 3).
    u, v = pts[:, axes[0]] - mean[axes[0]], pts[:, axes[1]] - mean[axes[1]]
    u_edges = np.r_[-np.inf, quantile_edges(u, nx), np.inf]
    v_edges = np.empty((nx, ny + 1))
    for i in range(nx):
        in_strip = v[half_open(u, u_edges[i], u_edges[i + 1])]
        inner = quantile_edges(in_strip, ny) if in_strip.size else np.zeros(ny - 1)
        v_edges[i] = np.r_[-np.inf, inner, np.inf]
    return TilePlan(axes, mean, u_edges, v_edges, alpha, float(margin))


def owner_tiles(plan: TilePlan, centres_m: FloatArray) -> npt.NDArray[np.intp]:
    """(k,) flat tile index (i * ny + j) owning each centred point (k, 3) (half-open cores)."""
    u, v = centres_m[:, plan.axes[0]], centres_m[:, plan.axes[1]]
    i = np.searchsorted(plan.u_edges, u, side="right") - 1
    j = np.empty_like(i)
    for s in range(plan.shape[0]):
        here = i == s
        j[here] = np.searchsorted(plan.v_edges[s], v[here], side="right") - 1
    return i * plan.shape[1] + j


Job = tuple[npt.NDArray[np.intp], FloatArray, FloatArray, tuple[int, int]]


def tile_jobs(pts: FloatArray, plan: TilePlan) -> Iterator[Job]:
    """Per tile: the region's input indices (ascending), their points, core bounds, axes."""
    ax_u, ax_v = plan.axes
    mean_u, mean_v = plan.mean[ax_u], plan.mean[ax_v]
    sorted_u = pts[:, ax_u] - mean_u
    scale = max(float(np.abs(sorted_u).max()), float(np.abs(pts[:, ax_v] - mean_v).max()))
    reach = plan.margin_m * (1.0 + SELECT_SLACK) + 1e-12 * scale
    by_u = np.argsort(sorted_u, kind="stable").astype(index_type(pts.shape[0]))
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
class TileSettings:
    """What every tile's task needs besides its points (sent with each tile).

    Attributes:
        mean: (3,) the cloud's mean: every tile works on input minus this, like the engine.
        alpha: metres (the margin itself for the search task).
        margin_m: metres, >= alpha.
        backend: the concrete Delaunay backend, "qhull" or "cgal".
        qhull_options: options of the Qhull backend.
    """

    mean: FloatArray
    alpha: float
    margin_m: float
    backend: str
    qhull_options: str


@dataclass(frozen=True, eq=False)
class TileDelaunay:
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


def tile_delaunay(tile_pts: FloatArray, settings: TileSettings) -> TileDelaunay:
    """Triangulate a tile's region: duplicates folded, rows sorted, radii by the engine."""
    k = tile_pts.shape[0]
    # astype: an unpickled array carries a non-canonical float64 descriptor, which diode
    # rejects ("Unknown array dtype"); the copy gets numpy's own.
    centred = tile_pts.astype(np.float64) - settings.mean
    _, first, inverse = np.unique(centred, axis=0, return_index=True, return_inverse=True)
    keep = np.sort(first)
    canonical = first[inverse.ravel()]
    dup = np.flatnonzero(canonical != np.arange(k))
    dropped = [np.c_[dup, canonical[dup]]]
    sub = centred[keep]
    sv = np.linalg.svd(sub - sub.mean(axis=0), compute_uv=False) if sub.shape[0] >= 4 else None
    if sv is None or sv[2] <= PLANAR_REL * sv[0]:
        no_tets = np.empty((0, 4), dtype=np.int32)
        return TileDelaunay(
            sub, keep, stack(dropped, 2), no_tets, no_tets, np.empty(0), np.empty(0, bool),
            np.inf, 0.0,
        )  # fmt: skip
    tet = tetrahedralize(sub, settings.backend, settings.qhull_options)
    simplices, neighbors = tet.simplices, tet.neighbors
    if tet.backend != "cgal":  # CGAL's rows come sorted; Qhull's do not
        perm = np.argsort(simplices, axis=1)
        simplices = np.take_along_axis(simplices, perm, axis=1)
        neighbors = np.take_along_axis(neighbors, perm, axis=1)
        del perm
    if tet.dropped.size:
        dropped.append(keep[tet.dropped])
    radius, positive, face_min, face_max = radii(sub, simplices)
    finite = np.isfinite(radius)
    return TileDelaunay(
        sub=sub,
        keep=keep,
        dropped=stack(dropped, 2),
        simplices=simplices,
        neighbors=neighbors,
        radius_m=radius,
        positive=positive,
        r_min_m=float(min(radius.min(), face_min)),
        r_max_m=float(max(radius.max(where=finite, initial=0.0), face_max)),
    )


def proven_owned(
    tri: TileDelaunay, bounds: FloatArray, axes: tuple[int, int], margin_m: float
) -> BoolArray:
    """(m,) the tile's tetrahedra with R <= margin and their circumcentre in its core.

    These are tetrahedra of the whole cloud's Delaunay (docs/tiling.md), each owned by one
    tile.
    """
    proven = np.flatnonzero(tri.radius_m <= margin_m)
    centre = circumcentres(tri.sub, tri.simplices[proven])
    inside = half_open(centre[:, axes[0]], bounds[0], bounds[1])
    inside &= half_open(centre[:, axes[1]], bounds[2], bounds[3])
    owned = np.zeros(tri.radius_m.size, dtype=bool)
    owned[proven[inside]] = True
    return owned


def deep_points(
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


def index_type(n: int) -> type[np.signedinteger[Any]]:
    """int32 for indices below 2**31 (half the memory), else intp."""
    return np.int32 if n < 2**31 else np.intp


def half_open(x: FloatArray, lo: float, hi: float) -> BoolArray:
    """lo <= x < hi: the ownership rule (docs/tiling.md)."""
    return (x >= lo) & (x < hi)


def quantile_edges(x: FloatArray, parts: int) -> FloatArray:
    """parts - 1 inner edges at equal-count quantiles; actual values of x, ascending."""
    if parts <= 1:
        return np.empty(0)
    return np.quantile(x, np.arange(1, parts) / parts, method="inverted_cdf")


def stack(arrays: list[IndexArray], columns: int) -> IndexArray:
    """Row-wise concatenation, (0, columns) when nothing was collected."""
    arrays = [a for a in arrays if a.size]
    return np.concatenate(arrays) if arrays else np.empty((0, columns), dtype=np.int32)
