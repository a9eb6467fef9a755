"""The surface mode of the alpha-shape engine against a slow, independent oracle.

The oracle triangulates with scipy's Delaunay (random points are in general position),
solves each tetrahedron's circumsphere and each triangle's smallest circumsphere as small
linear systems in Python loops, and tests a triangle's sphere against every other point
(not only the two opposite vertices the engine looks at). Then the targets on scans: at
the card's 7 mrad step the surface's automatic alpha is within three point spacings and
its mesh holds the beams as vertices, where the solid does not.
"""

from __future__ import annotations

import collections
import itertools

import numpy as np
import numpy.typing as npt
import pytest
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, KDTree

from crackwatch.daemon.alpha import AlphaOptions, alpha_complex, alpha_shape
from crackwatch.drivers.errors import InputError

Triple = tuple[int, int, int]


def cloud(seed: int, n: int) -> npt.NDArray[np.float64]:
    return np.random.default_rng(seed).uniform(0.0, 1.0, (n, 3)) + np.array([4.0, 2.0, -1.0])


def sheet(seed: int, side: int, noise: float) -> npt.NDArray[np.float64]:
    """A jittered unit-spacing grid on a plane with `noise` (in spacings) across it."""
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    xy = ij + rng.normal(0.0, 0.1, ij.shape)
    return np.c_[xy, rng.normal(0.0, noise, len(xy)) + 5.0]


class Oracle:
    """Triangle values and singular triangles by brute force (module doc)."""

    def __init__(self, pts: npt.NDArray[np.float64]) -> None:
        self.pts = pts - pts.mean(axis=0)
        tets = [tuple(int(v) for v in s) for s in Delaunay(self.pts).simplices]
        self.tet_r = [self._sphere(t) for t in tets]
        cofaces: dict[Triple, list[int]] = collections.defaultdict(list)
        for i, t in enumerate(tets):
            for face in itertools.combinations(sorted(t), 3):
                cofaces[face].append(i)
        self.cofaces = dict(cofaces)
        self.value: dict[Triple, float] = {}
        for face, around in self.cofaces.items():
            centre, r = self._circle(face)
            others = np.delete(self.pts, list(face), axis=0)
            empty = bool(np.all(np.linalg.norm(others - centre, axis=1) >= r))
            self.value[face] = r if empty else min(self.tet_r[i] for i in around)

    def _sphere(self, t: tuple[int, ...]) -> float:
        p = self.pts[list(t)]
        a = 2.0 * (p[1:] - p[0])
        b = (p[1:] ** 2).sum(axis=1) - (p[0] ** 2).sum()
        return float(np.linalg.norm(np.linalg.solve(a, b) - p[0]))

    def _circle(self, face: Triple) -> tuple[npt.NDArray[np.float64], float]:
        a, b, c = self.pts[list(face)]
        u, v = b - a, c - a
        system = np.array([u, v, np.cross(u, v)])
        offset = np.linalg.solve(system, [u @ u / 2.0, v @ v / 2.0, 0.0])
        return a + offset, float(np.linalg.norm(offset))

    def singular(self, alpha: float) -> set[Triple]:
        return {
            face
            for face, around in self.cofaces.items()
            if self.value[face] <= alpha and all(self.tet_r[i] > alpha for i in around)
        }

    def point_values(self) -> npt.NDArray[np.float64]:
        value = np.full(len(self.pts), np.inf)
        for face, v in self.value.items():
            for p in face:
                value[p] = min(value[p], v)
        return value

    def auto(self) -> float:
        """The smallest value with every point on a triangle and one vertex component."""
        n = len(self.pts)
        for alpha in sorted(set(self.value.values())):
            faces = [f for f, v in self.value.items() if v <= alpha]
            used = {p for f in faces for p in f}
            if len(used) < n:
                continue
            pairs = np.array([e for f in faces for e in itertools.combinations(f, 2)])
            graph = coo_array((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
            if connected_components(graph, directed=False)[0] == 1:
                return alpha
        raise AssertionError("no alpha")


def between(values: list[float], quantile: float) -> float:
    v = np.unique(np.asarray(values))
    v = v[np.isfinite(v)]
    i = min(int(quantile * (v.size - 1)), v.size - 2)
    return float((v[i] + v[i + 1]) / 2.0)


def sorted_set(faces: npt.NDArray[np.integer]) -> set[Triple]:
    return {tuple(int(x) for x in sorted(f)) for f in np.asarray(faces)}  # type: ignore[misc]


@pytest.mark.slow
@pytest.mark.parametrize("seed, n", [(0, 40), (1, 90), (2, 150)])
@pytest.mark.parametrize("quantile", [0.1, 0.3, 0.6])
def test_singular_triangles_and_values_match_the_oracle(seed: int, n: int, quantile: float) -> None:
    pts = cloud(seed, n)
    oracle = Oracle(pts)
    cx = alpha_complex(pts, backend="qhull")
    table = cx.triangles
    ours = {
        tuple(int(x) for x in sorted(f)): v for f, v in zip(table.faces, table.value_m, strict=True)
    }
    assert ours.keys() == oracle.value.keys()
    for face, v in oracle.value.items():
        assert ours[face] == pytest.approx(v, rel=1e-9)
    alpha = between(list(oracle.value.values()) + oracle.tet_r, quantile)
    singular = sorted_set(table.faces[table.singular(cx.tet_radius_m, alpha)])
    assert singular == oracle.singular(alpha)
    np.testing.assert_allclose(cx.surface_point_alpha_m, oracle.point_values(), rtol=1e-9)


@pytest.mark.parametrize("seed, n", [(3, 30), (4, 60), (5, 100)])
def test_surface_auto_alpha_is_the_oracle_smallest(seed: int, n: int) -> None:
    pts = cloud(seed, n)
    expected = Oracle(pts).auto()
    alpha, steps = alpha_complex(pts, backend="qhull").surface_auto()
    assert alpha == pytest.approx(expected, rel=1e-9)
    assert steps[-1].accepted and all(not s.accepted for s in steps[:-1])


def test_surface_faces_face_the_viewpoint_and_cover_a_thin_sheet() -> None:
    pts = sheet(6, 30, noise=0.02)
    viewpoint = np.array([10.0, 12.0, 40.0])
    shape = alpha_shape(pts, mode="surface", options=AlphaOptions(viewpoint_m=tuple(viewpoint)))
    assert shape.kind == "surface" and shape.orientation == "towards_scanner"
    tri = pts[np.asarray(shape.mesh.faces)]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, viewpoint - tri[:, 0]) > 0)
    assert np.unique(shape.mesh.faces).size == len(pts)
    assert shape.n_points_outside == 0
    # One cover of the sheet: about two triangles a point, almost every edge on two faces.
    assert len(shape.mesh.faces) < 2.1 * len(pts)
    assert shape.n_nonmanifold_edges <= 0.01 * len(pts)
    assert shape.alpha <= 3.0
    # The solid of the same sheet needs slivers: a far larger alpha, a closed slab.
    solid = alpha_shape(pts)
    assert solid.kind == "solid" and solid.orientation == "outward"
    assert solid.alpha > 3.0 * shape.alpha


def test_bad_mode_and_surface_over_tiles_are_input_errors() -> None:
    pts = cloud(7, 50)
    with pytest.raises(InputError, match="mode must be one of"):
        alpha_shape(pts, mode="hull")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="mode='surface'"):
        alpha_shape(pts, mode="surface", tiles=(2, 1))
    with pytest.raises(InputError, match="viewpoint_m"):
        AlphaOptions(viewpoint_m=(0.0, float("nan"), 0.0))


def spacing_of(pts: npt.NDArray[np.float64]) -> float:
    """The point spacing: the median distance to the nearest other point."""
    return float(np.median(KDTree(pts).query(pts, k=2)[0][:, 1]))


@pytest.mark.slow
@pytest.mark.parametrize("step_mrad", [7.0, 2.0])
def test_at_coarse_and_fine_steps_the_surface_holds_the_beams(step_mrad: float) -> None:
    from crackwatch.daemon.measure.analysis import detect_panel
    from crackwatch.sim.instrument import simulate_scan
    from crackwatch.sim.scene import default_scene

    scene = default_scene()
    scan, _ = simulate_scan(scene, scene.epoch, step_rad=step_mrad * 1e-3, seed=2)
    pts = scan.points[detect_panel(scan).on_panel]
    spacing = spacing_of(pts)
    view = tuple(float(x) for x in scan.scanner_position)
    surface = alpha_shape(pts, mode="surface", options=AlphaOptions(viewpoint_m=view))
    assert surface.alpha <= 3.0 * spacing
    on_mesh = np.unique(surface.mesh.faces).size / len(pts)
    assert on_mesh >= 0.98
    # The solid at its own automatic alpha is the closed slab the surface replaces.
    solid = alpha_shape(pts)
    assert solid.alpha > 3.0 * spacing
