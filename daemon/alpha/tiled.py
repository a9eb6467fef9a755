"""Alpha shapes by tiles: the untiled engine's faces from bounded, parallel Delaunays.

Each tile emits the faces of its owned interior tetrahedra that have no owned interior
tetrahedron across; a face with a vertex deeper than alpha inside the core is final, the
few others ("border faces") are matched across tiles (once: boundary, twice: interior).
The parent never holds the tetrahedra, only faces, streamed into the mesh's one int64
array; non-manifold edges are counted in the tiles away from borders and in the parent
near them. Why this gives exactly the untiled faces: docs/tiling.md.

What this module does not do: `AlphaShape.interval` / `n_tetrahedra` are the tiles' (see
`tiled_shape`); the parent still holds O(n) data (the points, the mesh's faces, the vertex
index), so its memory grows with the scan while the workers' stays flat.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.alpha.checks import AlphaOptions
from crackwatch.daemon.alpha.delaunay import IndexArray
from crackwatch.daemon.alpha.faces import FACES_BY_SIGN, count_overused, edge_keys, face_edges
from crackwatch.daemon.alpha.pages import with_small_pages
from crackwatch.daemon.alpha.runner import TileRunner
from crackwatch.daemon.alpha.shape import AlphaShape
from crackwatch.daemon.alpha.tiled_search import tiled_auto_alpha
from crackwatch.daemon.alpha.tiling import (
    TilePlan,
    TileSettings,
    deep_points,
    index_type,
    make_plan,
    proven_owned,
    stack,
    tile_delaunay,
    tile_jobs,
)
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError


@dataclass(frozen=True, eq=False)
class TileResult:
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


def tiled_shape(
    pts: FloatArray,
    alpha: float,
    tiles: Literal["auto"] | tuple[int, int] | TilePlan,
    runner: TileRunner,
    backend: str,
    options: AlphaOptions,
) -> AlphaShape:
    """The alpha shape of validated `pts` at a fixed `alpha` (metres), tile by tile.

    `tiles` is "auto", (nx, ny) or a `TilePlan` made for this alpha; `backend` concrete.

    Raises:
        InputError: a plan for another alpha, a margin below alpha, bad tiles.
    """
    if isinstance(tiles, TilePlan):
        if tiles.alpha != alpha:
            raise InputError(
                f"alpha_shape: the tile plan is for alpha {tiles.alpha} m, not {alpha} m"
            )
        plan = tiles
    else:
        plan = make_plan(
            pts, alpha, tiles, options.margin_m, options.max_tile_points, runner.n_workers
        )
    settings = TileSettings(plan.mean, plan.alpha, plan.margin_m, backend, options.qhull_options)
    return merge(pts, plan, runner.run(tile_task, tile_jobs(pts, plan), (settings,)), backend)


def tiled_auto_shape(
    pts: FloatArray,
    tiles: Literal["auto"] | tuple[int, int] | TilePlan,
    runner: TileRunner,
    backend: str,
    options: AlphaOptions,
) -> AlphaShape:
    """The tiled search (`tiled_search`), then the shape at its alpha: one runner for both.

    Differences from the untiled result: `search_interval` ends at the margin searched,
    not at the 99th-percentile radius (which needs every radius).

    Raises:
        InputError: a `TilePlan` (made for a fixed alpha); manifold or a non-default
            lam, mu (not offered by tiles).
        GeometryError: see `tiled_search.tiled_auto_alpha`.
    """
    if isinstance(tiles, TilePlan):
        raise InputError("alpha_shape: a TilePlan is made for a fixed alpha, not 'auto'")
    alpha, steps, search = tiled_auto_alpha(pts, runner, tiles, backend, options)
    plan = make_plan(pts, alpha, tiles, None, options.max_tile_points, runner.n_workers)
    settings = TileSettings(plan.mean, plan.alpha, plan.margin_m, backend, options.qhull_options)
    shape = merge(pts, plan, runner.run(tile_task, tile_jobs(pts, plan), (settings,)), backend)
    return dataclasses.replace(
        shape,
        search=steps,
        search_interval=(float(search.point_alpha_m.max()), search.margin_m),
        n_components=int(search.n_components(alpha)),
    )


@with_small_pages
def tile_task(
    tile_pts: FloatArray, bounds: FloatArray, axes: tuple[int, int], settings: TileSettings
) -> TileResult:
    """One tile: Delaunay of its region, owned interior tetrahedra, their open faces."""
    tri = tile_delaunay(tile_pts, settings)
    proven = proven_owned(tri, bounds, axes, settings.margin_m)
    owned = proven & (tri.radius_m <= settings.alpha)
    simplices, neighbors = tri.simplices, tri.neighbors
    # A hull face (nb == -1) reads owned[-1]: masked by nb < 0.
    open_side = ~owned[neighbors] | (neighbors < 0)
    open_side &= owned[:, None]
    t, local = np.nonzero(open_side)
    del open_side
    order = FACES_BY_SIGN[(~tri.positive[t]).view(np.int8), local]
    faces = simplices[t[:, None], order]
    deep = deep_points(tri.sub, bounds, axes, settings.alpha)
    final = deep[faces].any(axis=1)
    # Every mesh face on a deep vertex is a final face of this tile (docs/tiling.md), so an
    # edge with a deep end is counted here; the others are counted in the parent.
    edges = face_edges(faces[final])
    deep_edge = deep[edges].any(axis=1)
    used = np.zeros(tri.sub.shape[0], dtype=bool)
    used[simplices[owned].ravel()] = True
    keep = tri.keep
    dtype = index_type(tile_pts.shape[0])
    return TileResult(
        faces=keep[faces[final]].astype(dtype),
        border_faces=keep[faces[~final]].astype(dtype),
        shallow_edges=keep[edges[~deep_edge]].astype(dtype),
        n_nonmanifold_deep=count_overused(edge_keys(edges[deep_edge])),
        inside=keep[used].astype(dtype),
        dropped=tri.dropped.astype(dtype),
        n_interior=int(np.count_nonzero(owned)),
        n_proven=int(np.count_nonzero(proven)),
        r_min_m=tri.r_min_m,
        r_max_m=tri.r_max_m,
    )


def merge(
    pts: FloatArray,
    plan: TilePlan,
    results: Iterator[tuple[npt.NDArray[np.intp], TileResult]],
    backend: str,
) -> AlphaShape:
    """The mesh from the tiles' faces, streamed into one int64 array (trimesh's own type).

    The parent holds the faces once: no per-tile list to concatenate, no int32 stage
    to convert, and no edge table of the whole mesh (tiles count the non-manifold edges
    away from their borders).
    """
    n = pts.shape[0]
    faces = GrowingRows(n // 2)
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
    drop = stack(dropped, 2)
    inside[drop[:, 0]] |= inside[drop[:, 1]]
    all_border = stack(border, 3)
    if all_border.shape[0]:
        # An interior face between two tiles is emitted by both, a boundary face once.
        _, first, counts = np.unique(
            np.sort(all_border, axis=1), axis=0, return_index=True, return_counts=True
        )
        all_border = all_border[np.sort(first[counts == 1])]
        faces.append(all_border)
    border_edges = face_edges(all_border)
    shallow.append(border_edges)
    n_nonmanifold += count_overused(edge_keys(stack(shallow, 2)))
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


class GrowingRows:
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
