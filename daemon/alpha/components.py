"""Components of the interior tetrahedra: the face adjacency and its spanning forests.

Tetrahedra u, v sharing a face are joined at max(R_u, R_v), the alpha from which both are
interior. By Kruskal's construction the edges of a minimum spanning forest of weight
<= alpha span every component at alpha, so components(alpha) = #{R <= alpha} -
#{forest edges <= alpha} (docs/alpha-shapes.md). Also a direct count at one alpha (one
pass of connected components) and the adjacency among the tetrahedra below a bound.

What this module does not do: it does not search for alpha (`search`) nor build faces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from crackwatch.daemon.alpha.delaunay import IndexArray
from crackwatch.drivers.arrays import FloatArray


@dataclass(frozen=True, eq=False)
class Adjacency:
    """Face adjacency among the tetrahedra with R <= upper_m: exact for every alpha up to it.

    A face towards a tetrahedron left out (R > upper_m, exterior at any such alpha) counts
    as a hull face, which is all that classification and components need.
    """

    upper_m: float
    tets: IndexArray  # (k,) ascending indices of the tetrahedra kept
    neighbors: IndexArray  # (k, 4) positions in `tets` across each face; -1: hull or left out


def component_count(radius_m: FloatArray, adjacency: Adjacency, alpha: float) -> int:
    """Components of the interior tetrahedra at alpha <= adjacency.upper_m: one pass.

    `radius_m` (m,) is the R of all tetrahedra.
    """
    nb = adjacency.neighbors
    k = nb.shape[0]
    keep = radius_m[adjacency.tets] <= alpha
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


def forest_weights(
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
    storage order, which the stable argsort inside scipy's Kruskal passes in linear time;
    and no edge list is sorted or deduplicated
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
    # np.take, np.compress and column sums: faster than fancy indexing, a boolean mask
    # and count_nonzero(axis=1) on these (k, 4) arrays.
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


def less(values: FloatArray, removed: FloatArray) -> FloatArray:
    """Ascending `values` less one entry per entry of `removed` (ascending, a sub-multiset)."""
    # The i-th of k equal entries of `removed` takes the i-th of the equal `values`.
    tie = np.arange(removed.size) - np.searchsorted(removed, removed)
    return np.delete(values, np.searchsorted(values, removed) + tie)


def spanning_forest(
    n_nodes: int, u: IndexArray, v: IndexArray, w: FloatArray
) -> tuple[IndexArray, IndexArray, FloatArray]:
    """Edges (u, v, w) of a minimum spanning forest of the graph; w > 0."""
    if u.size == 0:
        return u, v, w
    graph = csr_array((w, (u, v)), shape=(n_nodes, n_nodes))
    forest = minimum_spanning_tree(graph, overwrite=True).tocoo()
    return forest.row.astype(np.intp), forest.col.astype(np.intp), forest.data
