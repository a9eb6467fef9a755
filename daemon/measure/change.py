"""The change of a break's width between two scans, from its two cross-sections.

A break's section does not change shape between two scans a day apart: each
wall moves. So the change is measured on the walls themselves rather than as
a difference of two widths: whatever error the section model makes in a width
(a V read as a rectangle, a darker interior) is the same in both scans and
cancels, where a difference of widths would carry it whenever the shape pick
or the fit moved.

Each edge separately, in the outward coordinate y (offset times the side's
sign, so both walls open towards +y), the current half-section is the
reference one mapped by

    d_now(y) = d_ref(y - s - b (y - e)) + c

with e the reference edge (half the reference width) and two parameters: s
moves the wall as a whole (two sides of a crack parting rigidly), b stretches
it about e (a section that widens by scaling, its floor fixed: the walls of a
V turn, its mouth moves most). The edge moves by s / (1 - b), and the width
changes by the sum of the two edges' moves; where the sections are centred
differently in the two scans, one edge's move outward is the other's inward,
and the sum does not see it. The depth offset c, one for both sides, takes up
where each scan's reference surface put the face: a face read a few hundredths
of a millimetre deeper would otherwise read as both walls moving out. Fitted
by weighted least squares, both sides at once (a grid over s
for the start, then Gauss-Newton), the reference interpolated linearly between
its bins and each bin weighted by its own and the reference's beam counts. On
a wall square to the face the stretch is unconstrained (every depth sits at
one offset); a weak prior on b (standard deviation `STRETCH_PRIOR`, a wall
turned by half its width) keeps the fit defined there and moves nothing the
data pins down.

The uncertainty comes from the data, twice. The fit's own: the parameters'
covariance scaled by the residuals' variance per beam (noise, roughness that
is not the same in both scans, any misfit of the model). And the parts': the
current section is also compared piece by piece (crosssection.PARTS stretches
of the break, each against the whole reference), and the standard error of
their mean, widened by Student's t for so few pieces to a 95 % interval's
half over 1.96, counts what varies along the break (a wavering centreline,
the grid's phase) and so escapes the bins' scatter; times sqrt(2), since the
reference scan carried as much of it. The larger of the two is the sigma.
Where fewer than two pieces hold enough beams to be compared (a coarse step, a
short break), that scatter is unknown and the whole fit's sigma alone would
understate the error many times over: the change is then not measured (None).

Plain numpy on two binned sections; no store, no scan.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.drivers.arrays import FloatArray

# Prior standard deviation of the stretch b (dimensionless): only to keep the fit
# defined on vertical walls; real stretches between two scans are far smaller.
STRETCH_PRIOR = 0.5
MAX_ITERATIONS = 20
# Pieces of the current section that must compare with the reference for the scatter
# along the break to be known (two give a spread; Student's t widens it for so few).
MIN_PARTS = 2
# A side needs this many bins on its wall (where the reference's slope shows above
# its noise) to be fitted; below it the change is unknown.
MIN_WALL_BINS = 4


@dataclass(frozen=True)
class EdgeShift:
    """How far one edge moved outward between the two scans, metres."""

    shift_m: float
    sigma_m: float
    stretch: float
    n_bins: int


def edge_moves(params: FloatArray) -> FloatArray:
    """Each edge's outward move, s / (1 - b), and the depth offset, of the parameters."""
    return np.array([params[0] / (1.0 - params[1]), params[2] / (1.0 - params[3]), params[4]])


@dataclass(frozen=True)
class WidthChange:
    """The width now minus the width in the reference scan, metres, and its edges."""

    change_m: float
    sigma_m: float
    left: EdgeShift
    right: EdgeShift
    depth_offset_m: float

    def parameters(self) -> FloatArray:
        """The fit's parameters (s_left, b_left, s_right, b_right, c)."""
        return np.array(
            [
                self.left.shift_m * (1.0 - self.left.stretch),
                self.left.stretch,
                self.right.shift_m * (1.0 - self.right.stretch),
                self.right.stretch,
                self.depth_offset_m,
            ]
        )


def width_change(
    reference: CrossSection, current: CrossSection, reference_width_m: float
) -> WidthChange | None:
    """The width change from `reference` to `current`, its sigma the larger of the fit's
    and its parts' (when `current` has parts); None where either section has too few
    bins on a side to be compared, or fewer than MIN_PARTS of the current's parts do."""
    whole = section_change(reference, current, reference_width_m)
    if whole is None or not current.parts:
        return whole
    # Each part from its own start: started from the whole's solution, a part's fit
    # would lean towards it and understate the scatter.
    found = [section_change(reference, part, reference_width_m) for part in current.parts]
    changes = np.array([c.change_m for c in found if c is not None])
    if len(changes) < MIN_PARTS:
        # Pieces too sparse to compare (a coarse step, a short break): what varies along
        # the break is unknown, and the whole fit's own sigma leaves it out.
        return None
    spread = float(np.std(changes, ddof=1)) / math.sqrt(len(changes))
    along = math.sqrt(2.0) * spread * float(stats.t.ppf(0.975, len(changes) - 1)) / 1.96
    return dataclasses.replace(whole, sigma_m=max(whole.sigma_m, along))


def section_change(
    reference: CrossSection, current: CrossSection, reference_width_m: float
) -> WidthChange | None:
    """The width change from `reference` to `current` by the fit alone."""
    fit = WallFit.of(reference, current, reference_width_m)
    if fit is None:
        return None
    params = np.array([fit.start_shift(0), 0.0, fit.start_shift(1), 0.0, 0.0])
    for _ in range(MAX_ITERATIONS):
        before = edge_moves(params)
        delta = fit.step(params)
        if delta is None:
            return None
        params = params + delta
        # Converged when neither edge's move nor the depth offset changes any more.
        if np.abs(edge_moves(params) - before).max() < 1e-2 * fit.bin_m:
            break
    covariance, used = fit.covariance(params)
    edges = []
    for k in (0, 1):
        s, b = params[2 * k], params[2 * k + 1]
        if used[k] < MIN_WALL_BINS or not abs(b) < 1.0:
            return None
        # The edge moves by s / (1 - b): its first-order sensitivities, for the sigma.
        grad = np.array([1.0 / (1.0 - b), s / (1.0 - b) ** 2])
        block = covariance[2 * k : 2 * k + 2, 2 * k : 2 * k + 2]
        sigma = math.sqrt(max(float(grad @ block @ grad), 0.0))
        edges.append(EdgeShift(float(s / (1.0 - b)), sigma, float(b), used[k]))
    left, right = edges
    # The two edges share the depth offset: their moves are correlated through it.
    g = np.zeros(len(params))
    g[0:2] = [1.0 / (1.0 - params[1]), params[0] / (1.0 - params[1]) ** 2]
    g[2:4] = [1.0 / (1.0 - params[3]), params[2] / (1.0 - params[3]) ** 2]
    sigma = math.sqrt(max(float(g @ covariance @ g), 0.0))
    return WidthChange(left.shift_m + right.shift_m, sigma, left, right, float(params[4]))


Half = tuple[FloatArray, FloatArray, FloatArray]


def _half(section: CrossSection, side: float) -> Half:
    """(y, depth, count) of one side's bins, y = side x offset >= 0, increasing."""
    y = side * section.offset_m
    keep = y >= 0
    order = np.argsort(y[keep])
    return (
        y[keep][order],
        section.depth_m[keep][order],
        section.count[keep][order].astype(np.float64),
    )


class WallFit:
    """The least-squares problem of both sides: parameters (s_left, b_left, s_right,
    b_right, c), the current bins of both sides against the reference's; each bin
    weighted n n_ref / (n + n_ref), the inverse of its variance in units of one beam's."""

    @classmethod
    def of(
        cls, reference: CrossSection, current: CrossSection, reference_width_m: float
    ) -> WallFit | None:
        """The problem of two sections; None where a side has too few bins."""
        halves = [(_half(reference, side), _half(current, side)) for side in (-1.0, 1.0)]
        if any(len(r[0]) < MIN_WALL_BINS or len(c[0]) < MIN_WALL_BINS for r, c in halves):
            return None
        return cls(halves, max(reference_width_m, 0.0) / 2)

    def __init__(self, halves: list[tuple[Half, Half]], edge_m: float) -> None:
        self.halves = halves
        self.edge_m = edge_m
        self.bin_m = float(np.median(np.concatenate([np.diff(r[0]) for r, _ in halves])))
        self.prior = np.array([0.0, 1.0 / STRETCH_PRIOR**2, 0.0, 1.0 / STRETCH_PRIOR**2, 0.0])

    def start_shift(self, k: int) -> float:
        (y_ref, d_ref, _), (y, d, n) = self.halves[k]
        return start_shift(y, d, n, y_ref, d_ref, self.bin_m)

    def linearised(self, params: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Residuals, Jacobian (of the model) and weights of every current bin."""
        residuals, rows, weights = [], [], []
        for k, ((y_ref, d_ref, n_ref), (y, d, n)) in enumerate(self.halves):
            s, b = params[2 * k], params[2 * k + 1]
            back = y - s - b * (y - self.edge_m)
            inside = (back >= y_ref[0]) & (back <= y_ref[-1])
            half_bin = self.bin_m / 2
            slope = (
                np.interp(back + half_bin, y_ref, d_ref) - np.interp(back - half_bin, y_ref, d_ref)
            ) / self.bin_m
            counts = np.interp(back, y_ref, n_ref)
            jacobian = np.zeros((len(y), len(params)))
            jacobian[:, 2 * k] = -slope
            jacobian[:, 2 * k + 1] = -slope * (y - self.edge_m)
            jacobian[:, 4] = 1.0
            residuals.append(d - np.interp(back, y_ref, d_ref) - params[4])
            rows.append(jacobian)
            weights.append(np.where(inside, n * counts / (n + counts), 0.0))
        return np.concatenate(residuals), np.vstack(rows), np.concatenate(weights)

    def normal(self, params: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The normal matrix and right-hand side (in units of the variance per beam), and
        the weights."""
        residual, jacobian, weight = self.linearised(params)
        dof = max(int(np.count_nonzero(weight > 0)) - len(params), 1)
        variance = max(float(np.sum(weight * residual**2)) / dof, 1e-18)
        weighted = jacobian * weight[:, None]
        matrix = weighted.T @ jacobian / variance + np.diag(self.prior)
        rhs = weighted.T @ residual / variance - self.prior * params
        return matrix, rhs, weight

    def objective(self, params: FloatArray, variance: float) -> float:
        """What the fit minimises at a fixed variance per beam: the weighted squared
        residuals over the variance, plus the prior's term."""
        residual, _, weight = self.linearised(params)
        return float(np.sum(weight * residual**2)) / variance + float(self.prior @ params**2)

    def variance(self, params: FloatArray) -> float:
        """The residuals' variance per beam at `params`."""
        residual, _, weight = self.linearised(params)
        dof = max(int(np.count_nonzero(weight > 0)) - len(params), 1)
        return max(float(np.sum(weight * residual**2)) / dof, 1e-18)

    def step(self, params: FloatArray) -> FloatArray | None:
        """The Gauss-Newton step; None where the sections leave it undetermined (a wall
        with no slope in the overlap)."""
        matrix, rhs, _ = self.normal(params)
        try:
            step = np.linalg.solve(matrix, rhs)
        except np.linalg.LinAlgError:
            return None
        return step if np.isfinite(step).all() else None

    def covariance(self, params: FloatArray) -> tuple[FloatArray, list[int]]:
        """The parameters' covariance, and the bins each side used."""
        matrix, _, weight = self.normal(params)
        sizes = [len(c[0]) for _, c in self.halves]
        used = [int(np.count_nonzero(w > 0)) for w in np.split(weight, [sizes[0]])]
        return np.linalg.pinv(matrix), used


def start_shift(
    y: FloatArray, d: FloatArray, n: FloatArray, y_ref: FloatArray, d_ref: FloatArray, bin_m: float
) -> float:
    """The whole-wall shift that fits best on a grid of half bins over half the
    reference's span, for Gauss-Newton to start from."""
    span = (y_ref[-1] - y_ref[0]) / 2
    shifts = np.arange(-span, span + bin_m / 4, bin_m / 2)
    back = y[None, :] - shifts[:, None]
    inside = (back >= y_ref[0]) & (back <= y_ref[-1])
    predicted = np.interp(back, y_ref, d_ref)
    weights = np.where(inside, n[None, :], 0.0)
    total = weights.sum(axis=1)
    cost = np.sum(weights * (d[None, :] - predicted) ** 2, axis=1) / np.maximum(total, 1e-12)
    # A shift that leaves too little overlap fits noise; keep those with most of it.
    cost[total < 0.5 * total.max()] = np.inf
    return float(shifts[int(np.argmin(cost))])
