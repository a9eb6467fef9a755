"""Tests of the untiled alpha-shape engine against a slow, independent brute-force oracle.

The oracle triangulates with scipy's Delaunay itself (random points are in general
position, so the triangulation is unique), solves the 4x4 circumsphere system for each
tetrahedron in a Python loop, and classifies faces by counting them in a dict. Tests that
take a `backend` run on Qhull and, where the diode package is installed, on CGAL.
"""

from __future__ import annotations

import collections
import itertools
import pickle

import numpy as np
import numpy.typing as npt
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial import ConvexHull, Delaunay

from crackwatch.daemon.alpha import AlphaOptions, alpha_complex, alpha_shape
from crackwatch.daemon.alpha.components import forest_weights, less
from crackwatch.daemon.alpha.delaunay import (
    MAX_KEYED_POINTS,
    SORT_BLOCK_ROWS,
    cgal_available,
    face_keys,
    face_neighbors,
    hull_tetrahedra,
    key_faces,
    sorted_rows,
    tetrahedralize,
)
from crackwatch.daemon.alpha.faces import faces_across, faces_once
from crackwatch.drivers.errors import GeometryError, InputError

Face = tuple[int, int, int]

needs_cgal = pytest.mark.skipif(
    not cgal_available(), reason="CGAL backend not installed (pip install 'crackwatch[cgal]')"
)
BACKENDS = ["qhull", pytest.param("cgal", marks=needs_cgal)]


class Oracle:
    """Radii, boundary faces, coverage and components the slow and obvious way."""

    def __init__(self, points: npt.NDArray[np.float64]) -> None:
        self.points = points
        self.tets = [tuple(int(i) for i in s) for s in Delaunay(points).simplices]
        self.radius = np.array([self._circumradius(t) for t in self.tets])
        self.faces: dict[Face, list[tuple[int, int]]] = {}
        for ti, tet in enumerate(self.tets):
            for opp in range(4):
                face = tuple(sorted(v for k, v in enumerate(tet) if k != opp))
                self.faces.setdefault(face, []).append((ti, tet[opp]))

    def _circumradius(self, tet: tuple[int, ...]) -> float:
        # |x|^2 = 2 c.x + k for the four vertices; R^2 = k + |c|^2.
        p = self.points[list(tet)]
        lhs = np.hstack([2.0 * p, np.ones((4, 1))])
        rhs = (p**2).sum(axis=1)
        sol = np.linalg.solve(lhs, rhs)
        return float(np.sqrt(sol[3] + sol[:3] @ sol[:3]))

    def interior(self, alpha: float) -> set[int]:
        return {i for i, r in enumerate(self.radius) if r <= alpha}

    def boundary(self, alpha: float) -> set[Face]:
        inner = self.interior(alpha)
        out = set()
        for face, owners in self.faces.items():
            n_in = sum(t in inner for t, _ in owners)
            if (len(owners) == 1 and n_in == 1) or (len(owners) == 2 and n_in == 1):
                out.add(face)
        return out

    def opposite_of_interior(self, alpha: float) -> dict[Face, int]:
        """For each boundary face, the 4th vertex of its interior tetrahedron."""
        inner = self.interior(alpha)
        return {
            face: opp for face in self.boundary(alpha) for t, opp in self.faces[face] if t in inner
        }

    def covered(self, alpha: float) -> bool:
        inner = self.interior(alpha)
        used = {v for t in inner for v in self.tets[t]}
        return len(used) == len(self.points)

    def n_components(self, alpha: float) -> int:
        inner = self.interior(alpha)
        parent = {t: t for t in inner}

        def root(t: int) -> int:
            while parent[t] != t:
                t = parent[t]
            return t

        for owners in self.faces.values():
            if len(owners) == 2 and owners[0][0] in inner and owners[1][0] in inner:
                parent[root(owners[0][0])] = root(owners[1][0])
        return len({root(t) for t in inner})

    def volume(self, alpha: float) -> float:
        total = 0.0
        for t in self.interior(alpha):
            p = self.points[list(self.tets[t])]
            total += abs(np.linalg.det(p[1:] - p[0])) / 6.0
        return total


def face_set(faces: npt.NDArray[np.intp]) -> set[Face]:
    return {tuple(sorted(int(v) for v in f)) for f in faces}


def cloud(seed: int, n: int) -> npt.NDArray[np.float64]:
    # An offset like a scan's (metres from the scanner) exercises the centring.
    return np.random.default_rng(seed).uniform(0.0, 1.0, (n, 3)) + np.array([5.0, -3.0, 2.0])


def between_radii(radius: npt.NDArray[np.float64]) -> list[float]:
    """Alphas strictly between consecutive radii, so ties in round-off cannot matter."""
    r = np.sort(radius)
    mids = (r[:-1] + r[1:]) / 2.0
    return [float(m) for m in mids[:: max(1, len(mids) // 8)]]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed,n", [(0, 20), (1, 35), (2, 60)])
def test_radii_and_boundary_faces_match_oracle(seed: int, n: int, backend: str) -> None:
    pts = cloud(seed, n)
    oracle = Oracle(pts)
    cx = alpha_complex(pts, backend=backend)
    assert cx.backend == backend
    mine = {
        tuple(sorted(int(v) for v in s)): r
        for s, r in zip(cx.simplices, cx.tet_radius_m, strict=True)
    }
    theirs = {tuple(sorted(t)): r for t, r in zip(oracle.tets, oracle.radius, strict=True)}
    assert mine.keys() == theirs.keys()
    for key, r in theirs.items():
        assert mine[key] == pytest.approx(r, rel=1e-8)
    for alpha in between_radii(oracle.radius):
        shape = cx.shape(alpha, count_components=True)
        assert face_set(shape.mesh.faces) == oracle.boundary(alpha)
        assert shape.n_interior_tetrahedra == len(oracle.interior(alpha))
        assert shape.n_components == oracle.n_components(alpha)
        assert shape.mesh.volume == pytest.approx(oracle.volume(alpha), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("seed", [3, 4])
def test_every_face_points_away_from_its_interior_tetrahedron(seed: int) -> None:
    pts = cloud(seed, 40)
    oracle = Oracle(pts)
    alpha = float(np.median(oracle.radius))
    faces = alpha_shape(pts, alpha).mesh.faces
    opposite = oracle.opposite_of_interior(alpha)
    assert len(faces) == len(opposite) > 0
    for f in faces:
        p0, p1, p2 = pts[f]
        normal = np.cross(p1 - p0, p2 - p0)
        assert normal @ (pts[opposite[tuple(sorted(int(v) for v in f))]] - p0) < 0


def test_vertices_are_the_input_points_in_order() -> None:
    pts = cloud(5, 30)
    shape = alpha_shape(pts, float(np.median(Oracle(pts).radius)))
    np.testing.assert_array_equal(shape.mesh.vertices, pts)
    np.testing.assert_array_equal(shape.vertex_index, np.arange(30))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(8, 40))
def test_interior_coverage_and_volume_grow_with_alpha(seed: int, n: int) -> None:
    pts = cloud(seed, n)
    cx = alpha_complex(pts)
    previous_faces_vol, previous_inside, previous_count = -1.0, -1, -1
    for alpha in between_radii(cx.tet_radius_m[np.isfinite(cx.tet_radius_m)]):
        shape = cx.shape(alpha)
        inside = n - shape.n_points_outside
        assert shape.n_interior_tetrahedra >= previous_count
        assert inside >= previous_inside
        assert shape.mesh.volume >= previous_faces_vol - 1e-12
        previous_faces_vol, previous_inside = shape.mesh.volume, inside
        previous_count = shape.n_interior_tetrahedra


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 40))
def test_alpha_above_every_radius_gives_the_convex_hull(seed: int, n: int) -> None:
    pts = cloud(seed, n)
    cx = alpha_complex(pts)
    top = float(cx.tet_radius_m[np.isfinite(cx.tet_radius_m)].max())
    shape = cx.shape(top * 1.01)
    assert face_set(shape.mesh.faces) == face_set(ConvexHull(pts).simplices)
    assert shape.mesh.is_watertight
    assert shape.mesh.volume == pytest.approx(ConvexHull(pts).volume, rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(5, 40))
def test_alpha_below_every_radius_gives_an_empty_mesh(seed: int, n: int) -> None:
    pts = cloud(seed, n)
    cx = alpha_complex(pts)
    shape = cx.shape(float(cx.tet_radius_m.min()) * 0.99)
    assert len(shape.mesh.faces) == 0
    assert len(shape.mesh.vertices) == n
    assert shape.n_points_outside == n
    assert shape.interval[0] < float(cx.tet_radius_m.min())


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    hnp.arrays(
        np.float64,
        st.tuples(st.integers(4, 25), st.just(3)),
        elements=st.floats(-10.0, 10.0, allow_nan=False, width=64),
    )
)
def test_arbitrary_clouds_raise_geometry_error_or_give_a_consistent_shape(
    pts: npt.NDArray[np.float64],
) -> None:
    # Hypothesis likes duplicates, zeros and coplanar quadruples: the degenerate cases.
    try:
        cx = alpha_complex(pts)
    except GeometryError:
        return
    finite = cx.tet_radius_m[np.isfinite(cx.tet_radius_m)]
    shape = cx.shape(float(np.median(finite)))
    np.testing.assert_array_equal(shape.mesh.vertices, pts)
    assert shape.mesh.faces.size == 0 or shape.mesh.faces.max() < len(pts)
    inner = cx.interior(shape.alpha)
    p = pts[cx.simplices[inner]]
    tet_volume = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])).sum() / 6.0
    assert shape.mesh.volume == pytest.approx(tet_volume, rel=1e-6, abs=1e-9)


def sphere(n: int, noise: float, seed: int) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * (1.0 + rng.normal(0.0, noise, (n, 1)))


def torus(n: int, noise: float, seed: int) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0.0, 2 * np.pi, (2, n))
    big, small = 1.0, 0.35
    r = small + rng.normal(0.0, noise, n)
    return np.c_[
        (big + r * np.cos(v)) * np.cos(u), (big + r * np.cos(v)) * np.sin(u), r * np.sin(v)
    ]


def edge_use(faces: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    _, counts = np.unique(
        np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0, return_counts=True
    )
    return counts


def test_noisy_sphere_auto_is_closed_and_reports_its_nonmanifold_edges() -> None:
    pts = sphere(2000, 0.005, 7)
    shape = alpha_shape(pts)
    assert shape.n_points_outside == 0
    assert shape.n_components == 1
    counts = edge_use(shape.mesh.faces)
    assert (counts % 2 == 0).all()
    # Surface samples of a ball: tetrahedra meet along edges at the coverage alpha.
    assert shape.n_nonmanifold_edges == int((counts > 2).sum()) > 0
    assert 0.0 < shape.mesh.volume < 4.0 / 3.0 * np.pi * 1.02**3
    assert shape.interval[0] < shape.alpha < shape.interval[1]


def test_noisy_sphere_auto_with_manifold_check_is_watertight() -> None:
    pts = sphere(2000, 0.005, 7)
    plain = alpha_shape(pts)
    shape = alpha_shape(pts, options=AlphaOptions(manifold=True))
    assert shape.alpha > plain.alpha
    assert shape.n_nonmanifold_edges == 0
    assert shape.mesh.is_watertight
    assert shape.mesh.is_winding_consistent
    assert 0.0 < shape.mesh.volume < 4.0 / 3.0 * np.pi * 1.02**3
    assert any("non-manifold" in s.reason for s in shape.search if not s.accepted)


def winding_number(mesh: trimesh.Trimesh, point: npt.NDArray[np.float64]) -> float:
    """Solid angle of the outward mesh seen from point over 4 pi (van Oosterom-Strackee)."""
    a, b, c = (mesh.vertices[mesh.faces[:, k]] - point for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + (a * b).sum(1) * lc + (b * c).sum(1) * la + (c * a).sum(1) * lb
    return float(2.0 * np.arctan2(num, den).sum() / (4.0 * np.pi))


def test_torus_auto_is_one_component_and_closed() -> None:
    pts = torus(3000, 0.003, 8)
    shape = alpha_shape(pts)
    assert shape.n_components == 1
    assert shape.n_points_outside == 0
    counts = edge_use(shape.mesh.faces)
    assert (counts % 2 == 0).all()
    assert int((counts > 2).sum()) == shape.n_nonmanifold_edges
    assert shape.mesh.volume > 0
    # The hole stays open: the torus axis is outside the solid.
    assert winding_number(shape.mesh, np.zeros(3)) == pytest.approx(0.0, abs=1e-6)
    tight = alpha_shape(pts, options=AlphaOptions(manifold=True))
    assert tight.mesh.is_watertight
    assert tight.n_components == 1
    assert winding_number(tight.mesh, np.zeros(3)) == pytest.approx(0.0, abs=1e-6)
    assert winding_number(tight.mesh, np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("max_components", [1, 3])
def test_auto_alpha_is_the_smallest_that_passes_the_oracle_predicate(
    max_components: int, backend: str
) -> None:
    pts = sphere(150, 0.02, 9)
    oracle = Oracle(pts)
    shape = alpha_shape(pts, backend=backend, options=AlphaOptions(max_components=max_components))
    filtration = np.unique(oracle.radius)
    # Evaluate the oracle between its own filtration values, away from round-off ties.
    mids = (filtration + np.r_[filtration[1:], 2 * filtration[-1]]) / 2

    def holds(i: int) -> bool:
        return oracle.covered(mids[i]) and oracle.n_components(mids[i]) <= max_components

    at = int(np.searchsorted(filtration, shape.alpha * (1 - 1e-10)))
    assert filtration[at] == pytest.approx(shape.alpha, rel=1e-9)
    assert holds(at)
    assert not any(holds(i) for i in range(at))
    assert shape.n_components is not None and shape.n_components <= max_components
    rejected = [s for s in shape.search if not s.accepted]
    assert rejected and all(s.reason for s in rejected)
    assert shape.search[-1].accepted and shape.search[-1].alpha == shape.alpha
    for step in shape.search:
        i = int(np.searchsorted(filtration, step.alpha * (1 - 1e-10)))
        assert holds(i) == step.accepted


def test_duplicate_points_stay_vertices_and_count_as_inside() -> None:
    pts = np.vstack([cloud(10, 40), cloud(10, 40)[:3]])
    shape = alpha_shape(pts)
    assert len(shape.mesh.vertices) == 43
    assert shape.n_points_outside == 0
    np.testing.assert_array_equal(shape.mesh.vertices, pts)


def rotation() -> npt.NDArray[np.float64]:
    q, _ = np.linalg.qr(np.random.default_rng(11).normal(size=(3, 3)))
    return q


@pytest.mark.parametrize(
    "pts",
    [
        np.c_[np.random.default_rng(0).uniform(size=(50, 2)), np.zeros(50)],
        np.c_[np.random.default_rng(1).uniform(size=(50, 2)), np.zeros(50)] @ rotation().T,
        np.outer(np.linspace(0, 1, 20), [1.0, 2.0, 3.0]),
        np.ones((10, 3)),
        np.eye(3),
        np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.nan], [1, 1, 1]]),
        np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.inf], [1, 1, 1]]),
    ],
    ids=["plane", "rotated-plane", "line", "one-point", "three-points", "nan", "inf"],
)
def test_degenerate_clouds_raise_geometry_error(pts: npt.NDArray[np.float64]) -> None:
    with pytest.raises(GeometryError, match=r"alpha_shape|Delaunay"):
        alpha_shape(pts)


@pytest.mark.parametrize(
    ("pts", "kind"),
    [
        (np.c_[np.random.default_rng(1).random((30, 2)), np.zeros(30)], "planar"),
        (np.outer(np.linspace(0, 1, 20), [1.0, 2.0, 3.0]), "collinear"),
        (np.ones((10, 3)), "all the same point"),
    ],
)
def test_a_cloud_without_volume_is_named_for_what_it_is(pts, kind) -> None:
    with pytest.raises(GeometryError, match=f"the points are {kind}; a 3D shape needs volume"):
        alpha_shape(pts)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"alpha": 0.0},
        {"alpha": -1.0},
        {"alpha": float("inf")},
        {"alpha": float("nan")},
        {"alpha": "big"},
        {"alpha": True},
        {"lam": 0.0},
        {"mu": float("nan")},
        {"max_components": 0},
        {"max_components": 1.5},
        {"max_outside": 1.0},
        {"max_outside": -0.1},
        {"backend": "magic"},
    ],
)
def test_bad_arguments_raise_input_error(kwargs: dict[str, object]) -> None:
    front = {k: kwargs.pop(k) for k in ("alpha", "backend") if k in kwargs}
    name = next(iter({**front, **kwargs}))
    with pytest.raises(InputError, match=f"{name} must be"):
        alpha_shape(cloud(0, 20), **front, options=AlphaOptions(**kwargs))  # type: ignore[arg-type]


def test_options_must_be_alpha_options() -> None:
    with pytest.raises(InputError, match="options must be an AlphaOptions"):
        alpha_shape(cloud(0, 20), options={"lam": 0.5})  # type: ignore[arg-type]


@pytest.mark.parametrize("pts", [np.zeros((10, 2)), np.zeros(12), [["a", "b", "c"]] * 5])
def test_badly_shaped_points_raise_input_error(pts: object) -> None:
    with pytest.raises(InputError):
        alpha_shape(pts)  # type: ignore[arg-type]


def test_upper_end_ignores_hull_slivers_on_a_noisy_plane() -> None:
    rng = np.random.default_rng(12)
    g = np.stack(np.meshgrid(np.arange(40), np.arange(40)), -1).reshape(-1, 2) * 0.002
    pts = np.c_[g + rng.normal(0, 3e-4, g.shape), rng.normal(0, 5e-4, len(g))]
    cx = alpha_complex(pts)
    alpha, steps = cx.auto()
    shape = cx.shape(alpha, search=steps)
    assert cx.r_max_m > 100 * cx.upper_m
    assert shape.search_interval is not None
    assert shape.search_interval[0] <= shape.alpha <= shape.search_interval[1]
    # No step of the search was spent among the slivers above the upper end.
    assert all(s.alpha <= cx.upper_m for s in steps)
    tight_alpha, tight_steps = cx.auto(manifold=True)
    assert all(s.alpha <= cx.upper_m for s in tight_steps)
    assert tight_alpha >= alpha


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("which", ["sphere", "grid"])
def test_upper_end_is_the_quantile_of_the_radii_off_the_hull(backend: str, which: str) -> None:
    # A sphere has many hull tetrahedra; a grid's radii, on the hull too, are a few values.
    if which == "sphere":
        pts = sphere(400, 0.02, 3)
    else:
        pts = np.mgrid[0:6, 0:6, 0:6].reshape(3, -1).T * 1e-2
    cx = alpha_complex(pts, backend=backend)
    off_hull = ~(cx.neighbors < 0).any(axis=1) & np.isfinite(cx.tet_radius_m)
    expected = np.quantile(cx.tet_radius_m[off_hull], 0.99)
    # The neighbours (CGAL: matched here) must not change which way the hull is found.
    fresh = alpha_complex(pts, backend=backend)
    assert fresh.upper_m == expected


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), k=st.integers(0, 60))
def test_less_removes_a_sub_multiset(seed: int, n: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    values = np.sort(rng.integers(0, 6, n).astype(np.float64))
    removed = np.sort(rng.choice(values, size=min(k, n), replace=False))
    left = collections.Counter(values.tolist())
    left.subtract(removed.tolist())
    np.testing.assert_array_equal(less(values, removed), sorted(left.elements()))


def test_faces_of_all_tetrahedra_account_for_r_min() -> None:
    pts = cloud(13, 30)
    cx = alpha_complex(pts)
    tris = [pts[list(c)] for s in cx.simplices for c in itertools.combinations(s.tolist(), 3)]
    r = [
        np.linalg.norm(a - b)
        * np.linalg.norm(b - c)
        * np.linalg.norm(c - a)
        / (2 * np.linalg.norm(np.cross(b - a, c - a)))
        for a, b, c in tris
    ]
    assert cx.r_min_m == pytest.approx(min(r), rel=1e-9)
    assert cx.r_max_m == pytest.approx(max(max(r), cx.tet_radius_m.max()), rel=1e-9)
    assert alpha_shape(pts, 1.0).interval == pytest.approx((0.6 * min(r), 1.3 * cx.r_max_m))


def test_face_neighbors_match_a_brute_force_face_count() -> None:
    pts = cloud(14, 60)
    simplices = np.sort(Delaunay(pts).simplices, axis=1)
    neighbors = face_neighbors(simplices, len(pts))
    owners: dict[Face, list[int]] = {}
    for t, tet in enumerate(simplices.tolist()):
        for k in range(4):
            owners.setdefault(tuple(v for j, v in enumerate(tet) if j != k), []).append(t)
    for t, tet in enumerate(simplices.tolist()):
        for k in range(4):
            others = [u for u in owners[tuple(v for j, v in enumerate(tet) if j != k)] if u != t]
            assert neighbors[t, k] == (others[0] if others else -1)


def scan_like(side: int, seed: int) -> npt.NDArray[np.float64]:
    """A jittered 2 mm grid on a noisy plane with a 5 mm step, 10 m from the origin."""
    rng = np.random.default_rng(seed)
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    xy = ij * 2e-3 + rng.normal(0.0, 3e-4, ij.shape)
    z = rng.normal(0.0, 5e-4, len(xy)) + np.where(xy[:, 0] > side * 1e-3, 5e-3, 0.0)
    return np.c_[xy, z] + np.array([2.0, 10.0, 1.5])


def coordinate_faces(points: npt.NDArray[np.float64], faces: npt.NDArray[np.intp]) -> set[object]:
    """Faces as sets of vertex coordinates: equal for duplicates whichever index is kept."""
    return {frozenset(map(tuple, points[f].tolist())) for f in faces}


@needs_cgal
def test_cgal_backend_gives_the_qhull_face_set() -> None:
    pts = scan_like(50, 15)
    # Exact duplicates: each backend keeps one point of a group, not always the same one.
    pts = np.vstack([pts, pts[[7, 300, 7]]])
    qhull = alpha_complex(pts, backend="qhull")
    cgal = alpha_complex(pts, backend="cgal")
    assert (cgal.backend, qhull.backend) == ("cgal", "qhull")
    assert coordinate_faces(pts, cgal.simplices) == coordinate_faces(pts, qhull.simplices)
    for alpha in (0.002, 0.004, 0.01):
        mine, theirs = cgal.shape(alpha).mesh.faces, qhull.shape(alpha).mesh.faces
        assert coordinate_faces(pts, mine) == coordinate_faces(pts, theirs)
    (a_q, _), (a_c, _) = qhull.auto(), cgal.auto()
    assert a_c == pytest.approx(a_q, rel=1e-9)
    shape = cgal.shape(a_c)
    assert coordinate_faces(pts, shape.mesh.faces) == coordinate_faces(
        pts, qhull.shape(a_q).mesh.faces
    )
    assert shape.n_points_outside == 0
    assert {tuple(r) for r in pts[cgal.dropped[:, 0]].tolist()} == {
        tuple(r) for r in pts[[7, 300]].tolist()
    }
    np.testing.assert_array_equal(pts[cgal.dropped[:, 0]], pts[cgal.dropped[:, 1]])


def test_backend_auto_prefers_cgal_when_installed() -> None:
    assert alpha_complex(cloud(16, 30)).backend == ("cgal" if cgal_available() else "qhull")


def test_fixed_alpha_skips_the_component_count_and_auto_reports_it() -> None:
    pts = cloud(17, 40)
    assert alpha_shape(pts, 0.5).n_components is None
    assert alpha_shape(pts, 0.5).search_interval is None
    shape = alpha_shape(pts)
    assert shape.n_components == 1
    assert shape.search_interval is not None


def test_max_outside_lets_a_stray_point_stay_outside() -> None:
    # A flying point 4 m from a unit sphere: covering it takes a huge alpha.
    pts = np.vstack([sphere(600, 0.01, 18), [[5.0, 0.0, 0.0]]])
    strict = alpha_shape(pts)
    loose = alpha_shape(pts, options=AlphaOptions(max_outside=0.005))
    alone = alpha_shape(pts[:-1])
    assert strict.n_points_outside == 0
    assert strict.alpha > 1.5
    assert loose.alpha == pytest.approx(alone.alpha, rel=1e-9)
    assert loose.n_points_outside == 1
    assert loose.n_components == 1
    assert any("allowed" in s.reason for s in loose.search if not s.accepted)


@needs_cgal
def test_cgal_triangulates_an_unpickled_cloud() -> None:
    # An unpickled float64 array has a dtype descriptor diode does not recognise.
    pts = pickle.loads(pickle.dumps(scan_like(20, 19)))
    centred = pts - pts.mean(axis=0)
    tet = tetrahedralize(centred, "cgal")
    reference = tetrahedralize(np.array(centred.tolist()), "qhull")
    assert coordinate_faces(pts, tet.simplices) == coordinate_faces(pts, reference.simplices)
    shape = alpha_shape(pts, 0.004, backend="cgal")
    assert face_set(shape.mesh.faces) == face_set(
        alpha_shape(pts, 0.004, backend="qhull").mesh.faces
    )


def oriented(faces: npt.NDArray[np.intp]) -> set[Face]:
    """Faces with their orientation: each rotated so that its smallest index comes first."""
    out = set()
    for f in faces.tolist():
        i = f.index(min(f))
        out.add(tuple(f[i:] + f[:i]))
    return out


@needs_cgal
@pytest.mark.parametrize("alpha", [0.003, 0.006, 1.0])
def test_boundary_without_neighbours_equals_boundary_across_neighbours(alpha: float) -> None:
    pts = scan_like(30, 20)
    cx = alpha_complex(pts, backend="cgal")
    inner = cx.interior(alpha)
    simplices, positive = cx.simplices, cx.tet_positive
    once = faces_once(simplices, positive, inner)
    assert not cx.tetrahedra.neighbors_known
    across = faces_across(simplices, positive, inner, None, cx.neighbors)
    assert len(once) == len(across) > 0
    assert oriented(once) == oriented(across)
    adjacency = cx._adjacency(alpha)
    assert oriented(
        faces_across(simplices, positive, inner, adjacency.tets, adjacency.neighbors)
    ) == oriented(across)


@needs_cgal
@pytest.mark.parametrize("duplicates", [False, True])
def test_hull_tetrahedra_from_the_convex_hull_match_the_neighbours(duplicates: bool) -> None:
    pts = cloud(21, 300)
    if duplicates:
        pts = np.vstack([pts, pts[ConvexHull(pts).vertices[:3]]])
    centred = pts - pts.mean(axis=0)
    tet = tetrahedralize(centred, "cgal")
    hull = hull_tetrahedra(tet, centred)
    assert not tet.neighbors_known
    np.testing.assert_array_equal(hull, (tet.neighbors < 0).any(axis=1))
    assert np.count_nonzero(tet.neighbors < 0) == tet.n_hull_faces


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("share", [1e-9, 0.5])
def test_component_search_agrees_with_the_forest_of_all_tetrahedra(
    backend: str, share: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A tiny share leaves no fitting candidate within the bound: the whole forest decides.
    monkeypatch.setattr("crackwatch.daemon.alpha.complex.SEARCH_SHARE", share)
    pts = sphere(400, 0.03, 22)
    cx = alpha_complex(pts, backend=backend)
    alpha, steps = cx.auto()
    reference = alpha_complex(pts, backend=backend)
    cand = reference.filtration_m
    cand = cand[cand >= reference.point_alpha_m.max()]
    counts = reference.n_components(cand)
    assert steps[-2].reason.startswith(f"{counts[np.argmax(counts <= 1) - 1]} components")
    assert alpha == cand[np.argmax(counts <= 1)]
    assert cx.shape(alpha, count_components=True).n_components == counts[np.argmax(counts <= 1)]


@pytest.mark.parametrize("floor_share", [0.0, 0.4])
def test_forest_weights_count_the_oracle_components_from_their_floor(floor_share: float) -> None:
    # floor_share 0: no floor (-inf); else weights below a mid filtration value read as it.
    pts = sphere(150, 0.02, 9)
    oracle = Oracle(pts)
    cx = alpha_complex(pts, backend="qhull")
    filtration = np.unique(oracle.radius)
    mids = (filtration[:-1] + filtration[1:]) / 2
    floor = float(mids[int(floor_share * mids.size)]) if floor_share else -np.inf
    forest = forest_weights(cx.tet_radius_m, cx.neighbors, floor)
    assert np.all(np.diff(forest) >= 0)
    radius = np.sort(cx.tet_radius_m)
    for alpha in mids[mids >= floor][::7]:
        n = np.searchsorted(radius, alpha, side="right") - np.searchsorted(
            forest, alpha, side="right"
        )
        assert n == oracle.n_components(alpha)


def test_sorted_rows_equal_numpy_row_sort() -> None:
    # Several blocks and a partial last one; small ids give ties within rows.
    rng = np.random.default_rng(5)
    rows = rng.integers(0, 9, size=(2 * SORT_BLOCK_ROWS + 17, 4))
    out = sorted_rows(rows, np.int32)
    assert out.dtype == np.int32
    np.testing.assert_array_equal(out, np.sort(rows, axis=1))


def test_face_keys_pack_each_face_and_its_tag() -> None:
    """Oracle: face k of a sorted row is the row without column k, tag bit as given."""
    rng = np.random.default_rng(3)
    rows = np.sort(rng.choice(MAX_KEYED_POINTS, size=(500, 4), replace=True), axis=1)
    tag = rng.integers(0, 2, 500).astype(np.uint64)
    face_tag = np.array([0, 1, 0, 1], dtype=np.uint64)
    keys = face_keys(rows, tag, face_tag)
    for k in range(4):
        expected = np.delete(rows, k, axis=1)
        np.testing.assert_array_equal(key_faces(keys[k]), expected)
        np.testing.assert_array_equal(keys[k] & np.uint64(1), tag ^ face_tag[k])
