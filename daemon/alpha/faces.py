"""Faces of a set of tetrahedra: the boundary faces of the interior ones, and edge counts.

A face of an interior tetrahedron is a boundary face when no interior tetrahedron lies
across it; it is oriented outward, away from its own tetrahedron. Found either across
known neighbours or, without neighbours, as the faces that occur once among the faces of
the interior tetrahedra (one sort of packed keys).

What this module does not do: it computes no radius and decides nothing about alpha.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.alpha.delaunay import IndexArray, face_keys, key_faces
from crackwatch.drivers.arrays import BoolArray

# Face k of a tetrahedron (v0, v1, v2, v3) is the face opposite vertex k. For a positively
# oriented tetrahedron these orders give normals pointing away from vertex k; for a
# negatively oriented one the last two entries are swapped.
FACES_POSITIVE = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.intp)
FACES_BY_SIGN = np.stack([FACES_POSITIVE, FACES_POSITIVE[:, [0, 2, 1]]])
# 1 where FACES_POSITIVE[k] is an odd permutation of the ascending face (`faces_once`).
ODD_FACE = np.array([0, 1, 0, 1], dtype=np.uint64)


def faces_across(
    simplices: IndexArray,
    positive: BoolArray,
    inner: BoolArray,
    tets: IndexArray | None,
    neighbors: IndexArray,
) -> IndexArray:
    """Faces of interior tetrahedra with an exterior (or no) tetrahedron across, outward.

    `simplices` (m, 4), `positive` (m,) and `inner` (m,) cover all tetrahedra;
    `neighbors` are of the tetrahedra `tets` (all when None), in positions of `tets`.
    """
    inside = inner if tets is None else inner[tets]
    # A hull face (nb == -1) reads the appended False: no interior tetrahedron across.
    open_side = ~np.take(np.append(inside, False), neighbors)
    open_side &= inside[:, None]
    tet, local = np.nonzero(open_side)
    if tets is not None:
        tet = tets[tet]
    order = FACES_BY_SIGN[(~positive[tet]).view(np.int8), local]
    return simplices[tet[:, None], order]


def faces_once(simplices: IndexArray, positive: BoolArray, inner: BoolArray) -> IndexArray:
    """Faces that occur once among the faces of the interior tetrahedra (sorted rows).

    The same faces as `faces_across` without any neighbours: a face between two interior
    tetrahedra occurs twice, every boundary face once. Each key carries in its lowest bit
    whether the outward order of its sorted triple (a, b, c) is (a, c, b), and one sort of
    the keys (no argsort, no gather) finds the faces.
    """
    tets = np.flatnonzero(inner)
    if tets.size == 0:
        return np.empty((0, 3), dtype=simplices.dtype)
    negative = (~positive[tets]).astype(np.uint64)
    keys = face_keys(simplices[tets], negative, ODD_FACE)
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
    return faces.astype(simplices.dtype, copy=False)


def edge_keys(edges: IndexArray) -> npt.NDArray[np.int64]:
    """(k,) one int64 per (k, 2) edge with sorted ends (indices below 2**31)."""
    e = edges.astype(np.int64)
    return (e[:, 0] << 32) | e[:, 1]


def face_edges(faces: IndexArray) -> IndexArray:
    """(3 f, 2) the edges of (f, 3) faces, each with its ends sorted."""
    # Each face against itself rotated by one corner, ends ordered by minimum and maximum:
    # numpy's sort along a two-long axis costs several times more.
    rotated = np.empty_like(faces)
    rotated[:, :2] = faces[:, 1:]
    rotated[:, 2] = faces[:, 0]
    edges = np.empty((faces.shape[0], 3, 2), dtype=faces.dtype)
    np.minimum(faces, rotated, out=edges[:, :, 0])
    np.maximum(faces, rotated, out=edges[:, :, 1])
    return edges.reshape(-1, 2)


def count_overused(keys: npt.NDArray[np.int64]) -> int:
    """Distinct keys present more than twice: edges shared by more than two faces."""
    if keys.size < 3:
        return 0
    keys = np.sort(keys)
    # In sorted order, a value used three or more times equals the one two places on.
    triple = keys[2:][keys[2:] == keys[:-2]]
    return int(np.count_nonzero(np.r_[True, triple[1:] != triple[:-1]])) if triple.size else 0


def count_nonmanifold_edges(faces: IndexArray) -> int:
    """Edges of the face set used by more than two faces."""
    return count_overused(edge_keys(face_edges(faces)))
