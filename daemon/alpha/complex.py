"""The alpha complex of a point cloud: Delaunay tetrahedra, their radii, shapes at any alpha.

`alpha_complex` triangulates once and computes every radius; `AlphaComplex.shape(alpha)`
classifies the tetrahedra (interior iff R <= alpha) and returns the boundary faces as an
outward mesh; `AlphaComplex.auto` finds the automatic alpha (the predicate and why the
search is exact: docs/alpha-shapes.md).

What this module does not do: it does not repair the mesh, does no I/O, knows nothing of
scans, breaks or the store, and does not tile (`tiled`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.alpha.checks import validated_points
from crackwatch.daemon.alpha.components import (
    Adjacency,
    component_count,
    forest_weights,
    less,
)
from crackwatch.daemon.alpha.delaunay import (
    DEFAULT_QHULL_OPTIONS,
    MAX_KEYED_POINTS,
    IndexArray,
    Tetrahedralization,
    face_neighbors,
    hull_tetrahedra,
    resolve_backend,
    tetrahedralize,
)
from crackwatch.daemon.alpha.faces import count_nonmanifold_edges, faces_across, faces_once
from crackwatch.daemon.alpha.kernels import radii
from crackwatch.daemon.alpha.pages import with_small_pages
from crackwatch.daemon.alpha.search import (
    NotCovered,
    SearchStep,
    TooManyComponents,
    accept,
    accepted_reason,
    allowed_outside,
    components_reason,
    first_fit,
    gallop_bisect,
    outside_reason,
)
from crackwatch.daemon.alpha.shape import AlphaShape
from crackwatch.daemon.alpha.surface import (
    TriangleTable,
    edge_forest,
    point_values,
    seen_faces,
    triangle_table,
)
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError

# Quantile of the finite radii of off-hull tetrahedra that gives the search's upper end.
UPPER_QUANTILE = 0.99

# Share of the tetrahedra not yet interior at the covering alpha that the component search
# takes in at once (the adjacency it needs costs in proportion); the rest only if no
# candidate up to there has few enough components.
SEARCH_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class AlphaComplex:
    """The Delaunay tetrahedralization with its radii: everything alpha-independent.

    Build it once with `alpha_complex`, then call `shape(alpha)` or `auto(...)` as often as
    needed; `shape` is linear in the number of tetrahedra (plus one sort of the faces of
    the interior tetrahedra where the backend gives no neighbours). The neighbours (CGAL),
    the per-point alphas, the filtration, the component counts and `upper_m` are computed
    on first use only, so a fixed-alpha shape never pays for them.

    Attributes:
        points: (n, 3) the input points, metres, input order.
        tetrahedra: the Delaunay tetrahedralization (`delaunay`).
        tet_radius_m: (m,) circumradius R; inf for numerically flat tetrahedra.
        tet_positive: (m,) True where (v1-v0, v2-v0, v3-v0) is right-handed.
        r_min_m, r_max_m: smallest and largest finite radius over tetrahedra and faces.
    """

    points: FloatArray
    tetrahedra: Tetrahedralization
    tet_radius_m: FloatArray
    tet_positive: BoolArray
    r_min_m: float
    r_max_m: float
    # Component counts (by alpha) and the widest face adjacency found so far: caches.
    _counts: dict[float, int] = field(default_factory=dict, repr=False)
    _adjacencies: list[Adjacency] = field(default_factory=list, repr=False)

    @property
    def simplices(self) -> IndexArray:
        """(m, 4) point indices of the tetrahedra."""
        return self.tetrahedra.simplices

    @property
    def neighbors(self) -> IndexArray:
        """(m, 4) tetrahedron across the face opposite vertex k; -1 on the hull."""
        return self.tetrahedra.neighbors

    @property
    def dropped(self) -> IndexArray:
        """(k, 2) rows (point, vertex): input points in no tetrahedron (near duplicates)."""
        return self.tetrahedra.dropped

    @property
    def backend(self) -> str:
        """The Delaunay backend used, "qhull" or "cgal"."""
        return self.tetrahedra.backend

    @cached_property
    def upper_m(self) -> float:
        """A meaningful upper end for alpha, metres: above it only slivers change class.

        The 99th percentile (UPPER_QUANTILE) of the finite R of tetrahedra with no
        convex-hull face (of all finite R if every tetrahedron has one); why not the
        paper's r_max: docs/alpha-shapes.md. The manifold search stops there; it is also a
        scale for callers (a slider, a sanity check).
        """
        hull = hull_tetrahedra(self.tetrahedra, self.points - self.points.mean(axis=0))
        on_hull = np.sort(self.tet_radius_m[hull])
        on_hull = on_hull[np.isfinite(on_hull)]
        # A quantile depends on the multiset only: the sorted finite radii less those of the
        # hull tetrahedra (few) stand for a masked copy of all radii.
        radius = self._sorted_radius_m
        if on_hull.size < radius.size:
            radius = less(radius, on_hull)
        return float(np.quantile(radius, UPPER_QUANTILE))

    def interval(self, lam: float = 0.6, mu: float = 1.3) -> tuple[float, float]:
        """The paper's interval [A, B] = [lam * r_min, mu * r_max], metres."""
        return (lam * self.r_min_m, mu * self.r_max_m)

    @cached_property
    def point_alpha_m(self) -> FloatArray:
        """(n,) the smallest alpha at which each point is inside.

        A point is inside when it is a vertex of an interior tetrahedron; a near duplicate
        that the triangulator merged counts through the vertex it sits on.
        """
        point_alpha = np.full(self.points.shape[0], np.inf)
        for column in self.simplices.T:
            np.minimum.at(point_alpha, column, self.tet_radius_m)
        point_alpha[self.dropped[:, 0]] = point_alpha[self.dropped[:, 1]]
        return point_alpha

    @cached_property
    def _sorted_radius_m(self) -> FloatArray:
        r = self.tet_radius_m
        return np.sort(r[np.isfinite(r)])

    @cached_property
    def filtration_m(self) -> FloatArray:
        """The sorted distinct finite tetrahedron radii: where the alpha shape changes."""
        s = self._sorted_radius_m
        return s[np.r_[True, s[1:] != s[:-1]]]

    @cached_property
    def _forest_m(self) -> FloatArray:
        """Sorted edge weights of a minimum spanning forest of the face adjacency.

        Tetrahedra u, v sharing a face are joined at max(R_u, R_v), the alpha from which
        both are interior. By Kruskal's construction, the forest edges of weight <= alpha
        span every component of the interior tetrahedra at alpha, so components(alpha)
        is #{R <= alpha} - #{forest edges <= alpha}.
        """
        return forest_weights(self.tet_radius_m, self.neighbors)

    def _adjacency(self, upper_m: float) -> Adjacency:
        """The face adjacency among the tetrahedra with R <= upper_m (the last one if wider)."""
        if self._adjacencies and self._adjacencies[-1].upper_m >= upper_m:
            return self._adjacencies[-1]
        tets = np.flatnonzero(self.tet_radius_m <= upper_m)
        # np.take: rows of a (m, 4) array faster than by indexing.
        if self.tetrahedra.neighbors_known:
            position = np.full(self.simplices.shape[0] + 1, -1, dtype=self.simplices.dtype)
            position[tets] = np.arange(tets.size, dtype=position.dtype)
            # nb == -1 reads the last entry, which is -1.
            neighbors = np.take(position, np.take(self.neighbors, tets, axis=0))
        else:
            rows = np.take(self.simplices, tets, axis=0)
            neighbors = face_neighbors(rows, self.points.shape[0])
        adjacency = Adjacency(upper_m, tets, neighbors)
        # Only the widest is kept: it serves every alpha up to its bound.
        self._adjacencies[:] = [adjacency]
        return adjacency

    def _components_from(
        self, cand: FloatArray, max_components: int
    ) -> tuple[npt.NDArray[np.intp], int]:
        """Component counts at the candidates `cand` (ascending) up to the first that fits.

        Returns the counts and how many candidates they cover (all of them, or up to and
        including the first with at most `max_components`). Exact: the minimum spanning
        forest of the tetrahedra up to a bound (`SEARCH_SHARE` of those still exterior at
        cand[0]) gives every count up to the bound, and only if none fits there does the
        forest of all tetrahedra decide.
        """
        radius = self._sorted_radius_m
        k0 = int(np.searchsorted(radius, float(cand[0]), side="right"))
        k_upper = min(radius.size, k0 + int(np.ceil(SEARCH_SHARE * (radius.size - k0))))
        upper = min(float(radius[k_upper - 1]), float(cand[-1]))
        adjacency = self._adjacency(upper)
        # Faces towards the tetrahedra left out read as hull faces: those are exterior at
        # every alpha <= upper, so the forest below upper is that of all tetrahedra.
        forest = forest_weights(
            self.tet_radius_m[adjacency.tets], adjacency.neighbors, float(cand[0])
        )
        within = cand[: int(np.searchsorted(cand, upper, side="right"))]
        comp = np.searchsorted(radius, within, side="right") - np.searchsorted(
            forest, within, side="right"
        )
        fits = comp <= max_components
        if fits.any():
            end = int(np.argmax(fits)) + 1
            return comp[:end], end
        comp = self.n_components(cand)
        fits = comp <= max_components
        end = int(np.argmax(fits)) + 1 if fits.any() else cand.size
        return comp[:end], end

    def interior(self, alpha: float) -> BoolArray:
        """(m,) True for the interior tetrahedra at alpha (R <= alpha)."""
        return self.tet_radius_m <= alpha

    @with_small_pages
    def boundary_faces(self, alpha: float) -> IndexArray:
        """(f, 3) point indices of the boundary faces at alpha, oriented outward."""
        return self._faces(alpha, self.interior(alpha))

    def _faces(self, alpha: float, inner: BoolArray) -> IndexArray:
        """The boundary faces at alpha (`inner` is its interior) by the cheapest way known."""
        simplices, positive = self.simplices, self.tet_positive
        if self.tetrahedra.neighbors_known:
            return faces_across(simplices, positive, inner, None, self.neighbors)
        if self._adjacencies and alpha <= self._adjacencies[-1].upper_m:
            adjacency = self._adjacencies[-1]
            return faces_across(simplices, positive, inner, adjacency.tets, adjacency.neighbors)
        if self.points.shape[0] <= MAX_KEYED_POINTS:
            return faces_once(simplices, positive, inner)
        return faces_across(simplices, positive, inner, None, self.neighbors)

    @with_small_pages
    def n_components(self, alpha: float | FloatArray) -> npt.NDArray[np.intp]:
        """Face-connected components of the interior tetrahedra at each alpha given."""
        a = np.asarray(alpha, dtype=np.float64)
        if a.ndim == 0:
            return np.asarray(self._count_components(float(a)))
        n_inner = np.searchsorted(self._sorted_radius_m, a, side="right")
        return n_inner - np.searchsorted(self._forest_m, a, side="right")

    def _count_components(self, alpha: float) -> int:
        counts = self._counts
        if alpha not in counts:
            if "_forest_m" in self.__dict__:
                counts[alpha] = int(self.n_components(np.array([alpha]))[0])
            else:
                counts[alpha] = component_count(self.tet_radius_m, self._adjacency(alpha), alpha)
        return counts[alpha]

    def n_outside(self, alpha: float, inner: BoolArray | None = None) -> int:
        """Input points that are inside no interior tetrahedron at alpha."""
        if "point_alpha_m" in self.__dict__:
            return int(np.count_nonzero(self.point_alpha_m > alpha))
        inside = np.zeros(self.points.shape[0], dtype=bool)
        inside[self.simplices[self.interior(alpha) if inner is None else inner].ravel()] = True
        inside[self.dropped[:, 0]] = inside[self.dropped[:, 1]]
        return int(inside.size - np.count_nonzero(inside))

    @with_small_pages
    def check(
        self,
        alpha: float,
        max_components: int = 1,
        manifold: bool = False,
        max_outside: float = 0.0,
    ) -> SearchStep:
        """P(alpha) (docs/alpha-shapes.md) evaluated directly, with why it fails if it does."""
        allowed = allowed_outside(max_outside, self.points.shape[0])
        n_out = self.n_outside(alpha)
        if n_out > allowed:
            return SearchStep(alpha, False, outside_reason(n_out, allowed))
        n_comp = int(self.n_components(alpha))
        if n_comp > max_components:
            return SearchStep(alpha, False, components_reason(n_comp, max_components))
        if manifold:
            n_bad = count_nonmanifold_edges(self.boundary_faces(alpha))
            if n_bad:
                return SearchStep(alpha, False, f"{n_bad} non-manifold edges")
        return SearchStep(alpha, True, accepted_reason(n_out, n_comp, manifold))

    @with_small_pages
    def auto(
        self,
        lam: float = 0.6,
        mu: float = 1.3,
        max_components: int = 1,
        manifold: bool = False,
        max_outside: float = 0.0,
    ) -> tuple[float, list[SearchStep]]:
        """The automatic alpha (docs/alpha-shapes.md) and the steps that found it.

        The steps: the candidate just below the coverage alpha (rejected: points outside),
        the candidate just below the first one with few enough components (rejected: its
        count), then, with `manifold`, every non-manifold probe, and last the accepted one.

        Raises:
            GeometryError: no candidate in [A, B] (for `manifold`, in [A, upper_m])
                satisfies the predicate.
        """
        lo_m, hi_m = self.interval(lam, mu)
        cand = self.filtration_m
        cand = cand[np.searchsorted(cand, lo_m) : np.searchsorted(cand, hi_m, side="right")]
        if cand.size == 0:
            raise GeometryError(
                f"no tetrahedron radius lies in the alpha interval [{lo_m}, {hi_m}]"
            )
        allowed = allowed_outside(max_outside, self.points.shape[0])

        def count(c: FloatArray) -> npt.NDArray[np.intp]:
            # The manifold search needs the count at every candidate: the whole forest.
            return self.n_components(c) if manifold else self._components_from(c, max_components)[0]

        try:
            found = first_fit(cand, self.point_alpha_m, allowed, count, max_components)
        except NotCovered as exc:
            raise GeometryError(f"no alpha in [{lo_m}, {hi_m}] {exc}") from None
        except TooManyComponents as exc:
            raise GeometryError(f"no alpha in [{lo_m}, {hi_m}] {exc}") from None
        # Counts the search saw are kept: the shape at the answer reports them for free.
        for offset in range(max(found.first - 1, 0), found.first + 1):
            self._counts[float(cand[found.start + offset])] = int(found.counts[offset])
        if not manifold:
            return accept(found, cand, self.point_alpha_m)
        pool = cand[found.start :][found.fits]
        pool = pool[pool <= max(self.upper_m, float(pool[0]))]
        try:
            return gallop_bisect(pool, self._manifold_probe, list(found.steps))
        except LookupError as exc:
            raise GeometryError(
                f"no alpha up to {pool[-1]} m (the sliver-free upper end) gives a manifold"
                f" boundary: {exc}"
            ) from None

    def _manifold_probe(self, alpha: float) -> SearchStep:
        """The manifold part of the predicate at a candidate that meets the others."""
        n_bad = count_nonmanifold_edges(self.boundary_faces(alpha))
        if n_bad:
            return SearchStep(alpha, False, f"{n_bad} non-manifold edges")
        n_out = int(np.count_nonzero(self.point_alpha_m > alpha))
        n_comp = int(self.n_components(alpha))
        return SearchStep(alpha, True, accepted_reason(n_out, n_comp, True))

    @with_small_pages
    def shape(
        self,
        alpha: float,
        *,
        lam: float = 0.6,
        mu: float = 1.3,
        search: list[SearchStep] | None = None,
        count_components: bool = False,
    ) -> AlphaShape:
        """The alpha shape (the solid's boundary, outward) at a given alpha (metres).

        `count_components` also fills `AlphaShape.n_components`, which costs one pass over
        the face adjacency of the interior tetrahedra unless `auto` counted it already.
        """
        inner = self.interior(alpha)
        faces = self._faces(alpha, inner)
        return self._shape(alpha, inner, faces, (lam, mu), search, count_components)

    @cached_property
    def triangles(self) -> TriangleTable:
        """Every triangle once with its alpha value (`surface`): computed on first use."""
        centred = self.points - self.points.mean(axis=0)
        return triangle_table(centred, self.simplices, self.neighbors, self.tet_radius_m)

    @cached_property
    def surface_point_alpha_m(self) -> FloatArray:
        """(n,) the smallest alpha at which each point is a vertex of a complex triangle."""
        return point_values(self.triangles, self.point_alpha_m, self.dropped)

    @cached_property
    def _graph_point_alpha_m(self) -> FloatArray:
        """Sorted `surface_point_alpha_m` of the points that are vertices (no duplicates)."""
        vertex = np.ones(self.points.shape[0], dtype=bool)
        vertex[self.dropped[:, 0]] = False
        return np.sort(self.surface_point_alpha_m[vertex])

    def surface_components(self, cand: FloatArray, max_components: int) -> npt.NDArray[np.intp]:
        """Vertex-connected components of the complex's triangles at the ascending `cand`,
        up to the first with at most `max_components` (all of them if none has).

        Exact: components(alpha) = #{vertices on a triangle} - #{forest edges <= alpha}, the
        forest (`surface.edge_forest`) taken up to a bound that doubles from 2 cand[0]
        until a candidate fits or the bound passes the last candidate.
        """
        covered = self._graph_point_alpha_m
        bound = 2.0 * float(cand[0])
        while True:
            forest = edge_forest(self.triangles, bound, self.points.shape[0])
            within = cand[: int(np.searchsorted(cand, bound, side="right"))]
            comp = np.searchsorted(covered, within, side="right") - np.searchsorted(
                forest, within, side="right"
            )
            if within.size == cand.size:
                return comp
            fits = comp <= max_components
            if fits.any():
                return comp[: int(np.argmax(fits)) + 1]
            bound *= 2.0

    @with_small_pages
    def surface_auto(
        self,
        lam: float = 0.6,
        mu: float = 1.3,
        max_components: int = 1,
        max_outside: float = 0.0,
    ) -> tuple[float, list[SearchStep]]:
        """The surface's automatic alpha (docs/alpha-shapes.md) and the steps that found it:
        the smallest triangle value in [A, B] at which at most `max_outside` of the points
        are on no triangle of the complex and the triangles form at most `max_components`
        vertex-connected components.

        Raises:
            GeometryError: no such alpha in [A, B].
        """
        lo_m, hi_m = self.interval(lam, mu)
        values = self.triangles.value_m
        cand = np.unique(values[(values >= lo_m) & (values <= hi_m)])
        allowed = allowed_outside(max_outside, self.points.shape[0])

        def count(c: FloatArray) -> npt.NDArray[np.intp]:
            return self.surface_components(c, max_components)

        point_alpha = self.surface_point_alpha_m
        try:
            found = first_fit(cand, point_alpha, allowed, count, max_components)
        except (NotCovered, TooManyComponents) as exc:
            raise GeometryError(f"no alpha in [{lo_m}, {hi_m}] {exc}") from None
        return accept(found, cand, point_alpha)

    @with_small_pages
    def surface(
        self,
        alpha: float,
        viewpoint_m: FloatArray,
        *,
        lam: float = 0.6,
        mu: float = 1.3,
        search: list[SearchStep] | None = None,
    ) -> AlphaShape:
        """The surface at a given alpha (`surface.seen_faces`): the solid's boundary faces that
        face `viewpoint_m` ((3,), metres, the points' frame: the scanner), the singular
        triangles and the back faces that hold a point the others leave out, every face's
        normal towards the viewpoint. `n_points_outside` counts
        the points on no face of this mesh."""
        inner = self.interior(alpha)
        mean = self.points.mean(axis=0)
        centred = self.points - mean
        view = np.asarray(viewpoint_m, dtype=np.float64) - mean
        outward = self._faces(alpha, inner)
        singular = self.triangles.faces[self.triangles.singular(self.tet_radius_m, alpha)]
        faces = seen_faces(centred, outward, singular.astype(outward.dtype), view)
        shape = self._shape(alpha, inner, faces, (lam, mu), search, False)
        on_mesh = np.zeros(self.points.shape[0], dtype=bool)
        on_mesh[faces.ravel()] = True
        on_mesh[self.dropped[:, 0]] = on_mesh[self.dropped[:, 1]]
        interval = (float(self.surface_point_alpha_m.max()), self.upper_m) if search else None
        return dataclasses.replace(
            shape,
            kind="surface",
            orientation="towards_scanner",
            n_points_outside=int(on_mesh.size - np.count_nonzero(on_mesh)),
            search_interval=interval,
        )

    def _shape(
        self,
        alpha: float,
        inner: BoolArray,
        faces: IndexArray,
        lam_mu: tuple[float, float],
        search: list[SearchStep] | None,
        count_components: bool,
    ) -> AlphaShape:
        mesh = trimesh.Trimesh(vertices=self.points, faces=faces, process=False)
        n_points = self.points.shape[0]
        return AlphaShape(
            mesh=mesh,
            alpha=float(alpha),
            interval=self.interval(*lam_mu),
            search_interval=(self._cover_alpha_m(), self.upper_m) if search else None,
            vertex_index=np.arange(n_points, dtype=np.intp),
            n_interior_tetrahedra=int(np.count_nonzero(inner)),
            n_tetrahedra=int(inner.size),
            n_components=int(self.n_components(alpha)) if count_components else None,
            n_points_outside=self.n_outside(alpha, inner),
            n_nonmanifold_edges=count_nonmanifold_edges(faces),
            search=[] if search is None else search,
            backend=self.backend,
        )

    def _cover_alpha_m(self) -> float:
        return float(self.point_alpha_m.max())


@with_small_pages
def alpha_complex(
    points: npt.ArrayLike,
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
    backend: str = "auto",
) -> AlphaComplex:
    """Steps 1 and 2: the Delaunay tetrahedralization and all radii.

    The meaningful upper end of alpha is `AlphaComplex.upper_m`, computed on first use.
    `backend` is "auto" (CGAL when diode is installed, else Qhull), "qhull" or "cgal";
    `qhull_options` applies to Qhull only.

    Raises:
        InputError: points is not an (n, 3) numeric array; unknown or missing backend.
        GeometryError: fewer than 4 points, non-finite coordinates, planar or collinear
            points, or the triangulation fails.
    """
    return complex_of(validated_points(points, copy=True), resolve_backend(backend), qhull_options)


@with_small_pages
def complex_of(pts: FloatArray, backend: str, qhull_options: str) -> AlphaComplex:
    """`alpha_complex` of validated points `pts` with a concrete `backend`."""
    # Relative coordinates keep the triangulator's and the radii's round-off at the scale
    # of the object, not of its distance from the scanner.
    centred = pts - pts.mean(axis=0)
    tet = tetrahedralize(centred, backend, qhull_options)
    radius, positive, face_min, face_max = radii(centred, tet.simplices)
    del centred
    finite = np.isfinite(radius)
    if not finite.any():
        raise GeometryError("every Delaunay tetrahedron is flat: the points are (nearly) planar")
    r_min = float(min(radius.min(), face_min))
    r_max = float(max(radius.max(where=finite, initial=0.0), face_max))
    return AlphaComplex(
        points=pts,
        tetrahedra=tet,
        tet_radius_m=radius,
        tet_positive=positive,
        r_min_m=r_min,
        r_max_m=r_max,
    )
