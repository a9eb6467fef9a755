"""Pluggable 3D Delaunay backends for the alpha-shape engine: Qhull (scipy) and CGAL (diode).

Every backend returns the same `Tetrahedralization`: the tetrahedra as point indices, the
tetrahedron across each face, and the input points that are a vertex of no tetrahedron
(near duplicates) paired with the vertex they sit on. Qhull ships with scipy and is the
default of a fresh install; CGAL's Delaunay (the `diode` package, the optional `cgal` extra,
built against the system's CGAL) is faster (benchmarks/RESULTS.md) and is picked by
`backend="auto"` whenever it imports. CGAL gives no neighbours: they are matched from the
faces (`face_neighbors`) on first use, and the face keys, the convex hull and the sorted
rows let callers do without them where they can.

What this module does not do: no radii, no classification, no validation of the points
beyond what the triangulator itself rejects (`checks` tests shape, finiteness and
flatness first); the points are expected already centred near the origin.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, Delaunay, KDTree, QhullError

from crackwatch.daemon.alpha.pages import with_small_pages
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

IndexArray = npt.NDArray[np.int32] | npt.NDArray[np.intp]
UIntArray = npt.NDArray[np.uint64]

Backend = Literal["auto", "qhull", "cgal"]

# Qhull always adds "Qt" (triangulated output) for Delaunay. "Qbb" scales the paraboloid
# coordinate, which keeps nearly planar scans (z spread << x, y spread) well conditioned;
# "Qc" reports the points Qhull drops (near duplicates) instead of losing them silently;
# "Qz" adds a point at infinity so that cospherical inputs such as grids do not fail; "Q12"
# accepts wide facets that thin slabs of scan points produce. No "QJ": it moves points.
# These are also scipy's defaults in 3D, so "scipy's Delaunay alone" is the same work.
DEFAULT_QHULL_OPTIONS = "Qbb Qc Qz Q12"

# Face k of a tetrahedron is the face opposite vertex k: these are the other three columns.
OPPOSITE = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], dtype=np.intp)

# Rows per block of the sorting network in `sorted_rows`: its (block,) columns stay in the
# core's caches.
SORT_BLOCK_ROWS = 8192
# A sorting network for four values: compare-exchange these pairs of columns in turn.
_SORT4 = ((0, 1), (2, 3), (0, 2), (1, 3), (1, 2))

# A face key holds three vertex ids of 21 bits and one tag bit: 64 bits.
MAX_KEYED_POINTS = 2**21
_SHIFT_A, _SHIFT_B, _SHIFT_C = np.uint64(43), np.uint64(22), np.uint64(1)


@dataclass(frozen=True, eq=False)
class Tetrahedralization:
    """A 3D Delaunay tetrahedralization of n points.

    Attributes:
        simplices: (m, 4) point indices of the tetrahedra (any orientation; each row sorted
            ascending when `sorted_rows`).
        dropped: (k, 2) rows (point, vertex): point is in no tetrahedron because it
            coincides (to the triangulator's precision) with vertex.
        backend: "qhull" or "cgal".
        n_points: n, the number of input points.
        n_hull_faces: faces of the tetrahedra on the convex hull (on one tetrahedron only).
        sorted_rows: every row of `simplices` is sorted, so every face is a sorted triple.
        given_neighbors: the triangulator's own `neighbors`, or None: then computed on
            first use from the faces, which needs `sorted_rows`.
    """

    simplices: IndexArray
    dropped: IndexArray
    backend: str
    n_points: int
    n_hull_faces: int
    sorted_rows: bool
    given_neighbors: IndexArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.given_neighbors is None and not self.sorted_rows:
            raise InputError(
                "Tetrahedralization: without given neighbors the rows of simplices must be sorted"
            )

    @cached_property
    def neighbors(self) -> IndexArray:
        """(m, 4) the tetrahedron across the face opposite vertex k; -1 on the hull."""
        if self.given_neighbors is not None:
            return self.given_neighbors
        return face_neighbors(self.simplices, self.n_points)

    @property
    def neighbors_known(self) -> bool:
        """True when `neighbors` costs nothing more (given, or computed already)."""
        return self.given_neighbors is not None or "neighbors" in self.__dict__


def cgal_available() -> bool:
    """True when the CGAL backend (the `diode` package) can be imported."""
    try:
        return importlib.util.find_spec("diode") is not None
    except (ImportError, ValueError):  # ValueError: a diode module without a spec
        return False


def resolve_backend(backend: str) -> str:
    """The concrete backend for a requested one ("auto": CGAL if installed, else Qhull).

    Raises:
        InputError: unknown backend, or "cgal" requested but diode is not installed.
    """
    if backend == "auto":
        return "cgal" if cgal_available() else "qhull"
    if backend == "qhull":
        return backend
    if backend == "cgal":
        if not cgal_available():
            raise InputError(
                "Delaunay backend 'cgal' needs the diode package (pip install 'crackwatch[cgal]',"
                " built against the system CGAL, e.g. Debian's libcgal-dev)"
            )
        return backend
    raise InputError(f"Delaunay backend must be 'auto', 'qhull' or 'cgal', got {backend!r}")


@with_small_pages
def tetrahedralize(
    centred: FloatArray, backend: str = "auto", qhull_options: str = DEFAULT_QHULL_OPTIONS
) -> Tetrahedralization:
    """The Delaunay tetrahedralization of `centred` ((n, 3) float64) with the chosen backend.

    Raises:
        InputError: see `resolve_backend`.
        GeometryError: the triangulator fails or produces no tetrahedron.
    """
    chosen = resolve_backend(backend)
    tet = _qhull(centred, qhull_options) if chosen == "qhull" else _cgal(centred)
    if tet.simplices.shape[0] == 0:
        raise GeometryError(f"Delaunay triangulation ({chosen}) produced no tetrahedron")
    return tet


def _qhull(centred: FloatArray, options: str) -> Tetrahedralization:
    try:
        tri = Delaunay(centred, qhull_options=options)
    except QhullError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "no message"
        raise GeometryError(f"Delaunay triangulation failed (Qhull: {first})") from exc
    # Keep Qhull's int32 arrays as they are: int64 copies would double their memory.
    simplices, neighbors = tri.simplices, tri.neighbors
    coplanar = np.asarray(tri.coplanar).reshape(-1, 3)
    n_hull = int(np.count_nonzero(neighbors < 0))
    return Tetrahedralization(
        simplices, coplanar[:, [0, 2]], "qhull", centred.shape[0], n_hull, False, neighbors
    )


def _cgal(centred: FloatArray) -> Tetrahedralization:
    import diode  # the optional extra; resolve_backend checked that it is there

    # dtype given: an unpickled float64 array carries a descriptor that is equal to numpy's
    # float64 but not the same object, and diode rejects it ("Unknown array dtype").
    points = np.ascontiguousarray(centred, dtype=np.float64)
    try:
        by_dim = diode.fill_delaunay_arrays(points, False)
    except RuntimeError as exc:
        raise GeometryError(f"Delaunay triangulation failed (CGAL: {exc})") from exc
    if len(by_dim) < 4:
        raise GeometryError("Delaunay triangulation (CGAL) is not 3D: the points are planar")
    n = centred.shape[0]
    dtype = np.int32 if n < 2**31 else np.intp
    # Sorted rows make every face (the other three columns) a sorted triple, which is what
    # matching faces between tetrahedra needs; orientation is recomputed from coordinates.
    raw = sorted_rows(by_dim[3], dtype)
    # Every triangle lies on two tetrahedra, except the hull's on one.
    n_hull = 2 * len(by_dim[2]) - 4 * raw.shape[0]
    del by_dim
    used = np.zeros(n, dtype=bool)
    used[raw.ravel()] = True
    lost = np.flatnonzero(~used).astype(dtype)
    dropped = np.empty((0, 2), dtype=dtype)
    if lost.size:
        # CGAL merges exact duplicates into one vertex; find the vertex each lost point
        # joined (which one of a group is kept is the triangulator's choice, as in Qhull).
        kept = np.flatnonzero(used).astype(dtype)
        dropped = np.c_[lost, kept[KDTree(points[kept]).query(points[lost])[1]]]
    # The neighbours are left to first use: a fixed-alpha shape does without them.
    return Tetrahedralization(raw, dropped, "cgal", n, n_hull, True)


def sorted_rows(rows: IndexArray, dtype: type[np.signedinteger]) -> IndexArray:
    """(m, 4) `rows` with every row sorted ascending, as `dtype`.

    A sorting network of five compare-exchanges on the columns of blocks of
    SORT_BLOCK_ROWS rows, cast on the way: faster than a cast and np.sort(axis=1), which
    sorts each row of four on its own.
    """
    out = np.empty(rows.shape, dtype=dtype)
    for start in range(0, rows.shape[0], SORT_BLOCK_ROWS):
        block = rows[start : start + SORT_BLOCK_ROWS]
        column = [block[:, j].astype(dtype) for j in range(4)]
        for i, j in _SORT4:
            low = np.minimum(column[i], column[j])
            np.maximum(column[i], column[j], out=column[j])
            column[i] = low
        target = out[start : start + SORT_BLOCK_ROWS]
        for j in range(4):
            target[:, j] = column[j]
    return out


def face_keys(
    sorted_simplices: IndexArray,
    tag: UIntArray | None = None,
    face_tag: UIntArray | None = None,
) -> UIntArray:
    """(4, m) one uint64 per face: face k (opposite vertex k) of tetrahedron t at [k, t].

    Needs sorted rows and at most MAX_KEYED_POINTS points: the key packs the sorted
    triple (a, b, c) as a << 43 | b << 22 | c << 1, so equal faces have equal keys. The
    lowest bit is tag[t] ^ face_tag[k] where given ((m,) and (4,) values 0 or 1, e.g. an
    orientation), else 0.
    """
    m = sorted_simplices.shape[0]
    keys = np.empty((4, m), dtype=np.uint64)
    column = np.empty(m, dtype=np.uint64)
    for k, vertices in enumerate(OPPOSITE):
        _pack(keys[k], column, *(sorted_simplices[:, j] for j in vertices))
        if tag is not None:
            np.bitwise_xor(tag, face_tag[k] if face_tag is not None else 0, out=column)
            keys[k] |= column
    return keys


def _pack(out: UIntArray, scratch: UIntArray, a: IndexArray, b: IndexArray, c: IndexArray) -> None:
    """out = a << 43 | b << 22 | c << 1, in place (`scratch` has out's shape)."""
    out[:] = a
    out <<= _SHIFT_A
    for ids, shift in ((b, _SHIFT_B), (c, _SHIFT_C)):
        scratch[:] = ids
        scratch <<= shift
        out |= scratch


def key_faces(keys: UIntArray) -> IndexArray:
    """(f, 3) the sorted vertex triples packed in `keys` ((f,) from `face_keys`), int64."""
    faces = np.empty((keys.size, 3), dtype=np.int64)
    mask = np.uint64(MAX_KEYED_POINTS - 1)
    for col, shift in enumerate((_SHIFT_A, _SHIFT_B, _SHIFT_C)):
        faces[:, col] = (keys >> shift) & mask
    return faces


def hull_tetrahedra(tet: Tetrahedralization, centred: FloatArray) -> BoolArray:
    """(m,) True for the tetrahedra with a face on the convex hull of `centred`.

    Read off the neighbours when they are known. Otherwise the facets of the points' convex
    hull (scipy's ConvexHull: a small fraction of a Delaunay's time) are looked up among the
    faces of the tetrahedra with three hull vertices; the answer stands when they account
    for every hull face of the tetrahedralization (`n_hull_faces`), else (coplanar hull
    points, which the two may triangulate differently) the neighbours decide.
    """
    if not tet.neighbors_known and tet.n_points <= MAX_KEYED_POINTS:
        found = _hull_from_facets(tet, centred)
        if found is not None:
            return found
    return (tet.neighbors < 0).any(axis=1)


def _hull_from_facets(tet: Tetrahedralization, centred: FloatArray) -> BoolArray | None:
    try:
        facets = ConvexHull(centred).simplices
    except QhullError:
        return None
    # A facet may use a duplicate that the triangulator dropped: use its vertex instead.
    vertex = np.arange(tet.n_points)
    vertex[tet.dropped[:, 0]] = tet.dropped[:, 1]
    facets = np.sort(vertex[facets], axis=1)
    on_hull = np.zeros(tet.n_points, dtype=np.uint8)
    on_hull[facets.ravel()] = 1
    simplices = tet.simplices
    hull_vertices = on_hull[simplices[:, 0]]
    for j in (1, 2, 3):
        hull_vertices += on_hull[simplices[:, j]]
    near = np.flatnonzero(hull_vertices >= 3)
    facet_keys = np.empty(facets.shape[0], dtype=np.uint64)
    _pack(facet_keys, np.empty_like(facet_keys), facets[:, 0], facets[:, 1], facets[:, 2])
    is_facet = np.isin(face_keys(tet.simplices[near]), facet_keys)
    if np.count_nonzero(is_facet) != tet.n_hull_faces:
        return None
    hull = np.zeros(tet.simplices.shape[0], dtype=bool)
    hull[near[is_facet.any(axis=0)]] = True
    return hull


@with_small_pages
def face_neighbors(sorted_simplices: IndexArray, n_points: int) -> IndexArray:
    """(m, 4) the tetrahedron across the face opposite each vertex; -1 on the hull.

    `sorted_simplices` rows must be sorted, so that every face is a sorted triple; each
    face is keyed to one uint64 (`face_keys`; the triples are lexsorted when the points
    are too many for that), the keys are sorted once, and equal neighbours in that order
    are the two sides of an inner face. Given a subset of a tetrahedralization, the faces
    towards tetrahedra outside the subset count as hull faces.
    """
    m = sorted_simplices.shape[0]
    if n_points <= MAX_KEYED_POINTS:
        # Slot k m + t is face k of tetrahedron t.
        keys = face_keys(sorted_simplices).reshape(-1)
        order = np.argsort(keys)
        # np.take gathers the sorted keys faster than a second sort or than keys[order].
        keys = np.take(keys, order)
        same = keys[1:] == keys[:-1]
        del keys
    else:
        faces = sorted_simplices[:, OPPOSITE].transpose(1, 0, 2).reshape(-1, 3)
        order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
        faces = faces[order]
        same = (faces[1:] == faces[:-1]).all(axis=1)
        del faces
    first = np.flatnonzero(same)
    del same
    # np.take and np.put: faster than indexing here, never slower.
    a, b = np.take(order, first), np.take(order, first + 1)
    del order, first
    dtype = sorted_simplices.dtype
    neighbors = np.full((4, m), -1, dtype=dtype)
    flat = neighbors.reshape(-1)
    np.put(flat, a, b % m)
    np.put(flat, b, a % m)
    return np.ascontiguousarray(neighbors.T)
