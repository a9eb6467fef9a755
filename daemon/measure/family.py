"""A shape-free cross-section: one continuous family of sections fitted to a break's beams.

The beams across a break, collapsed onto one section and binned (`crosssection.py`),
are compared with every member of one family of sections seen through the beam's
footprint. The mouth's two edges are parameters of the fit, so the width is read
where the surface leaves the reference plane, each edge on its own; no shape is
chosen from a list, and a section between two named shapes reads between them.

The family: a mouth from `left_m` to `right_m`; the deepest point D deep at a
fraction t of the way across; a share `wall_share` of D dropping vertically at the
mouth (a sharp edge); below it each wall the quadrant of a superellipse
|x|^a + (d' / D')^a = 1, x the offset from the deepest point over that wall's
width (a = 1 a V, 2 a semi-ellipse, large a a rectangle, a trapezoid between;
t off the middle makes the walls differ). Its fill factor (area over width x
depth) is continuous in a and the wall share.

A beam's range is the power-weighted mean over its footprint, a Gaussian of
standard deviation sigma across the break: the face returns power 1, the section
`interior` times the cosine of its slope (a Lambertian surface darker or brighter
than the face). The intensities themselves are never used: their transfer is the
instrument's and unknown. A phase-based instrument's phasor sum is the same to
first order; a strongest-return instrument keeps the dominant surface, which
reads as a sharper blur: the blur is free, from SIGMA_FLOOR of the nominal
footprint to SIGMA_SLACK times the footprint spread by the incidence across the
break.

The width's uncertainty is read from the family itself: from the best fit's
width outwards, the width is held at a grid of trial values, every other
parameter refitted (each start's fit followed along the grid), and the width's
sigma is its root mean square distance from the best under the profile's
likelihood exp(-chi2 / 2), chi2 the misfit's growth in units of the residual
variance (or the scan's range noise where that is larger, the bins weighted by
their beams and the residuals' correlation along the section counted). Sections
the beams cannot tell apart (a steep dim wall and a blurred sharp edge, a
narrower deeper section and a wider shallower one) fit alike, so their widths
weigh in. The best fit's own width is the one reported: where the profile is
flat (a section a few footprints wide) the likelihood's mean would pull every
section towards the middle of the family, a rectangle wider and a V narrower
still.

Not here: which beams form the section (`profile.py`), the three-shape model used
where a break is too few beams wide for this family (`section.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import gammaln

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.drivers.arrays import FloatArray

# The blur may be this much wider than the nominal footprint spread by the
# incidence (a wobbling edge and the collapse onto one section widen it).
SIGMA_SLACK = 1.25
# Below this share of the nominal footprint the blur is a strongest return's or an
# ideal beam's; the bound keeps the quadrature over the section resolved.
SIGMA_FLOOR = 0.1
# Superellipse exponents: walls bowed out slightly (0.7) to nearly square (30).
EXPONENT_BOUNDS = (0.7, 30.0)
# The fit starts from each of these exponents (a V, a semi-ellipse, nearly square).
EXPONENT_STARTS = (1.0, 2.0, 6.0, 25.0)
# The deepest point lies at least this share of the mouth from either edge.
DEEPEST_BOUNDS = (0.1, 0.9)
# At most this share of the depth drops vertically at the mouth (all of it leaves
# no wall to fit; a rectangle is reached by the exponent as well).
MAX_WALL_SHARE = 0.95
MAX_EVALUATIONS = 80
# Misfit growth that bounds a 2-sigma interval (one parameter).
TWO_SIGMA_CHI2 = 4.0
# The width's profile: held widths in steps of this share of the best fit's width,
# out to where the misfit has grown by PROFILE_CUT (a likelihood of exp(-4.5), 1 %
# of the best's) or at most GRID_STEPS steps each side.
GRID_SHARE = 0.06
PROFILE_CUT = 9.0
GRID_STEPS = 16
# A fitted blur this close to a bound says nothing of the beam.
PINNED = 0.98
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(24)


def fill_factor(exponent: float) -> float:
    """Area over width x depth of a superellipse section of exponent `exponent`."""
    a = exponent
    return float(np.exp(2 * gammaln(1 + 1 / a) - gammaln(1 + 2 / a)))


def shape_label(fill: float) -> str:
    """A descriptive word for a fill factor: "v", "rounded" or "rect", split at the
    midpoints between a V's 1/2, a semi-ellipse's pi/4 and a rectangle's 1. A label
    only: no width depends on it."""
    if fill <= 0.5 * (0.5 + np.pi / 4):
        return "v"
    if fill < 0.5 * (np.pi / 4 + 1.0):
        return "rounded"
    return "rect"


@dataclass(frozen=True)
class SectionShape:
    """One member of the family (metres, offsets from the centreline).

    Attributes:
        left_m, right_m: the mouth's edges.
        deepest_m: offset of the deepest point (between the edges).
        depth_m: its depth.
        exponent: the left wall's superellipse exponent.
        wall_share: the share of the depth that drops vertically at the mouth.
        interior: the section's reflectance over the face's.
        exponent_right: the right wall's exponent (None: the left's). At oblique
            incidence across the break the far wall is seen sheared into a ramp D tan
            wide while the near one stays steep: the two walls differ.
    """

    left_m: float
    right_m: float
    deepest_m: float
    depth_m: float
    exponent: float
    wall_share: float = 0.0
    interior: float = 1.0
    exponent_right: float | None = None

    @property
    def width_m(self) -> float:
        return self.right_m - self.left_m

    @property
    def right_exponent(self) -> float:
        return self.exponent if self.exponent_right is None else self.exponent_right

    @property
    def fill(self) -> float:
        left = (self.deepest_m - self.left_m) * fill_factor(self.exponent)
        right = (self.right_m - self.deepest_m) * fill_factor(self.right_exponent)
        walls = (left + right) / self.width_m
        return self.wall_share + (1.0 - self.wall_share) * walls

    def depth_and_power(self, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Depth (metres) and returned power over the face's at offsets `v`."""
        side = np.where(
            v < self.deepest_m, self.deepest_m - self.left_m, self.right_m - self.deepest_m
        )
        x = np.clip(np.abs(v - self.deepest_m) / np.maximum(side, 1e-12), 0.0, 1.0)
        a = np.where(v < self.deepest_m, self.exponent, self.right_exponent)
        inside = (v > self.left_m) & (v < self.right_m)
        rest = np.clip(1.0 - x**a, 0.0, 1.0)
        share = self.wall_share
        depth = np.where(inside, self.depth_m * (share + (1.0 - share) * rest ** (1.0 / a)), 0.0)
        # |dd/dv| = (1 - share) D / side x^(a-1) rest^(1/a - 1): vertical at the mouth
        # for a > 1; the sharp edge itself has no width across.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            slope = (1.0 - share) * self.depth_m / side * x ** (a - 1.0) * rest ** (1.0 / a - 1.0)
        slope = np.where(np.isfinite(slope), slope, np.inf)
        power = np.where(inside, self.interior / np.hypot(1.0, slope), 1.0)
        return depth, power


def model_depth(v: FloatArray, shape: SectionShape, sigma_m: float) -> FloatArray:
    """(n,) modelled depth at beam offsets `v`: the footprint's (a Gaussian of standard
    deviation `sigma_m`) power-weighted mean depth, the face outside the mouth at
    depth 0 and power 1. Gauss-Legendre quadrature over each wall."""
    v = np.asarray(v, dtype=np.float64)
    weighted = np.zeros(len(v))
    excess = np.zeros(len(v))
    for a_m, b_m in ((shape.left_m, shape.deepest_m), (shape.deepest_m, shape.right_m)):
        if b_m <= a_m:
            continue
        mid, half = 0.5 * (a_m + b_m), 0.5 * (b_m - a_m)
        y = mid + half * _NODES
        depth, power = shape.depth_and_power(y)
        kernel = np.exp(-0.5 * ((v[:, None] - y[None, :]) / sigma_m) ** 2)
        kernel *= (half * _WEIGHTS / (sigma_m * np.sqrt(2 * np.pi)))[None, :]
        weighted += kernel @ (power * depth)
        excess += kernel @ (power - 1.0)
    return weighted / (1.0 + excess)


@dataclass(frozen=True)
class FamilyStart:
    """Where the fit starts and what bounds it.

    Attributes:
        width_m, depth_m, centre_m: the rough mouth width, depth and centre.
        sigma_m: the nominal footprint's sigma across the break (spread by incidence).
        noise_m: the scan's range noise per beam (the floor of the residual variance).
    """

    width_m: float
    depth_m: float
    centre_m: float
    sigma_m: float
    noise_m: float = 0.0


@dataclass(frozen=True)
class FamilyFit:
    """A fitted member of the family and what the beams say of its width.

    Attributes:
        shape: the section.
        sigma_m: the fitted blur across the break.
        sigma_bounds_m: the blur's bounds.
        width_sigma_m: the width's standard uncertainty: half its 2-sigma interval
            over the family (every member the beams cannot tell from the best), halved.
        width_interval_m: that interval (low, high).
        depth_sigma_m: the depth's standard error at the best fit.
        rms_m: the root mean square misfit per beam.
    """

    shape: SectionShape
    sigma_m: float
    sigma_bounds_m: tuple[float, float]
    width_sigma_m: float
    width_interval_m: tuple[float, float]
    depth_sigma_m: float
    rms_m: float

    @property
    def sigma_at_upper_bound(self) -> bool:
        return self.sigma_m >= PINNED * self.sigma_bounds_m[1]


@dataclass(frozen=True)
class _Problem:
    """The binned beams and the parameters' bounds (p: centre, width, t, depth,
    log exponent, wall share, sigma, log right exponent)."""

    offset_m: FloatArray
    depth_m: FloatArray
    weight: FloatArray
    box_m: float
    lo: FloatArray
    hi: FloatArray

    def shape_of(self, p: FloatArray) -> SectionShape:
        centre, width, t, depth, log_a, share = p[:6]
        left = centre - width / 2
        return SectionShape(
            float(left),
            float(left + width),
            float(left + t * width),
            float(depth),
            float(np.exp(log_a)),
            float(share),
            exponent_right=float(np.exp(p[7])),
        )

    def residual(self, p: FloatArray) -> FloatArray:
        blur = float(np.hypot(p[6], self.box_m))
        return (model_depth(self.offset_m, self.shape_of(p), blur) - self.depth_m) * self.weight

    def solve(
        self, first: FloatArray, fixed_width: float | None = None
    ) -> tuple[FloatArray, float]:
        """Least squares from `first`; with `fixed_width`, the width held there.
        Returns the parameters and the cost (half the sum of squared residuals)."""
        margin = 1e-9 * (np.abs(self.lo) + np.abs(self.hi) + 1e-12)
        x0 = np.clip(first, self.lo + margin, self.hi - margin)
        if fixed_width is None:
            sol = least_squares(
                self.residual,
                x0,
                bounds=(self.lo, self.hi),
                x_scale="jac",
                max_nfev=MAX_EVALUATIONS,
            )
            return sol.x, float(sol.cost)
        free = np.r_[0, 2:8]

        def held(q: FloatArray) -> FloatArray:
            return self.residual(np.insert(q, 1, fixed_width))

        sol = least_squares(
            held,
            x0[free],
            bounds=(self.lo[free], self.hi[free]),
            x_scale="jac",
            max_nfev=MAX_EVALUATIONS,
        )
        return np.insert(sol.x, 1, fixed_width), float(sol.cost)


def fit_family(section: CrossSection, start: FamilyStart) -> FamilyFit:
    """Fit the family to the binned, collapsed beams `section` from `start`: the best of
    the fits from EXPONENT_STARTS, and the width's spread about it under the misfit's
    profile over the width."""
    problem = _problem(section, start)
    solutions = [problem.solve(_first(start, a0)) for a0 in EXPONENT_STARTS]
    best, cost = min(solutions, key=lambda s: s[1])
    unit = _unit_variance(problem, best, cost, start.noise_m)
    profile = _width_profile(problem, [p for p, _ in solutions], float(best[1]), unit)
    width = float(best[1])
    spread = profile.spread_about(width)
    _, depth_sd = _standard_errors(problem, best, unit)
    return FamilyFit(
        shape=problem.shape_of(best),
        sigma_m=float(best[6]),
        sigma_bounds_m=(float(problem.lo[6]), float(problem.hi[6])),
        width_sigma_m=spread,
        width_interval_m=(width - 2 * spread, width + 2 * spread),
        depth_sigma_m=depth_sd,
        rms_m=float(np.sqrt(2 * cost / problem.weight.dot(problem.weight))),
    )


def _problem(section: CrossSection, start: FamilyStart) -> _Problem:
    """The fit's data and bounds; the bins' own box (their width over sqrt(12)) blurs
    the binned depths on top of the footprint."""
    v = np.asarray(section.offset_m, dtype=np.float64)
    box = section.sigma_m / 4.0 / np.sqrt(12.0) if section.sigma_m > 0 else 0.0
    w0 = max(start.width_m, 1e-4)
    span = float(v.max() - v.min())
    lo = [
        start.centre_m - w0,
        0.2 * w0,
        DEEPEST_BOUNDS[0],
        1e-5,
        np.log(EXPONENT_BOUNDS[0]),
        0.0,
        SIGMA_FLOOR * start.sigma_m,
        np.log(EXPONENT_BOUNDS[0]),
    ]
    hi = [
        start.centre_m + w0,
        max(4 * w0, 0.5 * span),
        DEEPEST_BOUNDS[1],
        3 * start.depth_m + 1e-3,
        np.log(EXPONENT_BOUNDS[1]),
        MAX_WALL_SHARE,
        SIGMA_SLACK * start.sigma_m,
        np.log(EXPONENT_BOUNDS[1]),
    ]
    return _Problem(
        offset_m=v,
        depth_m=np.asarray(section.depth_m, dtype=np.float64),
        weight=np.sqrt(np.asarray(section.count, dtype=np.float64)),
        box_m=box,
        lo=np.array(lo),
        hi=np.array(hi),
    )


def _unit_variance(problem: _Problem, best: FloatArray, cost: float, noise_m: float) -> float:
    """The variance per beam that a change of misfit is measured in: the residuals'
    (a misfit of the model counts as noise) or the range noise, whichever is larger,
    over the share of the bins that are independent (residuals correlated from bin to
    bin, as a model's misfit is, count as fewer bins: (1 - r) / (1 + r) of them)."""
    residual = problem.residual(best)
    dof = max(len(residual) - len(best), 1)
    variance = max(2 * cost / dof, noise_m**2)
    if len(residual) > 2:
        r = float(np.corrcoef(residual[:-1], residual[1:])[0, 1])
        if np.isfinite(r) and r > 0:
            variance *= (1 + r) / (1 - min(r, 0.95))
    return variance


def _standard_errors(problem: _Problem, best: FloatArray, unit: float) -> tuple[float, float]:
    """Linearised standard errors of the width and the depth (parameters 1 and 3), from
    central differences of the residuals; a parameter at a bound is stepped inside."""
    scale = np.maximum(np.abs(best), problem.hi - problem.lo)
    step = 1e-5 * scale
    columns = []
    for k in range(len(best)):
        up, down = best.copy(), best.copy()
        up[k] = min(best[k] + step[k], problem.hi[k])
        down[k] = max(best[k] - step[k], problem.lo[k])
        columns.append((problem.residual(up) - problem.residual(down)) / (up[k] - down[k]))
    jac = np.column_stack(columns)
    cov = np.linalg.pinv(jac.T @ jac) * unit
    width_var, depth_var = cov[1, 1], cov[3, 3]
    return (
        float(np.sqrt(width_var)) if width_var > 0 else 0.0,
        float(np.sqrt(depth_var)) if depth_var > 0 else 0.0,
    )


def misfit_profile(section: CrossSection, start: FamilyStart, widths_m: FloatArray) -> FloatArray:
    """(k,) the growth of the misfit (the sum of the bins' squared residuals weighted
    by their beams, square metres) over the best fit's, with the width held at each of
    `widths_m` (k,), every other parameter refitted from each fit from EXPONENT_STARTS.
    Over a range noise's variance per beam, it is a chi2."""
    problem = _problem(section, start)
    solutions = [problem.solve(_first(start, a0)) for a0 in EXPONENT_STARTS]
    cost = min(c for _, c in solutions)
    held = []
    for w in np.asarray(widths_m, dtype=np.float64):
        held.append(min(problem.solve(p, fixed_width=float(w))[1] for p, _ in solutions))
    return 2.0 * (np.asarray(held) - min(cost, *held))


def _first(start: FamilyStart, exponent: float) -> FloatArray:
    """The fit's first parameters from `start` with both walls' `exponent`."""
    log_a = np.log(exponent)
    return np.array(
        [start.centre_m, start.width_m, 0.5, start.depth_m, log_a, 0.3, start.sigma_m, log_a]
    )


@dataclass(frozen=True, eq=False)
class _WidthProfile:
    """The family's least misfit with the width held at each of a uniform grid of
    widths (every other parameter refitted)."""

    width: FloatArray
    cost: FloatArray
    unit: float
    step_m: float

    def spread_about(self, width_m: float) -> float:
        """The root mean square distance of the width from `width_m` under the profile
        likelihood exp(-chi2 / 2) over the grid (a flat prior over the widths the grid
        spans), the grid's own step counted as a uniform error."""
        chi2 = 2.0 * (self.cost - self.cost.min()) / self.unit
        weight = np.exp(-0.5 * chi2)
        weight /= weight.sum()
        variance = float(weight @ (self.width - width_m) ** 2) + self.step_m**2 / 12.0
        return float(np.sqrt(variance))


def _width_profile(
    problem: _Problem, starts: list[FloatArray], width_m: float, unit: float
) -> _WidthProfile:
    """The misfit's profile over the width: from the best fit's `width_m` outwards in
    steps of GRID_SHARE of it (at least a bin) on each side, each held width refitted
    from every branch's fit at the previous one (the fits from each exponent started
    from, followed along: the family's valleys are not one), until the misfit has grown
    by PROFILE_CUT units `unit` over the least so far, the width's bound, or
    GRID_STEPS steps."""
    bin_m = problem.box_m * np.sqrt(12.0)
    step = max(GRID_SHARE * width_m, bin_m)
    widths: list[float] = []
    costs: list[float] = []
    for sign in (-1.0, 1.0):
        branch = _distinct(problem, starts)
        for k in range(0 if sign < 0 else 1, GRID_STEPS + 1):
            held = width_m + sign * k * step
            if not problem.lo[1] < held < problem.hi[1]:
                break
            fits = [problem.solve(p, fixed_width=held) for p in branch]
            branch = _distinct(problem, [p for p, _ in fits])
            c = min(c for _, c in fits)
            widths.append(held)
            costs.append(c)
            if 2.0 * (c - min(costs)) / unit > PROFILE_CUT:
                break
    order = np.argsort(widths)
    return _WidthProfile(
        width=np.asarray(widths)[order],
        cost=np.asarray(costs)[order],
        unit=unit,
        step_m=step,
    )


def _distinct(problem: _Problem, fits: list[FloatArray]) -> list[FloatArray]:
    """`fits` less those within a thousandth of the bounds' span of an earlier one
    (branches that have joined one valley)."""
    span = problem.hi - problem.lo
    kept: list[FloatArray] = []
    for p in fits:
        if all(np.max(np.abs(p - q) / span) > 1e-3 for q in kept):
            kept.append(p)
    return kept
