"""3D alpha shapes of a point cloud: the reconstruction step of the paper, made precise.

The paper's four steps ("Building the Mesh 3D Model"):

1. Delaunay tetrahedralization of the points (`crackwatch.daemon.delaunay`: Qhull by
   default, CGAL when the optional `diode` package is installed; same tetrahedra).
2. The circumradius R of every tetrahedron and r of every triangular face; the interval
   [A, B] = [lam * r_min, mu * r_max].
3. A tetrahedron is interior iff R <= alpha. A face between an interior and an exterior
   tetrahedron, or a convex-hull face of an interior tetrahedron, is a boundary face; the
   boundary faces are the mesh, oriented outward (away from their interior tetrahedron).
   Equivalently, the faces that occur once among the faces of the interior tetrahedra:
   that is how they are found where the backend gives no neighbours (CGAL), with one sort.
4. Automatic alpha: the paper lowers alpha while "the boundary triangles constitute the
   surface" and raises it otherwise. Here that is the predicate P(alpha), all of:

   a. coverage: at most `max_outside` (a fraction) of the input points are left outside,
      a point being inside when it is a vertex of an interior tetrahedron (a near
      duplicate that the triangulator merged counts through the vertex it sits on);
   b. the interior tetrahedra form at most `max_components` face-connected components;
   c. only with `manifold=True`: no boundary edge is shared by more than two boundary faces.

   The answer is the smallest filtration value (sorted distinct finite R) in [A, B] with
   P. (a) is monotone, and the smallest alpha meeting it is read off the per-point alphas.
   (b) is not monotone (a new tetrahedron can start a component), but the component count
   of every alpha at once follows from a minimum spanning forest of the tetrahedra's face
   adjacency weighted by max(R_u, R_v) (Kruskal: components(alpha) = #{R <= alpha} -
   #{forest edges <= alpha}). Only alphas from the covering one a0 on matter, so the
   forest is taken over the tetrahedra below a bound only (a0 plus half of those still
   exterior at a0, `SEARCH_SHARE`; the forest of everything if nothing fits there), with
   every weight below a0 read as a0 (which leaves the counts from a0 on unchanged and
   spares sorting the tetrahedra below a0): the adjacency is needed among the tetrahedra
   below the bound only. So the smallest alpha meeting (a) and (b) is found exactly, with
   searches in sorted arrays and no walk among the hull slivers at all. (c) needs the
   count at every candidate (the whole forest) and is evaluated by galloping and
   bisection over the candidates that meet (a) and (b), one linear pass a step, never
   above `upper_m` (where only slivers still change class); (c) is not monotone either,
   so its result is a transition (rejected at the preceding candidate, accepted at the
   result), not always the smallest.

Why (c) is optional: the boundary of a union of tetrahedra is always closed (every edge
has an even number of faces) but at a covering alpha it is usually not manifold where
interior tetrahedra touch only along an edge or at a vertex. Measurement only walks the
mesh's edges (`edges_unique`), which a non-manifold edge does not disturb, while the
larger alpha that (c) needs bridges narrow breaks; so the pipeline leaves it off.
`AlphaShape.n_nonmanifold_edges` reports such edges; vertex-only contacts are not detected.

What this module does not do: it does not repair the mesh, does no I/O, and knows nothing
of scans, breaks or the store: arrays in, a trimesh out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from crackwatch.daemon.delaunay import (
    DEFAULT_QHULL_OPTIONS,
    MAX_KEYED_POINTS,
    IndexArray,
    Tetrahedralization,
    face_keys,
    face_neighbors,
    hull_tetrahedra,
    key_faces,
    resolve_backend,
    tetrahedralize,
)
from crackwatch.daemon.pages import with_small_pages
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

__all__ = [
    "DEFAULT_QHULL_OPTIONS",
    "AlphaComplex",
    "AlphaShape",
    "SearchStep",
    "alpha_complex",
    "alpha_shape",
]


# Simplices per chunk when computing radii: small enough that the few dozen (chunk,)
# temporaries of a chunk stay in the core's caches (measured 25% faster than chunks of
# 131072 at 1M points), and memory bounded whatever the size of the scan.
CHUNK_SIMPLICES = 16_384

# A tetrahedron with |6 V| below this times (longest edge from its first vertex)^3 is flat
# to within float64 round-off of the circumcentre formula; its R is set to inf.
DEGENERATE_REL = 1e-10

# Below this ratio of smallest to largest singular value the cloud is planar (or
# collinear) for any purpose of a 3D triangulation.
PLANAR_REL = 1e-12

# Quantile of the finite radii of off-hull tetrahedra that gives the search's upper end.
UPPER_QUANTILE = 0.99

# Share of the tetrahedra not yet interior at the covering alpha that the component search
# takes in at once (the adjacency it needs costs in proportion); the rest only if no
# candidate up to there has few enough components.
SEARCH_SHARE = 0.5

# Face k of a tetrahedron (v0, v1, v2, v3) is the face opposite vertex k. For a positively
# oriented tetrahedron these orders give normals pointing away from vertex k; for a
# negatively oriented one the last two entries are swapped.
_FACES_POSITIVE = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.intp)
_FACES_BY_SIGN = np.stack([_FACES_POSITIVE, _FACES_POSITIVE[:, [0, 2, 1]]])
# 1 where _FACES_POSITIVE[k] is an odd permutation of the ascending face (`_faces_once`).
_ODD_FACE = np.array([0, 1, 0, 1], dtype=np.uint64)


class SearchStep(NamedTuple):
    """One evaluation of the automatic-alpha predicate: the alpha and why it passed or not."""

    alpha: float
    accepted: bool
    reason: str


@dataclass(frozen=True, eq=False)
class _Adjacency:
    """Face adjacency among the tetrahedra with R <= upper_m: exact for every alpha up to it.

    A face towards a tetrahedron left out (R > upper_m, exterior at any such alpha) counts
    as a hull face, which is all that classification and components need.
    """

    upper_m: float
    tets: IndexArray  # (k,) ascending indices of the tetrahedra kept
    neighbors: IndexArray  # (k, 4) positions in `tets` across each face; -1: hull or left out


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
        tetrahedra: the Delaunay tetrahedralization (`crackwatch.daemon.delaunay`).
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
    _adjacencies: list[_Adjacency] = field(default_factory=list, repr=False)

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
        """A meaningful upper end for alpha, metres.

        The paper's r_max is the largest radius of all, and that belongs to a convex-hull
        sliver (four nearly coplanar hull points whose circumsphere can be kilometres wide
        on a scan), so B = 1.3 r_max says nothing about the object. Slivers are not only on
        the hull: on a noisy plane, four nearly cocircular neighbours anywhere give a flat
        tetrahedron with a huge (hundreds of metres) but valid circumsphere. So the upper
        end is the 99th percentile of the finite R of tetrahedra with no convex-hull face
        (of all finite R if every tetrahedron has one): above it only the largest 1% of the
        inner tetrahedra, slivers, still change class. The manifold search stops there; it
        is also a scale for callers (a slider, a sanity check).
        """
        hull = hull_tetrahedra(self.tetrahedra, self.points - self.points.mean(axis=0))
        on_hull = np.sort(self.tet_radius_m[hull])
        on_hull = on_hull[np.isfinite(on_hull)]
        # A quantile depends on the multiset only: the sorted finite radii less those of the
        # hull tetrahedra (few) stand for a masked copy of all radii.
        radius = self._sorted_radius_m
        if on_hull.size < radius.size:
            radius = _less(radius, on_hull)
        return float(np.quantile(radius, UPPER_QUANTILE))

    def interval(self, lam: float = 0.6, mu: float = 1.3) -> tuple[float, float]:
        """The paper's interval [A, B] = [lam * r_min, mu * r_max], metres."""
        return (lam * self.r_min_m, mu * self.r_max_m)

    @cached_property
    def point_alpha_m(self) -> FloatArray:
        """(n,) the smallest alpha at which each point is inside (see the module doc)."""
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
        return _forest_weights(self.tet_radius_m, self.neighbors)

    def _adjacency(self, upper_m: float) -> _Adjacency:
        """The face adjacency among the tetrahedra with R <= upper_m (the last one if wider)."""
        if self._adjacencies and self._adjacencies[-1].upper_m >= upper_m:
            return self._adjacencies[-1]
        tets = np.flatnonzero(self.tet_radius_m <= upper_m)
        # np.take: rows of a (m, 4) array 2-6x faster than by indexing.
        if self.tetrahedra.neighbors_known:
            position = np.full(self.simplices.shape[0] + 1, -1, dtype=self.simplices.dtype)
            position[tets] = np.arange(tets.size, dtype=position.dtype)
            # nb == -1 reads the last entry, which is -1.
            neighbors = np.take(position, np.take(self.neighbors, tets, axis=0))
        else:
            rows = np.take(self.simplices, tets, axis=0)
            neighbors = face_neighbors(rows, self.points.shape[0])
        adjacency = _Adjacency(upper_m, tets, neighbors)
        # Only the widest is kept: it serves every alpha up to its bound.
        self._adjacencies[:] = [adjacency]
        return adjacency

    def _component_count(self, adjacency: _Adjacency, alpha: float) -> int:
        """Components of the interior tetrahedra at alpha <= adjacency.upper_m: one pass."""
        nb = adjacency.neighbors
        k = nb.shape[0]
        keep = self.tet_radius_m[adjacency.tets] <= alpha
        own = np.arange(k, dtype=nb.dtype)[:, None]
        # A face that joins two interior tetrahedra is an edge; every other slot points at
        # its own tetrahedron, which leaves an exterior one alone in a component.
        linked = nb >= 0
        linked &= keep[nb]
        linked &= keep[:, None]
        # int32 indices and float64 data are what csgraph works on: no converted copies.
        index = np.int32 if 4 * k < 2**31 else np.intp
        ends = np.where(linked, nb, own).astype(index, copy=False).reshape(-1)
        del linked
        graph = csr_array(
            (np.ones(ends.size), ends, np.arange(0, ends.size + 1, 4, dtype=index)),
            shape=(k, k),
        )
        # The graph is symmetric, so its strong components are its components.
        count = connected_components(graph, directed=True, connection="strong")[0]
        return int(count) - int(k - np.count_nonzero(keep))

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
        forest = _forest_weights(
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
        if self.tetrahedra.neighbors_known:
            return self._faces_across(inner, None, self.neighbors)
        if self._adjacencies and alpha <= self._adjacencies[-1].upper_m:
            adjacency = self._adjacencies[-1]
            return self._faces_across(inner, adjacency.tets, adjacency.neighbors)
        if self.points.shape[0] <= MAX_KEYED_POINTS:
            return self._faces_once(inner)
        return self._faces_across(inner, None, self.neighbors)

    def _faces_across(
        self, inner: BoolArray, tets: IndexArray | None, neighbors: IndexArray
    ) -> IndexArray:
        """Faces of interior tetrahedra with an exterior (or no) tetrahedron across.

        `neighbors` are of the tetrahedra `tets` (all when None), in positions of `tets`.
        """
        inside = inner if tets is None else inner[tets]
        # A hull face (nb == -1) reads the appended False: no interior tetrahedron across.
        open_side = ~np.take(np.append(inside, False), neighbors)
        open_side &= inside[:, None]
        tet, local = np.nonzero(open_side)
        if tets is not None:
            tet = tets[tet]
        order = _FACES_BY_SIGN[(~self.tet_positive[tet]).view(np.int8), local]
        return self.simplices[tet[:, None], order]

    def _faces_once(self, inner: BoolArray) -> IndexArray:
        """Faces that occur once among the faces of the interior tetrahedra (sorted rows).

        The same faces as `_faces_across` without any neighbours: a face between two
        interior tetrahedra occurs twice, every boundary face once. Each key carries in its
        lowest bit whether the outward order of its sorted triple (a, b, c) is (a, c, b),
        and one sort of the keys (no argsort, no gather) finds the faces.
        """
        tets = np.flatnonzero(inner)
        if tets.size == 0:
            return np.empty((0, 3), dtype=self.simplices.dtype)
        negative = (~self.tet_positive[tets]).astype(np.uint64)
        keys = face_keys(self.simplices[tets], negative, _ODD_FACE)
        del tets, negative
        keys = keys.reshape(-1)
        keys.sort()
        triple = keys >> np.uint64(1)
        differs = triple[1:] != triple[:-1]
        del triple
        once = np.r_[True, differs]
        once[:-1] &= differs
        keys = keys[once]
        faces = key_faces(keys)
        swap = (keys & np.uint64(1)).astype(bool)
        faces[swap, 1:] = faces[swap][:, [2, 1]]
        return faces.astype(self.simplices.dtype, copy=False)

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
                counts[alpha] = self._component_count(self._adjacency(alpha), alpha)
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
        """P(alpha) of the module doc evaluated directly, with the reason it fails if it does."""
        allowed = _allowed_outside(max_outside, self.points.shape[0])
        n_out = self.n_outside(alpha)
        if n_out > allowed:
            return SearchStep(alpha, False, _outside_reason(n_out, allowed))
        n_comp = int(self.n_components(alpha))
        if n_comp > max_components:
            return SearchStep(alpha, False, _components_reason(n_comp, max_components))
        if manifold:
            n_bad = _count_nonmanifold_edges(self.boundary_faces(alpha))
            if n_bad:
                return SearchStep(alpha, False, f"{n_bad} non-manifold edges")
        return SearchStep(alpha, True, _accepted_reason(n_out, n_comp, manifold))

    @with_small_pages
    def auto(
        self,
        lam: float = 0.6,
        mu: float = 1.3,
        max_components: int = 1,
        manifold: bool = False,
        max_outside: float = 0.0,
    ) -> tuple[float, list[SearchStep]]:
        """The automatic alpha (module doc, step 4) and the steps that found it.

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
        n = self.points.shape[0]
        allowed = _allowed_outside(max_outside, n)
        # The smallest alpha leaving at most `allowed` points outside.
        cover_m = float(np.partition(self.point_alpha_m, n - 1 - allowed)[n - 1 - allowed])
        steps: list[SearchStep] = []
        start = int(np.searchsorted(cand, cover_m, side="left"))
        if start > 0:
            below = float(cand[start - 1])
            n_out = int(np.count_nonzero(self.point_alpha_m > below))
            steps.append(SearchStep(below, False, _outside_reason(n_out, allowed)))
        if start == cand.size:
            raise GeometryError(
                f"no alpha in [{lo_m}, {hi_m}] leaves at most {allowed} points outside:"
                f" that needs {cover_m} m"
            )
        if manifold:
            # The manifold search needs the count at every candidate: the whole forest.
            comp = self.n_components(cand[start:])
        else:
            comp, _ = self._components_from(cand[start:], max_components)
        fits = comp <= max_components
        if not fits.any():
            raise GeometryError(
                f"no alpha in [{lo_m}, {hi_m}] gives at most {max_components} components"
                f" (fewest: {int(comp.min())})"
            )
        first = int(np.argmax(fits))
        counts = self._counts
        if first > 0:
            below = float(cand[start + first - 1])
            counts[below] = int(comp[first - 1])
            steps.append(
                SearchStep(below, False, _components_reason(counts[below], max_components))
            )
        if not manifold:
            alpha = float(cand[start + first])
            counts[alpha] = int(comp[first])
            n_out = int(np.count_nonzero(self.point_alpha_m > alpha))
            steps.append(SearchStep(alpha, True, _accepted_reason(n_out, counts[alpha], False)))
            return alpha, steps
        pool = cand[start:][fits]
        pool = pool[pool <= max(self.upper_m, float(pool[0]))]
        return self._bisect_manifold(pool, steps, allowed)

    def _bisect_manifold(
        self, pool: FloatArray, steps: list[SearchStep], allowed: int
    ) -> tuple[float, list[SearchStep]]:
        """Gallop up `pool` (candidates meeting a and b) to a manifold one, then bisect."""

        def probe(i: int) -> bool:
            alpha = float(pool[i])
            n_bad = _count_nonmanifold_edges(self.boundary_faces(alpha))
            if n_bad:
                steps.append(SearchStep(alpha, False, f"{n_bad} non-manifold edges"))
                return False
            n_out = int(np.count_nonzero(self.point_alpha_m > alpha))
            n_comp = int(self.n_components(alpha))
            steps.append(SearchStep(alpha, True, _accepted_reason(n_out, n_comp, True)))
            return True

        bad, good, stride = -1, 0, 1
        while not probe(good):
            if good == pool.size - 1:
                raise GeometryError(
                    f"no alpha up to {pool[-1]} m (the sliver-free upper end) gives a manifold"
                    f" boundary: {steps[-1].reason}"
                )
            bad, good, stride = good, min(good + stride, pool.size - 1), stride * 2
        accepted = steps.pop()
        while good - bad > 1:
            mid = (good + bad) // 2
            if probe(mid):
                accepted = steps.pop()
                good = mid
            else:
                bad = mid
        steps.append(accepted)
        return float(pool[good]), steps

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
        """The alpha shape at a given alpha (metres).

        `count_components` also fills `AlphaShape.n_components`, which costs one pass over
        the face adjacency of the interior tetrahedra unless `auto` counted it already.
        """
        inner = self.interior(alpha)
        faces = self._faces(alpha, inner)
        mesh = trimesh.Trimesh(vertices=self.points, faces=faces, process=False)
        n_points = self.points.shape[0]
        return AlphaShape(
            mesh=mesh,
            alpha=float(alpha),
            interval=self.interval(lam, mu),
            search_interval=(self._cover_alpha_m(), self.upper_m) if search else None,
            vertex_index=np.arange(n_points, dtype=np.intp),
            n_interior_tetrahedra=int(np.count_nonzero(inner)),
            n_tetrahedra=int(inner.size),
            n_components=int(self.n_components(alpha)) if count_components else None,
            n_points_outside=self.n_outside(alpha, inner),
            n_nonmanifold_edges=_count_nonmanifold_edges(faces),
            search=[] if search is None else search,
            backend=self.backend,
        )

    def _cover_alpha_m(self) -> float:
        return float(self.point_alpha_m.max())


@dataclass(frozen=True, eq=False)
class AlphaShape:
    """The result of `alpha_shape`.

    Attributes:
        mesh: the boundary faces; `.vertices` are the input points in input order (points
            on no face stay as unreferenced vertices), faces oriented outward.
        alpha: the alpha used, metres.
        interval: the paper's (A, B) = (lam * r_min, mu * r_max), metres. B is set by
            hull slivers and is kilometres on a scan: see `search_interval`.
        search_interval: for alpha="auto", (smallest alpha that leaves no point outside,
            upper_m), metres: the meaningful range of alpha for this cloud; else None.
        vertex_index: np.arange(n): mesh vertex i is input point i (the DESIGN.md contract).
        n_interior_tetrahedra, n_tetrahedra: counts at alpha.
        n_components: face-connected components of the interior tetrahedra; None where not
            counted (a fixed alpha, unless asked for).
        n_points_outside: points inside no interior tetrahedron.
        n_nonmanifold_edges: mesh edges shared by more than two faces (interior tetrahedra
            that meet only along an edge); the mesh is not repaired.
        search: for alpha="auto", the predicate evaluations (`AlphaComplex.auto`); else empty.
        backend: the Delaunay backend used, "qhull" or "cgal".
    """

    mesh: trimesh.Trimesh
    alpha: float
    interval: tuple[float, float]
    search_interval: tuple[float, float] | None
    vertex_index: npt.NDArray[np.intp]
    n_interior_tetrahedra: int
    n_tetrahedra: int
    n_components: int | None
    n_points_outside: int
    n_nonmanifold_edges: int
    search: list[SearchStep]
    backend: str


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
    pts = _validated_points(points)
    chosen = resolve_backend(backend)
    # Relative coordinates keep the triangulator's and the radii's round-off at the scale
    # of the object, not of its distance from the scanner.
    centred = pts - pts.mean(axis=0)
    tet = tetrahedralize(centred, chosen, qhull_options)
    radius, positive, face_min, face_max = _radii(centred, tet.simplices)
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


@with_small_pages
def alpha_shape(
    points: npt.ArrayLike,
    alpha: float | Literal["auto"] = "auto",
    *,
    lam: float = 0.6,
    mu: float = 1.3,
    max_components: int = 1,
    manifold: bool = False,
    max_outside: float = 0.0,
    backend: str = "auto",
    qhull_options: str = DEFAULT_QHULL_OPTIONS,
) -> AlphaShape:
    """The alpha shape of `points` ((n, 3), metres) at `alpha` (metres) or chosen by "auto".

    A given alpha is used as is, even outside the paper's interval [A, B] (below A the mesh
    is empty, above the largest finite radius it is the convex hull less flat slivers).
    "auto" picks the smallest candidate with the predicate P of the module doc, set by
    `max_outside` (fraction of points allowed outside), `max_components` and `manifold`.

    Raises:
        InputError: bad alpha, lam, mu, max_components, max_outside, backend or points
            array shape.
        GeometryError: see `alpha_complex`; for "auto" also when no alpha passes the check.
    """
    for name, value in (("lam", lam), ("mu", mu)):
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise InputError(f"alpha_shape: {name} must be a positive finite number, got {value!r}")
    if isinstance(max_components, bool) or not isinstance(max_components, int | np.integer):
        raise InputError(f"alpha_shape: max_components must be an integer, got {max_components!r}")
    if max_components < 1:
        raise InputError(f"alpha_shape: max_components must be >= 1, got {max_components}")
    if not (isinstance(max_outside, int | float) and 0.0 <= max_outside < 1.0):
        raise InputError(
            f"alpha_shape: max_outside must be a fraction in [0, 1), got {max_outside!r}"
        )
    if isinstance(alpha, str):
        if alpha != "auto":
            raise InputError(f"alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    elif isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise InputError(f"alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    elif not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"alpha_shape: alpha must be positive and finite, got {alpha!r}")

    cx = alpha_complex(points, qhull_options, backend)
    if alpha == "auto":
        chosen, steps = cx.auto(lam, mu, int(max_components), bool(manifold), float(max_outside))
        return cx.shape(chosen, lam=lam, mu=mu, search=steps, count_components=True)
    return cx.shape(float(alpha), lam=lam, mu=mu)


def _allowed_outside(max_outside: float, n_points: int) -> int:
    return int(np.floor(max_outside * n_points))


def _outside_reason(n_out: int, allowed: int) -> str:
    return f"{n_out} points outside the solid > {allowed} allowed"


def _components_reason(n_comp: int, max_components: int) -> str:
    return f"{n_comp} components of interior tetrahedra > {max_components}"


def _accepted_reason(n_out: int, n_comp: int, manifold: bool) -> str:
    tail = ", manifold boundary" if manifold else ""
    return f"{n_out} points outside, {n_comp} component(s){tail}"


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
    flat = flatness(np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False))
    if flat is not None:
        raise GeometryError(f"alpha_shape: the points are {flat}; a 3D shape needs volume")
    return pts


def flatness(sv: FloatArray) -> str | None:
    """Why a cloud with these singular values (of its centred coordinates, descending)
    has no volume to triangulate: "all the same point", "collinear" or "planar"; or None."""
    if sv[0] == 0.0:
        return "all the same point"
    if sv[1] <= PLANAR_REL * sv[0]:
        return "collinear"
    if sv[2] <= PLANAR_REL * sv[0]:
        return "planar"
    return None


def _radii(pts: FloatArray, simplices: IndexArray) -> tuple[FloatArray, BoolArray, float, float]:
    """Circumradius and orientation of every tetrahedron; the face radii r_min and r_max need.

    Returns (R, positive, face_min, face_max): face_min is the smallest finite face radius;
    face_max is the largest over the faces of flat tetrahedra (R = inf), 0 if none, which
    with the largest finite R gives the largest radius of all: a face's circumcircle lies
    on the circumsphere of each of its tetrahedra, so no other face exceeds that R.

    Works chunk by chunk on separate x, y, z arrays (contiguous, unlike the columns of a
    (k, 3) array), in coordinates relative to each simplex's first vertex, so no
    (m, 4, 3) gather is ever alive. A face shared by two tetrahedra is seen twice, which
    leaves the min and max unchanged and is cheaper than finding each face once.
    """
    m = simplices.shape[0]
    radius = np.empty(m)
    positive = np.empty(m, dtype=bool)
    face_min2, face_max2 = np.inf, 0.0
    xyz = np.ascontiguousarray(pts.T)
    for start in range(0, m, CHUNK_SIMPLICES):
        s = simplices[start : start + CHUNK_SIMPLICES].T
        # np.take: 1.5x faster than indexing for these gathers.
        p0 = [np.take(coord, s[0]) for coord in xyz]
        a, b, c = (
            [np.take(coord, s[j]) - o for coord, o in zip(xyz, p0, strict=True)] for j in (1, 2, 3)
        )
        del p0
        aa, bb, cc = _norm2(a), _norm2(b), _norm2(c)
        bxc, cxa, axb = _cross(b, c), _cross(c, a), _cross(a, b)
        det = _dot(a, bxc)
        num = [aa * x + bb * y + cc * z for x, y, z in zip(bxc, cxa, axb, strict=True)]
        longest = np.maximum(np.maximum(aa, bb), cc)
        flat = np.abs(det) <= DEGENERATE_REL * longest * np.sqrt(longest)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.sqrt(_norm2(num)) / (2.0 * np.abs(det))
        r[flat] = np.inf
        radius[start : start + r.size] = r
        positive[start : start + r.size] = det > 0
        del num, longest

        # As a face's r is at least half its longest edge and at most the R of its
        # tetrahedra, only faces with (longest edge / 2)^2 <= min(R^2, r_min^2 so far) can
        # be the smallest (a margin covers round-off), and only faces of flat tetrahedra
        # can exceed every finite R: those few are evaluated. Such a face has two edges
        # within the bound (two of |a|, |b|, |c| at v0; |b - a| among those opposite),
        # which finds the few rows to look at for one edge's work instead of three.
        bound2 = 4.0 * (1.0 + 1e-9) * min(face_min2, float(r.min()) ** 2)
        ab2 = _norm2(_sub(a, b))
        short = (aa <= bound2).astype(np.uint8)
        short += bb <= bound2
        short += cc <= bound2
        rows = np.flatnonzero(flat | (ab2 <= bound2) | (short >= 2))
        if rows.size:
            low2, high2 = _face_extremes(
                tuple([x[rows] for x in v] for v in (a, b, c)),
                tuple(x[rows] for x in (aa, bb, cc, ab2)),
                tuple([x[rows] for x in v] for v in (bxc, cxa, axb)),
                flat[rows],
                bound2,
            )
            face_min2, face_max2 = min(face_min2, low2), max(face_max2, high2)
        del r, flat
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


def _face_extremes(
    edges: tuple[Vec, Vec, Vec],
    squared: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    normals: tuple[Vec, Vec, Vec],
    flat: BoolArray,
    bound2: float,
) -> tuple[float, float]:
    """Squared face radii for `_radii`: the smallest over the faces whose squared longest
    edge is <= bound2 or whose tetrahedron is flat, and the largest over the latter.

    For k tetrahedra, metres: `edges` (a, b, c) from v0 to v1, v2, v3, each three (k,)
    arrays; `squared` |a|^2, |b|^2, |c|^2, |b - a|^2; `normals` b x c, c x a, a x b; `flat`
    (k,). Returns (inf, 0.0) where no face qualifies. A face's r^2 is (product of squared
    edges) / (4 |normal|^2); the face opposite v0 has normal (b-a) x (c-a) = bxc + cxa + axb.
    """
    a, b, c = edges
    aa, bb, cc, ab2 = squared
    bxc, cxa, axb = normals
    bc2, ca2 = _norm2(_sub(b, c)), _norm2(_sub(c, a))
    low2, high2 = np.inf, 0.0
    for face_normals, e1, e2, e3 in (
        ((bxc, cxa, axb), ab2, bc2, ca2),
        ((bxc,), bb, cc, bc2),
        ((cxa,), cc, aa, ca2),
        ((axb,), aa, bb, ab2),
    ):
        longest = np.maximum(np.maximum(e1, e2), e3)
        pick = np.flatnonzero(flat | (longest <= bound2))
        if pick.size == 0:
            continue
        normal = [sum(n[axis][pick] for n in face_normals) for axis in range(3)]
        nn = _norm2(normal)
        ok = nn > (DEGENERATE_REL * longest[pick]) ** 2
        r2 = (e1[pick] * e2[pick] * e3[pick])[ok] / (4.0 * nn[ok])
        if r2.size:
            low2 = min(low2, float(r2.min()))
            of_flat = r2[flat[pick][ok]]
            if of_flat.size:
                high2 = max(high2, float(of_flat.max()))
    return low2, high2


def _forest_weights(
    radius: FloatArray, neighbors: IndexArray, floor_m: float = -np.inf
) -> FloatArray:
    """Sorted edge weights of a minimum spanning forest of the face adjacency of k tetrahedra.

    `radius` (k,) is their R, metres (a flat one, R = inf, takes no part); `neighbors`
    (k, 4) the position across each face, -1 where none. Tetrahedra u, v sharing a face are
    joined at max(R_u, R_v), read as `floor_m` where lower: the counts of forest edges
    <= alpha are then exact for every alpha >= floor_m (each is k minus the components of
    the edges <= alpha, the same edges either way).

    Each face is stored once, in the row of whichever of u, v comes later in the row
    order, weighted by that row's R: first the tetrahedra with R <= floor_m in their own
    order (only the others are sorted), then the others by R. So the weights ascend in
    storage order, which the stable argsort inside scipy's Kruskal passes in linear time
    (4x faster than on rows in index order); and no edge list is sorted or deduplicated
    here, as two tetrahedra share at most one face.
    """
    k = radius.size
    low = radius <= floor_m
    high = np.flatnonzero(~low)
    # Ties in R may go either way: each face is still stored exactly once.
    order = np.concatenate([np.flatnonzero(low), high[np.argsort(radius[high])]])
    del low, high
    row_radius = np.maximum(np.take(radius, order), floor_m)
    n_rows = int(np.searchsorted(row_radius, np.inf))
    index = np.int32 if 4 * k < 2**31 else np.intp
    rank = np.empty(k + 1, dtype=index)
    rank[order] = np.arange(k, dtype=index)
    # A missing neighbour (-1) reads this: later than every row, so never stored.
    rank[k] = k
    # np.take, np.compress and column sums: 1.4-11x faster than fancy indexing, a
    # boolean mask and count_nonzero(axis=1) on these (k, 4) arrays (115.6k points).
    ends = np.take(rank, np.take(neighbors, order[:n_rows], axis=0))
    del order, rank
    earlier = ends < np.arange(n_rows, dtype=index)[:, None]
    flags = earlier.view(np.uint8)
    counts = flags[:, 0] + flags[:, 1] + flags[:, 2] + flags[:, 3]
    indptr = np.zeros(k + 1, dtype=index)
    np.cumsum(counts, dtype=index, out=indptr[1 : n_rows + 1])
    indptr[n_rows + 1 :] = indptr[n_rows]
    graph = csr_array(
        (
            np.repeat(row_radius[:n_rows], counts),
            np.compress(earlier.reshape(-1), ends.reshape(-1)),
            indptr,
        ),
        shape=(k, k),
    )
    del ends, earlier, flags, counts, indptr
    # Already ascending as scipy keeps the storage order, which costs the sort little.
    return np.sort(minimum_spanning_tree(graph, overwrite=True).data)


def _less(values: FloatArray, removed: FloatArray) -> FloatArray:
    """Ascending `values` less one entry per entry of `removed` (ascending, a sub-multiset)."""
    # The i-th of k equal entries of `removed` takes the i-th of the equal `values`.
    tie = np.arange(removed.size) - np.searchsorted(removed, removed)
    return np.delete(values, np.searchsorted(values, removed) + tie)


def _count_nonmanifold_edges(faces: IndexArray) -> int:
    """Edges of the face set used by more than two faces."""
    if faces.shape[0] == 0:
        return 0
    ids = faces.astype(np.uint64)
    keys = np.empty((3, ids.shape[0]), dtype=np.uint64)
    for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        keys[k] = np.minimum(ids[:, i], ids[:, j]) << np.uint64(32)
        keys[k] |= np.maximum(ids[:, i], ids[:, j])
    key = np.sort(keys.reshape(-1))
    # In sorted order, a value used three or more times equals the one two places on.
    triple = key[2:][key[2:] == key[:-2]]
    return int(np.count_nonzero(np.r_[True, triple[1:] != triple[:-1]])) if triple.size else 0
