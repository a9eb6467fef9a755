"""The alpha complex's triangles: the surface where the solid degenerates.

Every triangle of the Delaunay tetrahedralization has an alpha value: the radius r of its
smallest circumsphere (the one centred in its plane) when that sphere holds no other point
(the triangle is unattached; only the opposite vertices of its two tetrahedra can be
inside), else the smallest R of its two tetrahedra (it enters the complex with them). At
alpha, a triangle with value <= alpha that bounds no interior tetrahedron is singular
(CGAL's GENERAL mode). The surface at alpha, as a scanner sees it: the boundary faces of
the solid that face a viewpoint (the scanner), the singular triangles, and the solid's
faces turned away that hold a point the others leave out, every face's normal towards the
viewpoint. On a thin sheet sampled coarser than its noise, the singular
triangles and the scanner's side of the flat slivers are the sheet's own triangulation
(in the planar limit: its 2D Delaunay triangles, each once) at an alpha of about one point
spacing. The predicate of the surface's automatic alpha: docs/alpha-shapes.md.

What this module does not do: it triangulates nothing (it reads a tetrahedralization and
its radii) and does not search for alpha (`search`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackwatch.daemon.alpha.components import spanning_forest
from crackwatch.daemon.alpha.delaunay import IndexArray
from crackwatch.daemon.alpha.faces import FACES_POSITIVE, edge_keys, face_edges
from crackwatch.daemon.alpha.kernels import CHUNK_SIMPLICES, DEGENERATE_REL, cross, norm2
from crackwatch.drivers.arrays import BoolArray, FloatArray


@dataclass(frozen=True, eq=False)
class TriangleTable:
    """Every triangle of a tetrahedralization once, with what classifies it at any alpha.

    Attributes:
        faces: (f, 3) point indices (the order of the first tetrahedron's face).
        cofaces: (f, 2) the two tetrahedra on the triangle; -1 for the hull side.
        radius_m: (f,) the radius of the smallest circumsphere; inf for a flat triangle.
        value_m: (f,) the alpha from which the triangle is in the complex (module doc).
    """

    faces: IndexArray
    cofaces: IndexArray
    radius_m: FloatArray
    value_m: FloatArray

    def singular(self, tet_radius_m: FloatArray, alpha: float) -> BoolArray:
        """(f,) True for the triangles in the complex at alpha that bound no interior one."""
        # A hull side (-1) reads the appended inf: never interior.
        exterior = np.take(np.append(tet_radius_m, np.inf), self.cofaces) > alpha
        return (self.value_m <= alpha) & exterior[:, 0] & exterior[:, 1]


def triangle_table(
    centred: FloatArray, simplices: IndexArray, neighbors: IndexArray, tet_radius_m: FloatArray
) -> TriangleTable:
    """The `TriangleTable` of a tetrahedralization of `centred` points (metres, near 0).

    `simplices` (m, 4), `neighbors` (m, 4) (across the face opposite vertex k, -1 on the
    hull) and `tet_radius_m` (m,) as `AlphaComplex` holds them.
    """
    m = simplices.shape[0]
    # Each triangle once: from the lower-numbered of its tetrahedra, or its only one.
    own = (neighbors < 0) | (neighbors > np.arange(m, dtype=neighbors.dtype)[:, None])
    tet, local = np.nonzero(own)
    del own
    faces = simplices[tet[:, None], FACES_POSITIVE[local]]
    other = neighbors[tet, local]
    near = simplices[tet, local]
    # The vertex of the other tetrahedron off the triangle: its four ids less the three.
    far = np.take(simplices, np.maximum(other, 0), axis=0).sum(axis=1, dtype=np.int64)
    far -= faces.sum(axis=1, dtype=np.int64)
    far = np.where(other >= 0, far, -1)
    radius, attached = _circumspheres(centred, faces, near, far)
    value = np.where(attached, _coface_min(tet_radius_m, tet, other), radius)
    cofaces = np.c_[tet, other].astype(simplices.dtype, copy=False)
    return TriangleTable(faces, cofaces, radius, value)


def _coface_min(tet_radius_m: FloatArray, tet: IndexArray, other: IndexArray) -> FloatArray:
    """(f,) the smaller R of each triangle's two tetrahedra (a hull side counts as inf)."""
    padded = np.append(tet_radius_m, np.inf)
    return np.minimum(np.take(padded, tet), np.take(padded, other))


def _circumspheres(
    centred: FloatArray, faces: IndexArray, near: IndexArray, far: IndexArray
) -> tuple[FloatArray, BoolArray]:
    """(f,) smallest-circumsphere radii of the triangles, and whether a vertex is inside.

    The vertices checked are `near` and `far` (the opposite vertex of each tetrahedron on
    the triangle; -1: none). Computed chunk by chunk relative to each triangle's first
    vertex, as the tetrahedra's radii are.
    """
    f = faces.shape[0]
    radius = np.empty(f)
    attached = np.empty(f, dtype=bool)
    xyz = np.ascontiguousarray(centred.T)
    for start in range(0, f, CHUNK_SIMPLICES):
        s = faces[start : start + CHUNK_SIMPLICES].T
        p0 = [np.take(c, s[0]) for c in xyz]
        u, v = ([np.take(c, s[j]) - o for c, o in zip(xyz, p0, strict=True)] for j in (1, 2))
        w = cross(u, v)
        ww, uu, vv = norm2(w), norm2(u), norm2(v)
        vxw, wxu = cross(v, w), cross(w, u)
        with np.errstate(divide="ignore", invalid="ignore"):
            centre = [(uu * a + vv * b) / (2.0 * ww) for a, b in zip(vxw, wxu, strict=True)]
        r2 = norm2(centre)
        flat = ww <= (DEGENERATE_REL * np.maximum(uu, vv)) ** 2
        r2[flat] = np.inf
        inside = np.zeros(r2.size, dtype=bool)
        for opposite in (
            near[start : start + CHUNK_SIMPLICES],
            far[start : start + CHUNK_SIMPLICES],
        ):
            ids = np.maximum(opposite, 0)
            d2 = norm2([np.take(c, ids) - o - q for c, o, q in zip(xyz, p0, centre, strict=True)])
            inside |= (opposite >= 0) & (d2 < r2)
        radius[start : start + r2.size] = np.sqrt(r2)
        attached[start : start + r2.size] = inside & ~flat
    return radius, attached


def point_values(
    table: TriangleTable, tet_point_alpha_m: FloatArray, dropped: IndexArray
) -> FloatArray:
    """(n,) the smallest alpha at which each point is a vertex of a triangle of the complex.

    An attached triangle enters with a tetrahedron on it, whose vertices are then inside
    already, so the unattached triangles and `tet_point_alpha_m` (each point's smallest
    tetrahedron R) decide. A near duplicate that the triangulator merged (`dropped` rows
    (point, vertex)) counts through the vertex it sits on.
    """
    value = tet_point_alpha_m.copy()
    free = np.flatnonzero(table.value_m == table.radius_m)
    for column in table.faces.T:
        np.minimum.at(value, np.take(column, free), np.take(table.radius_m, free))
    value[dropped[:, 0]] = value[dropped[:, 1]]
    return value


def edge_forest(table: TriangleTable, bound_m: float, n_points: int) -> FloatArray:
    """Sorted weights of a minimum spanning forest of the points' edge graph up to bound_m.

    An edge weighs the smallest value of the triangles on it: the alpha from which it is
    an edge of the complex's triangles. Only the triangles with value <= bound_m take
    part, which leaves every count of forest edges <= alpha exact for alpha <= bound_m.
    """
    pick = np.flatnonzero(table.value_m <= bound_m)
    if pick.size == 0:
        return np.empty(0)
    edges = face_edges(np.take(table.faces, pick, axis=0))
    weight = np.repeat(np.take(table.value_m, pick), 3)
    keys = edge_keys(edges)
    order = np.argsort(keys, kind="stable")
    keys, weight, edges = keys[order], weight[order], edges[order]
    first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    lightest = np.minimum.reduceat(weight, first)
    ends = edges[first]
    _, _, forest = spanning_forest(n_points, ends[:, 0], ends[:, 1], lightest)
    return np.sort(forest)


def seen_faces(
    centred: FloatArray, outward: IndexArray, singular: IndexArray, viewpoint: FloatArray
) -> IndexArray:
    """The surface from a solid's boundary (`outward`) and the singular triangles: the
    boundary faces that face `viewpoint`, the singular triangles, and the boundary faces
    turned away that hold a point none of those holds (a beam just behind its neighbours),
    every face's normal towards the viewpoint."""
    facing = _facing(centred, outward, viewpoint)
    faces = np.concatenate([outward[facing], towards(centred, singular, viewpoint)])
    held = np.zeros(centred.shape[0], dtype=bool)
    held[faces.ravel()] = True
    back = outward[~facing]
    back = back[~held[back].all(axis=1)]
    return np.concatenate([faces, towards(centred, back, viewpoint)])


def towards(centred: FloatArray, faces: IndexArray, viewpoint: FloatArray) -> IndexArray:
    """`faces` with each one's normal turned towards `viewpoint` (both in `centred`'s frame)."""
    away = ~_facing(centred, faces, viewpoint)
    out = faces.copy()
    out[away, 1], out[away, 2] = faces[away, 2], faces[away, 1]
    return out


def _facing(centred: FloatArray, faces: IndexArray, viewpoint: FloatArray) -> BoolArray:
    a, b, c = (centred[faces[:, j]] for j in range(3))
    normal = np.cross(b - a, c - a)
    return np.einsum("ij,ij->i", normal, viewpoint - a) >= 0
