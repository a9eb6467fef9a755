"""3D alpha shapes of a point cloud: the reconstruction step of the paper, made precise.

The paper's four steps ("Building the Mesh 3D Model"):

1. Delaunay tetrahedralization of the points (scipy / Qhull).
2. The circumradius R of every tetrahedron and r of every triangular face; the interval
   [A, B] = [lam * r_min, mu * r_max].
3. A tetrahedron is interior iff R <= alpha. A face between an interior and an exterior
   tetrahedron, or a convex-hull face of an interior tetrahedron, is a boundary face; the
   boundary faces are the mesh, oriented outward.
4. Automatic alpha: the paper lowers alpha while "the boundary triangles constitute the
   surface" and raises it otherwise. Here that check is a predicate that can be tested in
   linear time: every input point is a vertex of some interior tetrahedron (no point is left
   outside the solid) and the interior tetrahedra form at most `max_components`
   face-connected components. The search runs over the sorted distinct tetrahedron radii
   (the filtration), so Delaunay and radii are computed once.

What this module does not do: it does not repair the result. At the chosen alpha the
boundary is closed (every edge has an even number of faces, since it is the boundary of a
union of tetrahedra) but may be non-manifold where interior tetrahedra touch only along an
edge or at a vertex; `AlphaShape.n_nonmanifold_edges` reports this, and `manifold=True`
adds "no non-manifold edge" to the automatic-alpha predicate (it does not detect tetrahedra
that meet at a single vertex). It does no I/O, knows
nothing of scans, breaks or the store: arrays in, a trimesh out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError

from crackwatch.drivers.errors import GeometryError, InputError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

# Qhull always adds "Qt" (triangulated output) for Delaunay. "Qbb" scales the paraboloid
# coordinate, which keeps nearly planar scans (z spread << x, y spread) well conditioned;
# "Qc" reports the points Qhull drops (near duplicates) instead of losing them silently;
# "Qz" adds a point at infinity so that cospherical inputs such as grids do not fail; "Q12"
# accepts wide facets that thin slabs of scan points produce. No "QJ": it moves points.
DEFAULT_QHULL_OPTIONS = "Qbb Qc Qz Q12"

# Simplices per chunk when computing radii: bounds the (chunk, 3, 3) temporaries.
CHUNK_SIMPLICES = 200_000

# A tetrahedron with |6 V| below this times (longest edge from its first vertex)^3 is flat
# to within float64 round-off of the circumcentre formula; its R is set to inf.
DEGENERATE_REL = 1e-10

# Below this ratio of smallest to largest singular value the cloud is planar (or
# collinear) for any purpose of a 3D triangulation.
PLANAR_REL = 1e-12

# Quantile of the finite radii of off-hull tetrahedra that gives the search's upper end.
UPPER_QUANTILE = 0.99

# Face k of a tetrahedron (v0, v1, v2, v3) is the face opposite vertex k. For a positively
# oriented tetrahedron these orders give normals pointing away from vertex k; for a
# negatively oriented one the last two entries are swapped.
_FACES_POSITIVE = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.intp)
_FACES_BY_SIGN = np.stack([_FACES_POSITIVE, _FACES_POSITIVE[:, [0, 2, 1]]])


class SearchStep(NamedTuple):
    """One evaluation of the automatic-alpha predicate."""

    alpha: float
    accepted: bool
    reason: str


@dataclass(frozen=True, eq=False)
class AlphaComplex:
    """The Delaunay tetrahedralization with its radii: everything alpha-independent.

    Build it once with `alpha_complex`, then call `shape(alpha)` or `auto(...)` as often as
    needed; each call is linear in the number of tetrahedra.

    Attributes:
        points: (n, 3) the input points, metres, input order.
        simplices: (m, 4) point indices of the tetrahedra.
        neighbors: (m, 4) tetrahedron across the face opposite vertex k; -1 on the hull.
        tet_radius_m: (m,) circumradius R; inf for numerically flat tetrahedra.
        tet_positive: (m,) True where (v1-v0, v2-v0, v3-v0) is right-handed.
        point_alpha_m: (n,) the smallest alpha at which the point is a vertex of an interior
            tetrahedron; points that Qhull dropped as near duplicates take the value of
            their nearest vertex.
        dropped_points: (k,) indices of points that are in no tetrahedron (near duplicates).
        r_min_m, r_max_m: smallest and largest finite radius over tetrahedra and faces.
        upper_m: a meaningful upper end for the alpha search, see `alpha_complex`.
        filtration_m: sorted distinct finite tetrahedron radii.
    """

    points: FloatArray
    simplices: IntArray
    neighbors: IntArray
    tet_radius_m: FloatArray
    tet_positive: npt.NDArray[np.bool_]
    point_alpha_m: FloatArray
    dropped_points: IntArray
    r_min_m: float
    r_max_m: float
    upper_m: float
    filtration_m: FloatArray
    # Face adjacency of tetrahedra, each interior face once (u < v).
    _adj_u: IntArray
    _adj_v: IntArray

    def interval(self, lam: float = 0.6, mu: float = 1.3) -> tuple[float, float]:
        """The paper's interval [A, B] = [lam * r_min, mu * r_max], metres."""
        return (lam * self.r_min_m, mu * self.r_max_m)

    def interior(self, alpha: float) -> npt.NDArray[np.bool_]:
        """(m,) True for the interior tetrahedra at alpha (R <= alpha)."""
        return self.tet_radius_m <= alpha

    def boundary_faces(self, alpha: float) -> IntArray:
        """(f, 3) point indices of the boundary faces at alpha, oriented outward."""
        inner = self.interior(alpha)
        nb = self.neighbors
        nb_inner = np.where(nb >= 0, inner[nb], False)
        tet, local = np.nonzero(inner[:, None] & ~nb_inner)
        order = _FACES_BY_SIGN[(~self.tet_positive[tet]).astype(np.intp), local]
        return self.simplices[tet[:, None], order]

    def n_components(self, inner: npt.NDArray[np.bool_]) -> int:
        """Face-connected components among the tetrahedra selected by `inner`."""
        n_inner = int(np.count_nonzero(inner))
        if n_inner == 0:
            return 0
        keep = inner[self._adj_u] & inner[self._adj_v]
        label = np.cumsum(inner) - 1
        u = label[self._adj_u[keep]]
        v = label[self._adj_v[keep]]
        graph = csr_array((np.ones(u.size, dtype=np.int8), (u, v)), shape=(n_inner, n_inner))
        n, _ = connected_components(graph, directed=False)
        return int(n)

    def check(self, alpha: float, max_components: int = 1, manifold: bool = False) -> SearchStep:
        """The automatic-alpha predicate at alpha, with the reason it fails, if it does.

        With `manifold`, the boundary must also have no edge shared by more than two faces.
        """
        outside = self.point_alpha_m > alpha
        n_out = int(np.count_nonzero(outside))
        if n_out:
            first = int(np.argmax(outside))
            return SearchStep(
                alpha, False, f"{n_out} points outside the solid (first: point {first})"
            )
        n_comp = self.n_components(self.interior(alpha))
        if n_comp > max_components:
            return SearchStep(
                alpha, False, f"{n_comp} components of interior tetrahedra > {max_components}"
            )
        if manifold:
            n_bad = _count_nonmanifold_edges(self.boundary_faces(alpha), self.points.shape[0])
            if n_bad:
                return SearchStep(alpha, False, f"{n_bad} non-manifold edges")
        return SearchStep(alpha, True, f"all points inside, {n_comp} component(s)")

    def auto(
        self, lam: float = 0.6, mu: float = 1.3, max_components: int = 1, manifold: bool = False
    ) -> tuple[float, list[SearchStep]]:
        """The automatic alpha and the search steps that found it.

        The candidates are the filtration values inside [A, B]. No value below the largest
        `point_alpha_m` can cover every point, so the search starts there; it then probes
        upward with doubling strides until the predicate holds and bisects the last
        bracket. The result satisfies the predicate and the preceding candidate does not.
        Coverage is monotone in alpha but the component count is not (a new tetrahedron
        can start a new component), so on rare clouds a smaller accepted alpha may exist
        below an earlier rejected one; the search does not look for it.

        Raises:
            GeometryError: no candidate satisfies the predicate.
        """
        lo_m, hi_m = self.interval(lam, mu)
        cand = self.filtration_m[(self.filtration_m >= lo_m) & (self.filtration_m <= hi_m)]
        if cand.size == 0:
            raise GeometryError(
                f"no tetrahedron radius lies in the alpha interval [{lo_m}, {hi_m}]"
            )
        steps: list[SearchStep] = []
        cover_m = float(self.point_alpha_m.max())
        start = int(np.searchsorted(cand, cover_m, side="left"))
        if start > 0:
            steps.append(self.check(float(cand[start - 1]), max_components, manifold))
        if start == cand.size:
            raise GeometryError(
                f"no alpha in [{lo_m}, {hi_m}] leaves every point inside: need {cover_m}"
            )
        bad, probe, stride = start - 1, start, 1
        while True:
            step = self.check(float(cand[probe]), max_components, manifold)
            steps.append(step)
            if step.accepted:
                break
            if probe == cand.size - 1:
                raise GeometryError(
                    f"no alpha in [{lo_m}, {hi_m}] passes the reconstruction check: {step.reason}"
                )
            bad, probe, stride = probe, min(probe + stride, cand.size - 1), stride * 2
        good = probe
        while good - bad > 1:
            mid = (good + bad) // 2
            step = self.check(float(cand[mid]), max_components, manifold)
            steps.append(step)
            if step.accepted:
                good = mid
            else:
                bad = mid
        return float(cand[good]), steps

    def shape(
        self,
        alpha: float,
        *,
        lam: float = 0.6,
        mu: float = 1.3,
        search: list[SearchStep] | None = None,
    ) -> AlphaShape:
        """The alpha shape at a given alpha (metres)."""
        inner = self.interior(alpha)
        faces = self.boundary_faces(alpha)
        mesh = trimesh.Trimesh(vertices=self.points, faces=faces, process=False)
        n_points = self.points.shape[0]
        covered = int(np.count_nonzero(self.point_alpha_m <= alpha))
        return AlphaShape(
            mesh=mesh,
            alpha=float(alpha),
            interval=self.interval(lam, mu),
            search_interval=(float(self.point_alpha_m.max()), self.upper_m),
            vertex_index=np.arange(n_points, dtype=np.intp),
            n_interior_tetrahedra=int(np.count_nonzero(inner)),
            n_tetrahedra=int(inner.size),
            n_components=self.n_components(inner),
            n_points_outside=n_points - covered,
            n_nonmanifold_edges=_count_nonmanifold_edges(faces, n_points),
            search=[] if search is None else search,
        )


@dataclass(frozen=True, eq=False)
class AlphaShape:
    """The result of `alpha_shape`.

    Attributes:
        mesh: the boundary faces; `.vertices` are the input points in input order (points
            on no face stay as unreferenced vertices), faces oriented outward.
        alpha: the alpha used, metres.
        interval: the paper's (A, B) = (lam * r_min, mu * r_max), metres.
        search_interval: (smallest alpha that leaves no point outside, upper end), metres;
            the useful range of alpha for this cloud, see `alpha_complex` for the upper end.
        vertex_index: np.arange(n): mesh vertex i is input point i (the DESIGN.md contract).
        n_interior_tetrahedra, n_tetrahedra: counts at alpha.
        n_components: face-connected components of the interior tetrahedra.
        n_points_outside: points that are a vertex of no interior tetrahedron.
        n_nonmanifold_edges: mesh edges shared by more than two faces (interior tetrahedra
            that meet only along an edge); the mesh is not repaired.
        search: for alpha="auto", the predicate evaluations in order; empty otherwise.
    """

    mesh: trimesh.Trimesh
    alpha: float
    interval: tuple[float, float]
    search_interval: tuple[float, float]
    vertex_index: IntArray
    n_interior_tetrahedra: int
    n_tetrahedra: int
    n_components: int
    n_points_outside: int
    n_nonmanifold_edges: int
    search: list[SearchStep]


def alpha_complex(
    points: npt.ArrayLike, qhull_options: str = DEFAULT_QHULL_OPTIONS
) -> AlphaComplex:
    """Steps 1 and 2: the Delaunay tetrahedralization and all radii.

    The upper end of the search (`upper_m`): the paper's r_max is the largest radius of
    all, and that belongs to a convex-hull sliver (four nearly coplanar hull points whose
    circumsphere can be kilometres wide on a scan), so B = 1.3 r_max says nothing about the
    object. Slivers are not only on the hull: on a noisy plane, four nearly cocircular
    neighbours anywhere give a flat tetrahedron with a huge (hundreds of metres) but valid
    circumsphere. So the upper end is the 99th percentile of the finite R of tetrahedra
    with no convex-hull face (of all finite R if every tetrahedron has one): above it only
    the largest 1% of the inner tetrahedra, slivers, still change class. It is a scale for
    callers (a slider, a sanity check of a given alpha); the automatic search does not
    stop there, it walks up from the smallest alpha that covers every point.

    Raises:
        InputError: points is not an (n, 3) numeric array.
        GeometryError: fewer than 4 points, non-finite coordinates, planar or collinear
            points, or Qhull fails.
    """
    pts = _validated_points(points)
    # Relative coordinates keep Qhull's and the radii's round-off at the scale of the
    # object, not of its distance from the scanner.
    centred = pts - pts.mean(axis=0)
    try:
        tri = Delaunay(centred, qhull_options=qhull_options)
    except QhullError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "no message"
        raise GeometryError(f"Delaunay triangulation failed (Qhull: {first})") from exc
    simplices = np.ascontiguousarray(tri.simplices, dtype=np.intp)
    neighbors = np.ascontiguousarray(tri.neighbors, dtype=np.intp)
    coplanar = np.asarray(tri.coplanar, dtype=np.intp).reshape(-1, 3)
    del tri

    radius, positive, face_min, face_max = _radii(centred, simplices)
    finite = radius[np.isfinite(radius)]
    if finite.size == 0:
        raise GeometryError("every Delaunay tetrahedron is flat: the points are (nearly) planar")
    r_min = float(min(finite.min(), face_min))
    r_max = float(max(finite.max(), face_max))

    n = pts.shape[0]
    point_alpha = np.full(n, np.inf)
    np.minimum.at(point_alpha, simplices.ravel(), np.repeat(radius, 4))
    # A point Qhull dropped sits on top of its nearest vertex: it is inside iff that is.
    point_alpha[coplanar[:, 0]] = point_alpha[coplanar[:, 2]]

    off_hull = ~(neighbors < 0).any(axis=1) & np.isfinite(radius)
    upper = float(np.quantile(radius[off_hull] if off_hull.any() else finite, UPPER_QUANTILE))

    tet_ids = np.arange(simplices.shape[0], dtype=np.intp)[:, None]
    adj_t, adj_k = np.nonzero(neighbors > tet_ids)
    return AlphaComplex(
        points=pts,
        simplices=simplices,
        neighbors=neighbors,
        tet_radius_m=radius,
        tet_positive=positive,
        point_alpha_m=point_alpha,
        dropped_points=np.unique(coplanar[:, 0]),
        r_min_m=r_min,
        r_max_m=r_max,
        upper_m=upper,
        filtration_m=np.unique(finite),
        _adj_u=adj_t.astype(np.intp),
        _adj_v=neighbors[adj_t, adj_k],
    )


def alpha_shape(
    points: npt.ArrayLike,
    alpha: float | Literal["auto"] = "auto",
    *,
    lam: float = 0.6,
    mu: float = 1.3,
    max_components: int = 1,
    manifold: bool = False,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
) -> AlphaShape:
    """The alpha shape of `points` ((n, 3), metres) at `alpha` (metres) or chosen by "auto".

    A given alpha is used as is, even outside the paper's interval [A, B] (below A the mesh
    is empty, above the largest finite radius it is the convex hull less flat slivers).
    "auto" picks the smallest candidate radius found by `AlphaComplex.auto`: every point a
    vertex of an interior tetrahedron and at most `max_components` components.

    Raises:
        InputError: bad alpha, lam, mu, max_components or points array shape.
        GeometryError: see `alpha_complex`; for "auto" also when no alpha passes the check.
    """
    for name, value in (("lam", lam), ("mu", mu)):
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise InputError(f"alpha_shape: {name} must be a positive finite number, got {value!r}")
    if isinstance(max_components, bool) or not isinstance(max_components, int | np.integer):
        raise InputError(f"alpha_shape: max_components must be an integer, got {max_components!r}")
    if max_components < 1:
        raise InputError(f"alpha_shape: max_components must be >= 1, got {max_components}")
    if isinstance(alpha, str):
        if alpha != "auto":
            raise InputError(f"alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    elif isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise InputError(f"alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    elif not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"alpha_shape: alpha must be positive and finite, got {alpha!r}")

    cx = alpha_complex(points, qhull_options)
    if alpha == "auto":
        chosen, steps = cx.auto(lam, mu, int(max_components), bool(manifold))
        return cx.shape(chosen, lam=lam, mu=mu, search=steps)
    return cx.shape(float(alpha), lam=lam, mu=mu)


def _validated_points(points: npt.ArrayLike) -> FloatArray:
    try:
        pts = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"alpha_shape: points must be a numeric (n, 3) array ({exc})") from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"alpha_shape: points must have shape (n, 3), got {pts.shape}")
    if pts.shape[0] < 4:
        raise GeometryError(
            f"alpha_shape: need at least 4 points for a 3D shape, got {pts.shape[0]}"
        )
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise GeometryError(
            f"alpha_shape: {int(bad.sum())} points have non-finite coordinates "
            f"(first: point {int(np.argmax(bad))})"
        )
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if sv[0] == 0.0 or sv[2] <= PLANAR_REL * sv[0]:
        kind = (
            "all the same point"
            if sv[0] == 0.0
            else ("collinear" if sv[1] <= PLANAR_REL * sv[0] else "planar")
        )
        raise GeometryError(f"alpha_shape: the points are {kind}; a 3D shape needs volume")
    return pts


def _radii(
    pts: FloatArray, simplices: IntArray
) -> tuple[FloatArray, npt.NDArray[np.bool_], float, float]:
    """Circumradius and orientation of every tetrahedron; min and max finite face radius.

    Works chunk by chunk on separate x, y, z arrays (contiguous, unlike the columns of a
    (k, 3) array), in coordinates relative to each simplex's first vertex. A face shared by
    two tetrahedra is evaluated twice, which leaves the min and max unchanged and is cheaper
    than finding each face once.
    """
    m = simplices.shape[0]
    radius = np.empty(m)
    positive = np.empty(m, dtype=bool)
    face_min2, face_max2 = np.inf, 0.0
    xyz = np.ascontiguousarray(pts.T)
    for start in range(0, m, CHUNK_SIMPLICES):
        s = simplices[start : start + CHUNK_SIMPLICES]
        p0 = [coord[s[:, 0]] for coord in xyz]
        a, b, c = (
            [coord[s[:, j]] - o for coord, o in zip(xyz, p0, strict=True)] for j in (1, 2, 3)
        )
        del p0
        aa, bb, cc = _norm2(a), _norm2(b), _norm2(c)
        bxc, cxa, axb = _cross(b, c), _cross(c, a), _cross(a, b)
        det = _dot(a, bxc)
        num = [aa * x + bb * y + cc * z for x, y, z in zip(bxc, cxa, axb, strict=True)]
        flat = np.abs(det) <= DEGENERATE_REL * np.maximum(np.maximum(aa, bb), cc) ** 1.5
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.sqrt(_norm2(num)) / (2.0 * np.abs(det))
        r[flat] = np.inf
        radius[start : start + s.shape[0]] = r
        positive[start : start + s.shape[0]] = det > 0
        del num, r, flat

        # Triangle circumradius: r^2 = (product of squared edges) / (4 |normal|^2).
        # The face opposite v0 has normal (b-a) x (c-a) = bxc + cxa + axb.
        ab2, bc2, ca2 = _norm2(_sub(a, b)), _norm2(_sub(b, c)), _norm2(_sub(c, a))
        n0 = [x + y + z for x, y, z in zip(bxc, cxa, axb, strict=True)]
        for normal, e1, e2, e3 in (
            (n0, ab2, bc2, ca2),
            (bxc, bb, cc, bc2),
            (cxa, cc, aa, ca2),
            (axb, aa, bb, ab2),
        ):
            nn = _norm2(normal)
            longest = np.maximum(np.maximum(e1, e2), e3)
            ok = nn > (DEGENERATE_REL * longest) ** 2
            r2 = (e1 * e2 * e3)[ok] / (4.0 * nn[ok])
            if r2.size:
                face_min2 = min(face_min2, float(r2.min()))
                face_max2 = max(face_max2, float(r2.max()))
    return radius, positive, float(np.sqrt(face_min2)), float(np.sqrt(face_max2))


Vec = list[FloatArray]


def _dot(u: Vec, v: Vec) -> FloatArray:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _norm2(u: Vec) -> FloatArray:
    return _dot(u, u)


def _sub(u: Vec, v: Vec) -> Vec:
    return [x - y for x, y in zip(u, v, strict=True)]


def _cross(u: Vec, v: Vec) -> Vec:
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def _count_nonmanifold_edges(faces: IntArray, n_points: int) -> int:
    """Edges of the face set used by more than two faces."""
    if faces.shape[0] == 0:
        return 0
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e.sort(axis=1)
    key = e[:, 0].astype(np.int64) * n_points + e[:, 1]
    _, counts = np.unique(key, return_counts=True)
    return int(np.count_nonzero(counts > 2))
