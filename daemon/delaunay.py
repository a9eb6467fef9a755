"""Pluggable 3D Delaunay backends for the alpha-shape engine: Qhull (scipy) and CGAL (diode).

Every backend returns the same `Tetrahedralization`: the tetrahedra as point indices, the
tetrahedron across each face, and the input points that are a vertex of no tetrahedron
(near duplicates) paired with the vertex they sit on. Qhull ships with scipy and is the
default of a fresh install; CGAL's Delaunay (the `diode` package, the optional `cgal` extra,
built against the system's CGAL) is 2-2.5x faster (benchmarks/README-reconstruct.md) and is
picked by `backend="auto"` whenever it imports.

What this module does not do: no radii, no classification, no validation of the points
beyond what the triangulator itself rejects (`reconstruct` checks shape, finiteness and
flatness first); the points are expected already centred near the origin.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import Delaunay, KDTree, QhullError

from crackwatch.drivers.errors import GeometryError, InputError

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.int32] | npt.NDArray[np.intp]

Backend = Literal["auto", "qhull", "cgal"]

# Qhull always adds "Qt" (triangulated output) for Delaunay. "Qbb" scales the paraboloid
# coordinate, which keeps nearly planar scans (z spread << x, y spread) well conditioned;
# "Qc" reports the points Qhull drops (near duplicates) instead of losing them silently;
# "Qz" adds a point at infinity so that cospherical inputs such as grids do not fail; "Q12"
# accepts wide facets that thin slabs of scan points produce. No "QJ": it moves points.
# These are also scipy's defaults in 3D, so "scipy's Delaunay alone" is the same work.
DEFAULT_QHULL_OPTIONS = "Qbb Qc Qz Q12"

# Face k of a tetrahedron is the face opposite vertex k: these are the other three columns.
_OPPOSITE = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], dtype=np.intp)


@dataclass(frozen=True, eq=False)
class Tetrahedralization:
    """A 3D Delaunay tetrahedralization of n points.

    Attributes:
        simplices: (m, 4) point indices of the tetrahedra (any orientation).
        neighbors: (m, 4) the tetrahedron across the face opposite vertex k; -1 on the hull.
        dropped: (k, 2) rows (point, vertex): point is in no tetrahedron because it
            coincides (to the triangulator's precision) with vertex.
        backend: "qhull" or "cgal".
    """

    simplices: IndexArray
    neighbors: IndexArray
    dropped: IndexArray
    backend: str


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
    return Tetrahedralization(simplices, neighbors, coplanar[:, [0, 2]], "qhull")


def _cgal(centred: FloatArray) -> Tetrahedralization:
    import diode  # the optional extra; resolve_backend checked that it is there

    try:
        by_dim = diode.fill_delaunay_arrays(np.ascontiguousarray(centred), False)
    except RuntimeError as exc:
        raise GeometryError(f"Delaunay triangulation failed (CGAL: {exc})") from exc
    if len(by_dim) < 4:
        raise GeometryError("Delaunay triangulation (CGAL) is not 3D: the points are planar")
    n = centred.shape[0]
    dtype = np.int32 if n < 2**31 else np.intp
    raw = by_dim[3].astype(dtype)
    del by_dim
    used = np.zeros(n, dtype=bool)
    used[raw.ravel()] = True
    lost = np.flatnonzero(~used).astype(dtype)
    dropped = np.empty((0, 2), dtype=dtype)
    if lost.size:
        # CGAL merges exact duplicates into one vertex; find the vertex each lost point
        # joined (which one of a group is kept is the triangulator's choice, as in Qhull).
        kept = np.flatnonzero(used).astype(dtype)
        dropped = np.c_[lost, kept[KDTree(centred[kept]).query(centred[lost])[1]]]
    # Sorted rows make every face (the other three columns) a sorted triple, which is what
    # matching faces between tetrahedra needs; orientation is recomputed from coordinates.
    simplices = np.sort(raw, axis=1)
    del raw
    neighbors = face_neighbors(simplices, n)
    return Tetrahedralization(simplices, neighbors, dropped, "cgal")


def face_neighbors(sorted_simplices: IndexArray, n_points: int) -> IndexArray:
    """(m, 4) the tetrahedron across the face opposite each vertex; -1 on the hull.

    `sorted_simplices` rows must be sorted, so that every face is a sorted triple; each
    face is keyed to one int64 (or the triples are lexsorted when n_points**3 overflows
    it), the keys are sorted once, and equal neighbours in that order are the two sides of
    an inner face.
    """
    m = sorted_simplices.shape[0]
    if n_points <= 2**21:
        col = [sorted_simplices[:, j].astype(np.int64) for j in range(4)]
        key = np.empty((m, 4), dtype=np.int64)
        for k, (i, j, h) in enumerate(_OPPOSITE):
            key[:, k] = (col[i] * n_points + col[j]) * n_points + col[h]
        del col
        key = key.reshape(-1)
        order = np.argsort(key)
        key = key[order]
        same = key[1:] == key[:-1]
    else:
        faces = sorted_simplices[:, _OPPOSITE].reshape(-1, 3)
        order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
        faces = faces[order]
        same = (faces[1:] == faces[:-1]).all(axis=1)
    first = np.flatnonzero(same)
    a, b = order[first], order[first + 1]
    dtype = sorted_simplices.dtype
    neighbors = np.full(4 * m, -1, dtype=dtype)
    # Face slot 4 t + k belongs to tetrahedron t.
    neighbors[a] = (b >> 2).astype(dtype)
    neighbors[b] = (a >> 2).astype(dtype)
    return neighbors.reshape(m, 4)
