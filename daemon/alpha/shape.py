"""The result of the engine: `AlphaShape`, a mesh with how it was made.

What this module does not do: it computes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.alpha.search import SearchStep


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
        kind: "solid" (the boundary of the interior tetrahedra, closed) or "surface" (that
            boundary and the singular triangles of the complex: `AlphaComplex.surface`).
        orientation: "outward" (away from the interior, a solid) or "towards_scanner"
            (every face's normal towards the viewpoint, a surface).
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
    kind: str = "solid"
    orientation: str = "outward"
