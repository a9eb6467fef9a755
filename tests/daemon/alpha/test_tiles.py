"""Tests of the tiled engine (crackwatch.daemon.alpha with tiles): it equals the untiled one.

The reference is `alpha_shape` untiled on the same points and alpha (itself tested against
a brute-force oracle in test_reconstruct.py). Faces are compared as oriented triangles
(rotated to start at their smallest vertex), so both the face set and the outward
orientation must agree. Alphas are taken between consecutive tetrahedron radii, away from
float64 ties between R and alpha (docs/tiling.md).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crackwatch.daemon.alpha as engine
from crackwatch.daemon.alpha import (
    AlphaOptions,
    AlphaShape,
    TilePlan,
    alpha_complex,
    alpha_shape,
    cgal_available,
    owner_tiles,
    plan_tiles,
)
from crackwatch.daemon.alpha import tiled_search as tiled_search_module
from crackwatch.daemon.alpha.kernels import circumcentres, radii
from crackwatch.daemon.alpha.runner import TileRunner
from crackwatch.daemon.alpha.tiled_search import gather_search
from crackwatch.drivers.errors import GeometryError, InputError

Face = tuple[int, int, int]

needs_cgal = pytest.mark.skipif(
    not cgal_available(), reason="CGAL backend not installed (pip install 'crackwatch[cgal]')"
)
BACKENDS = ["qhull", pytest.param("cgal", marks=needs_cgal)]


def tiled_shape(
    pts: npt.NDArray[np.float64],
    alpha: float | str,
    *,
    tiles: Any = "auto",
    workers: int | None = None,
    dask_address: Any = None,
    backend: str = "auto",
    **options: Any,
) -> AlphaShape:
    """`alpha_shape` with tiles; `options` are `AlphaOptions` fields."""
    return alpha_shape(
        pts,
        alpha,  # type: ignore[arg-type]
        tiles=tiles,
        workers=workers,
        dask_address=dask_address,
        backend=backend,
        options=AlphaOptions(**options),
    )


def oriented(faces: npt.NDArray[np.integer]) -> set[Face]:
    """Each face rotated (not reflected) to start at its smallest vertex: keeps orientation."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    shift = np.argmin(f, axis=1)
    rows = np.take_along_axis(f, (shift[:, None] + np.arange(3)) % 3, axis=1)
    return {(int(a), int(b), int(c)) for a, b, c in rows}


def cloud(seed: int, n: int) -> npt.NDArray[np.float64]:
    return np.random.default_rng(seed).uniform(0.0, 1.0, (n, 3)) + np.array([5.0, -3.0, 2.0])


def scan_like(seed: int, side: int, spacing_m: float = 2e-3) -> npt.NDArray[np.float64]:
    """A jittered grid on a noisy plane with a 3 mm step, metres from the scanner."""
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    xy = ij * spacing_m + rng.normal(0.0, 0.15 * spacing_m, ij.shape)
    z = rng.normal(0.0, 0.5e-3, len(xy)) + np.where(xy[:, 0] > side * spacing_m / 2, 3e-3, 0.0)
    return np.c_[xy, z] + np.array([2.0, 10.0, 1.5])


def between_radii(pts: npt.NDArray[np.float64], quantile: float) -> float:
    """An alpha halfway between two consecutive finite tetrahedron radii near `quantile`."""
    r = np.unique(alpha_complex(pts).tet_radius_m)
    r = r[np.isfinite(r)]
    i = min(int(quantile * (r.size - 1)), r.size - 2)
    return float((r[i] + r[i + 1]) / 2.0)


def assert_same_shape(tiled: AlphaShape, untiled: AlphaShape, pts: npt.NDArray[np.float64]) -> None:
    assert oriented(tiled.mesh.faces) == oriented(untiled.mesh.faces)
    assert len(tiled.mesh.faces) == len(untiled.mesh.faces)
    assert tiled.n_interior_tetrahedra == untiled.n_interior_tetrahedra
    assert tiled.n_points_outside == untiled.n_points_outside
    assert tiled.n_nonmanifold_edges == untiled.n_nonmanifold_edges
    np.testing.assert_array_equal(tiled.mesh.vertices, pts)
    np.testing.assert_array_equal(tiled.vertex_index, np.arange(len(pts)))


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(20, 250),
    nx=st.integers(1, 4),
    ny=st.integers(1, 4),
    quantile=st.floats(0.05, 0.95),
    extra_margin=st.sampled_from([0.0, 0.0, 0.3, 1.0]),
)
def test_random_clouds_tiled_equal_untiled(
    seed: int, n: int, nx: int, ny: int, quantile: float, extra_margin: float
) -> None:
    pts = cloud(seed, n)
    alpha = between_radii(pts, quantile)
    # extra_margin 0 is margin == alpha exactly (the default), drawn twice as often.
    margin = alpha * (1.0 + extra_margin) if extra_margin else None
    tiled = tiled_shape(pts, alpha, tiles=(nx, ny), margin_m=margin, workers=1)
    assert_same_shape(tiled, alpha_shape(pts, alpha, backend="qhull"), pts)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("tiles", [(2, 2), (3, 1), (4, 3)])
@pytest.mark.parametrize("alpha", [0.0021, 0.004, 0.01])
def test_scan_like_clouds_tiled_equal_untiled(
    tiles: tuple[int, int], alpha: float, backend: str
) -> None:
    pts = scan_like(1, 60)
    untiled = alpha_shape(pts, alpha, backend=backend)
    tiled = tiled_shape(pts, alpha, tiles=tiles, workers=1, backend=backend)
    assert len(untiled.mesh.faces) > 0
    assert tiled.backend == backend
    assert_same_shape(tiled, untiled, pts)


def test_margin_equal_to_alpha_is_accepted_and_smaller_is_refused() -> None:
    pts = scan_like(2, 40)
    alpha = 0.005
    plan = plan_tiles(pts, alpha, (3, 3), options=AlphaOptions(margin_m=alpha))
    assert plan.margin_m == alpha
    tiled = tiled_shape(pts, alpha, tiles=(3, 3), margin_m=alpha, workers=1)
    assert_same_shape(tiled, alpha_shape(pts, alpha), pts)
    with pytest.raises(InputError, match="margin_m must be finite and >= alpha"):
        tiled_shape(pts, alpha, tiles=(3, 3), margin_m=0.999 * alpha, workers=1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_whole_columns_of_points_exactly_on_tile_borders(backend: str) -> None:
    rng = np.random.default_rng(3)
    # x (the widest axis) on an exact 1/32 m lattice: the edges, taken at point coordinates,
    # then pass through whole columns of points.
    pts = np.c_[rng.integers(0, 64, 3000) / 32.0, rng.uniform(0, 1, (3000, 2))]
    alpha = between_radii(pts, 0.6)
    plan = plan_tiles(pts, alpha, (4, 3))
    u = pts[:, plan.axes[0]] - plan.mean[plan.axes[0]]
    on_border = np.isin(u, plan.u_edges[1:-1])
    assert on_border.sum() > 100
    tiled = tiled_shape(pts, alpha, tiles=plan, workers=1, backend=backend)
    assert_same_shape(tiled, alpha_shape(pts, alpha, backend=backend), pts)


def test_circumcentre_exactly_on_a_border_is_owned_by_the_upper_tile() -> None:
    pts = cloud(4, 400)
    alpha = between_radii(pts, 0.5)
    cx = alpha_complex(pts)
    inner = np.flatnonzero(cx.interior(alpha))
    centred = pts - pts.mean(axis=0)
    centres = circumcentres(centred, np.sort(cx.simplices[inner], axis=1))
    base = plan_tiles(pts, alpha, (2, 2))
    # Put the strip border through the circumcentre of one interior tetrahedron, and the
    # tile border of each strip through another's: exactly, in the tiles' own arithmetic.
    ax_u, ax_v = base.axes
    pick = centres[np.argsort(np.abs(centres[:, ax_u]))[:2]]
    plan = dataclasses.replace(
        base,
        u_edges=np.array([-np.inf, pick[0, ax_u], np.inf]),
        v_edges=np.array([[-np.inf, pick[1, ax_v], np.inf]] * 2),
    )
    owners = owner_tiles(plan, pick)
    assert owners[0] // 2 == 1  # u exactly on the strip edge: the upper strip
    assert owners[1] % 2 == 1  # v exactly on the tile edge: the upper tile
    tiled = tiled_shape(pts, alpha, tiles=plan, workers=1)
    assert_same_shape(tiled, alpha_shape(pts, alpha), pts)


def test_owner_rule_is_half_open_with_open_ended_outer_tiles() -> None:
    plan = TilePlan(
        axes=(0, 1),
        mean=np.zeros(3),
        u_edges=np.array([-np.inf, 0.0, 1.0, np.inf]),
        v_edges=np.array([[-np.inf, 0.5, np.inf]] * 3),
        alpha=0.1,
        margin_m=0.1,
    )
    centres = np.array(
        [[0.0, 0.5, 0], [-0.0, 0.49, 0], [1.0, 0.5, 0], [-1e9, -1e9, 0], [1e9, 1e9, 0]]
    )
    np.testing.assert_array_equal(owner_tiles(plan, centres), [3, 2, 5, 0, 5])


@pytest.mark.parametrize("backend", BACKENDS)
def test_exact_duplicates_map_to_their_lowest_index_copy(backend: str) -> None:
    base = scan_like(5, 40)
    rng = np.random.default_rng(6)
    copies = base[rng.choice(len(base), 80, replace=False)]
    pts = np.vstack([base, copies])[rng.permutation(len(base) + 80)]
    alpha = 0.004
    _, first, inverse = np.unique(pts, axis=0, return_index=True, return_inverse=True)
    lowest = first[inverse.ravel()]
    untiled = alpha_shape(pts, alpha, backend=backend)
    tiled = tiled_shape(pts, alpha, tiles=(3, 2), workers=1, backend=backend)
    assert oriented(tiled.mesh.faces) == oriented(lowest[untiled.mesh.faces])
    assert set(np.unique(tiled.mesh.faces)) <= set(first)
    assert tiled.n_points_outside == untiled.n_points_outside
    assert tiled.n_interior_tetrahedra == untiled.n_interior_tetrahedra
    np.testing.assert_array_equal(tiled.mesh.vertices, pts)


@needs_cgal
def test_exact_lattice_with_cgal_tiles_equals_untiled_cgal() -> None:
    # Every cube of the lattice is a degenerate (cospherical) Delaunay cell; CGAL's
    # symbolic perturbation picks the same tetrahedra in every tile as in the whole.
    g = np.arange(9) * 0.25
    pts = np.stack(np.meshgrid(g, g, g[:5]), -1).reshape(-1, 3) + np.array([3.0, 1.0, 0.5])
    alpha = 0.25 * np.sqrt(3) / 2 * 1.01  # above a cube's R, away from the tie
    untiled = alpha_shape(pts, alpha, backend="cgal")
    tiled = tiled_shape(pts, alpha, tiles=(3, 2), workers=1, backend="cgal")
    assert len(untiled.mesh.faces) > 0
    assert_same_shape(tiled, untiled, pts)


@pytest.mark.slow
def test_process_pool_with_two_workers_gives_the_same_faces() -> None:
    pts = scan_like(7, 70)
    alpha = 0.005
    inline = tiled_shape(pts, alpha, tiles=(3, 2), workers=1)
    pooled = tiled_shape(pts, alpha, tiles=(3, 2), workers=2)
    assert_same_shape(pooled, inline, pts)
    assert_same_shape(pooled, alpha_shape(pts, alpha), pts)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_faces_as_the_pool() -> None:
    distributed = pytest.importorskip(
        "distributed", reason="dask.distributed not installed (pip install 'dask[distributed]')"
    )
    pts = scan_like(8, 50)
    alpha = 0.005
    pooled = tiled_shape(pts, alpha, tiles=(2, 2), workers=2)
    with (
        distributed.LocalCluster(
            n_workers=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        on_dask = tiled_shape(pts, alpha, tiles=(2, 2), dask_address=client)
        by_address = tiled_shape(pts, alpha, tiles=(2, 2), dask_address=cluster.scheduler_address)
    assert_same_shape(on_dask, pooled, pts)
    assert_same_shape(by_address, pooled, pts)


def test_dask_requested_without_dask_is_a_clear_input_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import then raises ImportError
    with pytest.raises(InputError, match=r"dask\[distributed\]"):
        tiled_shape(cloud(9, 50), 0.3, tiles=(2, 1), dask_address="tcp://127.0.0.1:1")


def test_auto_tiles_bound_the_points_per_tile() -> None:
    pts = scan_like(10, 100)
    alpha = 0.004
    plan = plan_tiles(pts, alpha, "auto", options=AlphaOptions(max_tile_points=1500))
    nx, ny = plan.shape
    assert nx * ny >= len(pts) / 1500
    counts = np.bincount(owner_tiles(plan, pts - plan.mean), minlength=nx * ny)
    assert counts.sum() == len(pts)
    assert counts.max() <= 1500
    tiled = tiled_shape(pts, alpha, max_tile_points=1500, workers=1)
    assert_same_shape(tiled, alpha_shape(pts, alpha), pts)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"alpha": "full"}, "alpha must be 'auto' or metres"),
        ({"alpha": -1.0}, "alpha must be positive"),
        ({"alpha": float("nan")}, "alpha must be positive"),
        ({"tiles": (0, 2)}, "tiles must be 'auto' or"),
        ({"tiles": (2,)}, "tiles must be 'auto' or"),
        ({"workers": 0}, "workers must be >= 1"),
        ({"margin_m": float("inf")}, "margin_m must be finite"),
        ({"max_tile_points": 2}, "max_tile_points must be >= 4"),
        ({"backend": "gpu"}, "backend must be"),
    ],
)
def test_bad_arguments_raise_input_error(kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"alpha": 0.3, "workers": 1, **kwargs}
    alpha = args.pop("alpha")
    with pytest.raises(InputError, match=message):
        tiled_shape(cloud(11, 30), alpha, **args)  # type: ignore[arg-type]


def untiled_search_reference(
    pts: npt.NDArray[np.float64], backend: str
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The untiled per-point alphas, sorted radii and forest weights, radii in sorted order.

    Qhull lists a tetrahedron's vertices in its own order, which changes R in the last bit;
    the tiles (and the CGAL path) sort them, so the reference does too.
    """
    cx = alpha_complex(pts, backend=backend)
    radius = radii(pts - pts.mean(axis=0), np.sort(cx.simplices, axis=1))[0]
    ref = dataclasses.replace(cx, tet_radius_m=radius)
    return ref.point_alpha_m, ref._sorted_radius_m, ref._forest_m


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "make, tiles, margin_quantile",
    [
        (lambda: scan_like(12, 70), (3, 3), 0.7),
        (lambda: scan_like(13, 50), (4, 1), 0.95),
        (lambda: cloud(14, 1500), (2, 3), 0.5),
    ],
)
def test_tiles_gather_the_untiled_search_functions_below_the_margin(
    make: Callable[[], npt.NDArray[np.float64]],
    tiles: tuple[int, int],
    margin_quantile: float,
    backend: str,
) -> None:
    pts = make()
    point_alpha, radii, forest = untiled_search_reference(pts, backend)
    margin = float(np.quantile(radii, margin_quantile))
    plan = plan_tiles(pts, margin, tiles)
    search = gather_search(pts, plan, backend, TileRunner(1), engine.DEFAULT_QHULL_OPTIONS)
    np.testing.assert_array_equal(search.radii_m, radii[radii <= margin])
    np.testing.assert_array_equal(search.forest_m, forest[forest <= margin])
    np.testing.assert_array_equal(
        search.point_alpha_m, np.where(point_alpha <= margin, point_alpha, np.inf)
    )
    # The components of the untiled engine at every candidate below the margin.
    cand = search.filtration_m
    expected = np.searchsorted(radii, cand, side="right") - np.searchsorted(
        forest, cand, side="right"
    )
    np.testing.assert_array_equal(search.n_components(cand), expected)
    assert expected.max() > 1  # the forest was exercised, not only one component


def assert_same_auto(tiled: AlphaShape, untiled: AlphaShape, backend: str) -> None:
    # CGAL sorts vertices as the tiles do: bit-identical radii. Qhull's order moves R in the
    # last bits (see untiled_search_reference).
    rtol = 0.0 if backend == "cgal" else 1e-13
    assert tiled.alpha == pytest.approx(untiled.alpha, rel=rtol, abs=0.0)
    assert [s.accepted for s in tiled.search] == [s.accepted for s in untiled.search]
    assert [s.reason for s in tiled.search] == [s.reason for s in untiled.search]
    for ours, theirs in zip(tiled.search, untiled.search, strict=True):
        assert ours.alpha == pytest.approx(theirs.alpha, rel=rtol, abs=0.0)
    assert tiled.n_components == untiled.n_components
    assert oriented(tiled.mesh.faces) == oriented(untiled.mesh.faces)
    assert tiled.n_points_outside == untiled.n_points_outside


AUTO_BACKEND = "cgal" if cgal_available() else "qhull"


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(40, 400),
    nx=st.integers(1, 3),
    ny=st.integers(1, 3),
    max_components=st.sampled_from([1, 1, 2, 4]),
    max_outside=st.sampled_from([0.0, 0.0, 0.02]),
)
def test_tiled_auto_alpha_equals_untiled_auto_alpha(
    seed: int, n: int, nx: int, ny: int, max_components: int, max_outside: float
) -> None:
    pts = cloud(seed, n)
    kwargs = {"max_components": max_components, "max_outside": max_outside}
    untiled = alpha_shape(pts, "auto", backend=AUTO_BACKEND, options=AlphaOptions(**kwargs))
    tiled = tiled_shape(pts, "auto", tiles=(nx, ny), workers=1, backend=AUTO_BACKEND, **kwargs)
    assert_same_auto(tiled, untiled, AUTO_BACKEND)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_tiled_auto_alpha_on_a_scan_with_a_step_equals_untiled(backend: str) -> None:
    pts = scan_like(15, 90)
    untiled = alpha_shape(pts, "auto", backend=backend)
    tiled = tiled_shape(pts, "auto", tiles=(3, 2), workers=1, backend=backend)
    assert untiled.search[-2].reason.startswith("2 components")  # the step is bridged
    assert_same_auto(tiled, untiled, backend)
    lo, hi = tiled.search_interval
    assert lo == pytest.approx(untiled.search_interval[0], rel=1e-13)
    assert hi >= tiled.alpha


def test_a_guessed_margin_too_small_is_doubled_until_the_alpha_fits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pts = scan_like(16, 60)
    untiled = alpha_shape(pts, "auto")
    margins: list[float] = []
    real = tiled_search_module.gather_search

    def spy(pts_: npt.NDArray[np.float64], plan: TilePlan, *args: object) -> object:
        margins.append(plan.margin_m)
        return real(pts_, plan, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(tiled_search_module, "PROBE_FACTOR", 0.3)
    monkeypatch.setattr(tiled_search_module, "gather_search", spy)
    tiled = tiled_shape(pts, "auto", tiles=(2, 2), workers=1)
    assert len(margins) >= 2 and margins[0] < untiled.alpha <= margins[-1]
    assert margins[1:] == [2.0 * m for m in margins[:-1]]
    assert_same_auto(tiled, untiled, AUTO_BACKEND)


def test_a_given_margin_below_the_automatic_alpha_is_refused() -> None:
    pts = scan_like(17, 40)
    untiled = alpha_shape(pts, "auto")
    with pytest.raises(GeometryError, match=r"above margin_m .* give a larger margin_m"):
        tiled_shape(pts, "auto", tiles=(2, 2), margin_m=0.5 * untiled.alpha, workers=1)
    tiled = tiled_shape(pts, "auto", tiles=(2, 2), margin_m=2 * untiled.alpha, workers=1)
    assert_same_auto(tiled, untiled, AUTO_BACKEND)


def test_tiled_auto_on_a_process_pool_and_on_dask_agree() -> None:
    distributed = pytest.importorskip("distributed", reason="dask.distributed not installed")
    pts = scan_like(18, 60)
    untiled = alpha_shape(pts, "auto")
    pooled = tiled_shape(pts, "auto", tiles=(2, 2), workers=2)
    with distributed.LocalCluster(
        n_workers=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        on_dask = tiled_shape(pts, "auto", tiles=(2, 2), dask_address=cluster.scheduler_address)
    assert_same_auto(pooled, untiled, AUTO_BACKEND)
    assert_same_auto(on_dask, untiled, AUTO_BACKEND)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"max_components": 0}, "max_components must be >= 1"),
        ({"max_outside": 1.0}, "max_outside must be a fraction"),
        ({"margin_m": -1.0}, "margin_m must be finite and positive"),
    ],
)
def test_bad_search_options_raise_input_error(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(InputError, match=message):
        tiled_shape(cloud(19, 40), "auto", workers=1, **kwargs)  # type: ignore[arg-type]


def test_auto_on_a_cloud_whose_sparsest_tile_is_flat_asks_for_a_margin() -> None:
    rng = np.random.default_rng(20)
    # A dense unit cube, then along x a long sparse exactly flat sheet holding the last
    # quarter of the points: four strips, the last (the sparsest, the probe) is the sheet
    # (its edge is the 3000th smallest x, the sheet's first point).
    volume = rng.uniform(0.0, 1.0, (2999, 3))
    sheet = np.c_[rng.uniform(1.0, 9.0, 1001), rng.uniform(0.0, 1.0, 1001), np.zeros(1001)]
    pts = np.vstack([volume, sheet])
    with pytest.raises(GeometryError, match=r"cannot guess a margin .* give margin_m"):
        tiled_shape(pts, "auto", workers=1, max_tile_points=1000)


def test_the_front_tiles_a_large_cloud_unasked_and_a_small_one_only_when_asked(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pts = scan_like(21, 40)
    calls: list[tuple[object, ...]] = []
    real = engine.tiled_shape

    def spy(*args: Any) -> AlphaShape:
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(engine, "tiled_shape", spy)
    small = alpha_shape(pts, 0.004)
    assert calls == []
    alpha_shape(pts, 0.004, workers=1)
    assert len(calls) == 1 and calls[-1][3].n_workers == 1
    monkeypatch.setattr(engine, "TILED_ABOVE_POINTS", 100)
    large = alpha_shape(pts, 0.004)
    assert len(calls) == 2
    assert oriented(large.mesh.faces) == oriented(small.mesh.faces)
    # What tiles do not offer keeps a large cloud whole, and is refused when tiles are asked.
    alpha_shape(pts, 0.004, options=AlphaOptions(manifold=True))
    assert len(calls) == 2
    with pytest.raises(InputError, match="tiles do not offer manifold"):
        alpha_shape(pts, "auto", tiles=(2, 2), options=AlphaOptions(manifold=True))
