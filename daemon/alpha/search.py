"""The automatic alpha's search: the smallest candidate meeting coverage and components.

One search for the untiled complex and the tiled one: both hand it the candidates (sorted
distinct radii), the per-point alphas and a way to count components at candidates; it
returns where the predicate first holds and the steps that show why (docs/alpha-shapes.md
states the predicate and why this finds it exactly). The optional manifold part is a
gallop and bisection over the candidates that pass, with a probe the caller gives.

What this module does not do: it computes no radius, adjacency or mesh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import BoolArray, FloatArray


class SearchStep(NamedTuple):
    """One evaluation of the automatic-alpha predicate: the alpha and why it passed or not."""

    alpha: float
    accepted: bool
    reason: str


class NotCovered(Exception):
    """No candidate leaves at most the allowed points outside; `cover_m` would."""

    def __init__(self, cover_m: float, allowed: int) -> None:
        super().__init__(f"leaves at most {allowed} points outside: that needs {cover_m} m")
        self.cover_m = cover_m
        self.allowed = allowed


class TooManyComponents(Exception):
    """No candidate from the covering one on has few enough components."""

    def __init__(self, counts: npt.NDArray[np.intp], max_components: int) -> None:
        super().__init__(f"gives at most {max_components} components (fewest: {int(counts.min())})")
        self.counts = counts
        self.max_components = max_components


@dataclass(frozen=True, eq=False)
class Found:
    """Where the predicate (coverage and components) first holds among the candidates.

    Attributes:
        start: index of the first candidate that covers.
        counts: component counts at candidates[start:] (at least up to the first fit).
        fits: counts <= max_components.
        first: index in `counts` of the first fit; the alpha is candidates[start + first].
        steps: the rejected steps just below coverage and just below the first fit.
    """

    start: int
    counts: npt.NDArray[np.intp]
    fits: BoolArray
    first: int
    steps: list[SearchStep]


def allowed_outside(max_outside: float, n_points: int) -> int:
    """Points allowed outside for a fraction `max_outside` of n_points."""
    return int(np.floor(max_outside * n_points))


def outside_reason(n_out: int, allowed: int) -> str:
    return f"{n_out} points outside the solid > {allowed} allowed"


def components_reason(n_comp: int, max_components: int) -> str:
    return f"{n_comp} components of interior tetrahedra > {max_components}"


def accepted_reason(n_out: int, n_comp: int, manifold: bool) -> str:
    tail = ", manifold boundary" if manifold else ""
    return f"{n_out} points outside, {n_comp} component(s){tail}"


def cover_alpha(point_alpha_m: FloatArray, allowed: int) -> float:
    """The smallest alpha leaving at most `allowed` points outside."""
    n = point_alpha_m.size
    return float(np.partition(point_alpha_m, n - 1 - allowed)[n - 1 - allowed])


def first_fit(
    candidates: FloatArray,
    point_alpha_m: FloatArray,
    allowed: int,
    count: Callable[[FloatArray], npt.NDArray[np.intp]],
    max_components: int,
) -> Found:
    """The first candidate with at most `allowed` points outside and few enough components.

    `count(c)` gives the component counts at the ascending candidates c, at least up to
    and including the first with at most `max_components` (all of them if none has).

    Raises:
        NotCovered: no candidate covers.
        TooManyComponents: no covering candidate has few enough components.
    """
    cover_m = cover_alpha(point_alpha_m, allowed)
    steps: list[SearchStep] = []
    start = int(np.searchsorted(candidates, cover_m, side="left"))
    if start > 0:
        below = float(candidates[start - 1])
        n_out = int(np.count_nonzero(point_alpha_m > below))
        steps.append(SearchStep(below, False, outside_reason(n_out, allowed)))
    if start == candidates.size:
        raise NotCovered(cover_m, allowed)
    counts = count(candidates[start:])
    fits = counts <= max_components
    if not fits.any():
        raise TooManyComponents(counts, max_components)
    first = int(np.argmax(fits))
    if first > 0:
        below = float(candidates[start + first - 1])
        steps.append(
            SearchStep(below, False, components_reason(int(counts[first - 1]), max_components))
        )
    return Found(start, counts, fits, first, steps)


def accept(
    found: Found, candidates: FloatArray, point_alpha_m: FloatArray
) -> tuple[float, list[SearchStep]]:
    """The alpha `found` and its steps, the accepted one last (no manifold part)."""
    alpha = float(candidates[found.start + found.first])
    n_out = int(np.count_nonzero(point_alpha_m > alpha))
    n_comp = int(found.counts[found.first])
    return alpha, [*found.steps, SearchStep(alpha, True, accepted_reason(n_out, n_comp, False))]


def gallop_bisect(
    pool: FloatArray, probe: Callable[[float], SearchStep], steps: list[SearchStep]
) -> tuple[float, list[SearchStep]]:
    """Gallop up `pool` to a candidate the probe accepts, then bisect back to a transition.

    Every rejected probe is appended to `steps`, the accepted result last.

    Raises:
        LookupError: no candidate of the pool is accepted (the last rejection's reason).
    """

    def run(i: int) -> SearchStep:
        step = probe(float(pool[i]))
        if not step.accepted:
            steps.append(step)
        return step

    bad, good, stride = -1, 0, 1
    step = run(good)
    while not step.accepted:
        if good == pool.size - 1:
            raise LookupError(step.reason)
        bad, good, stride = good, min(good + stride, pool.size - 1), stride * 2
        step = run(good)
    accepted = step
    while good - bad > 1:
        mid = (good + bad) // 2
        step = run(mid)
        if step.accepted:
            accepted, good = step, mid
        else:
            bad = mid
    steps.append(accepted)
    return float(pool[good]), steps
