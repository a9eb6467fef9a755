"""Geometry kernels of the alpha-shape engine: circumradii, circumcentres, flatness.

Vectorised chunk by chunk over the tetrahedra, on separate x, y, z arrays in coordinates
relative to each tetrahedron's first vertex, so that every caller (the untiled complex and
every tile) gets bit-identical radii and centres for the same vertex order.

What this module does not do: no Delaunay, no classification, no validation of its input.
"""

from __future__ import annotations

import numpy as np

from crackwatch.daemon.alpha.delaunay import IndexArray
from crackwatch.drivers.arrays import BoolArray, FloatArray

# Simplices per chunk when computing radii: small enough that the few dozen (chunk,)
# temporaries of a chunk stay in the core's caches, and memory bounded whatever the size
# of the scan.
CHUNK_SIMPLICES = 16_384

# A tetrahedron with |6 V| below this times (longest edge from its first vertex)^3 is flat
# to within float64 round-off of the circumcentre formula; its R is set to inf.
DEGENERATE_REL = 1e-10

# Below this ratio of smallest to largest singular value the cloud is planar (or
# collinear) for any purpose of a 3D triangulation.
PLANAR_REL = 1e-12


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


def radii(pts: FloatArray, simplices: IndexArray) -> tuple[FloatArray, BoolArray, float, float]:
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
        # np.take: faster than indexing for these gathers.
        p0 = [np.take(coord, s[0]) for coord in xyz]
        a, b, c = (
            [np.take(coord, s[j]) - o for coord, o in zip(xyz, p0, strict=True)] for j in (1, 2, 3)
        )
        del p0
        aa, bb, cc = norm2(a), norm2(b), norm2(c)
        bxc, cxa, axb = cross(b, c), cross(c, a), cross(a, b)
        det = dot(a, bxc)
        num = [aa * x + bb * y + cc * z for x, y, z in zip(bxc, cxa, axb, strict=True)]
        longest = np.maximum(np.maximum(aa, bb), cc)
        flat = np.abs(det) <= DEGENERATE_REL * longest * np.sqrt(longest)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.sqrt(norm2(num)) / (2.0 * np.abs(det))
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
        ab2 = norm2(sub(a, b))
        short = (aa <= bound2).astype(np.uint8)
        short += bb <= bound2
        short += cc <= bound2
        rows = np.flatnonzero(flat | (ab2 <= bound2) | (short >= 2))
        if rows.size:
            low2, high2 = face_extremes(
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


def dot(u: Vec, v: Vec) -> FloatArray:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def norm2(u: Vec) -> FloatArray:
    return dot(u, u)


def sub(u: Vec, v: Vec) -> Vec:
    return [x - y for x, y in zip(u, v, strict=True)]


def cross(u: Vec, v: Vec) -> Vec:
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def face_extremes(
    edges: tuple[Vec, Vec, Vec],
    squared: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    normals: tuple[Vec, Vec, Vec],
    flat: BoolArray,
    bound2: float,
) -> tuple[float, float]:
    """Squared face radii for `radii`: the smallest over the faces whose squared longest
    edge is <= bound2 or whose tetrahedron is flat, and the largest over the latter.

    For k tetrahedra, metres: `edges` (a, b, c) from v0 to v1, v2, v3, each three (k,)
    arrays; `squared` |a|^2, |b|^2, |c|^2, |b - a|^2; `normals` b x c, c x a, a x b; `flat`
    (k,). Returns (inf, 0.0) where no face qualifies. A face's r^2 is (product of squared
    edges) / (4 |normal|^2); the face opposite v0 has normal (b-a) x (c-a) = bxc + cxa + axb.
    """
    a, b, c = edges
    aa, bb, cc, ab2 = squared
    bxc, cxa, axb = normals
    bc2, ca2 = norm2(sub(b, c)), norm2(sub(c, a))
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
        nn = norm2(normal)
        ok = nn > (DEGENERATE_REL * longest[pick]) ** 2
        r2 = (e1[pick] * e2[pick] * e3[pick])[ok] / (4.0 * nn[ok])
        if r2.size:
            low2 = min(low2, float(r2.min()))
            of_flat = r2[flat[pick][ok]]
            if of_flat.size:
                high2 = max(high2, float(of_flat.max()))
    return low2, high2


def circumcentres(pts: FloatArray, simplices: IndexArray) -> FloatArray:
    """(k, 3) circumcentres, chunked like `radii` and in the same arithmetic."""
    out = np.empty((simplices.shape[0], 3))
    xyz = np.ascontiguousarray(pts.T)
    for start in range(0, simplices.shape[0], CHUNK_SIMPLICES):
        s = simplices[start : start + CHUNK_SIMPLICES].T
        p0 = [coord[s[0]] for coord in xyz]
        a, b, c = ([coord[s[j]] - o for coord, o in zip(xyz, p0, strict=True)] for j in (1, 2, 3))
        aa, bb, cc = norm2(a), norm2(b), norm2(c)
        bxc, cxa, axb = cross(b, c), cross(c, a), cross(a, b)
        twice_det = 2.0 * dot(a, bxc)
        for j in range(3):
            num = aa * bxc[j] + bb * cxa[j] + cc * axb[j]
            out[start : start + s.shape[1], j] = p0[j] + num / twice_det
    return out
