"""A break's cross-section: its shape, mouth width and depth, fitted to the beams across it.

The beams near a break, collapsed onto one cross-section (offset from the
centreline against depth below the reference plane), are compared with a
model: the true section P (rectangular, V or rounded, of mouth width w and
depth D) seen through the beam's footprint, a Gaussian of standard deviation
sigma across the break. A beam's range is the power-weighted mean over its
footprint, and a surface tilted from the beam returns less power than the
face (Lambertian: the cosine of its slope), so a beam that straddles an edge
(a mixed pixel) returns a depth between the two surfaces, pulled towards the
brighter one: a V's or a rounded section's walls count for less than the face,
a rectangle's floor as much. The same model gives each beam's brightness over
the face's, which the scan's intensities show.

The fit gives the shape, the section's fill factor (its area over w x D: 1,
1/2, pi/4) and D, which turn the integral of depth across the break into a
width (`profile.py`), less the share of the section that the dimmer walls hide
(`seen_fraction`: 1 for a rectangle or an unblurred beam). Where shapes
explain the depths alike (a blurred V, rounded section and narrower rectangle
can), the beams' brightness picks one; without it, the rectangle.

The nominal footprint is the instrument's (the HDS 7000's 3.5 mm at 0.1 m
growing by 0.3 mrad, read as a 1/e^2 diameter, so sigma = diameter / 4). On a
section wide enough to resolve (RESOLVE_WIDTHS), the fit lets sigma range from 0
(an ideal beam) to SIGMA_SLACK times that, and the edges tell it. On a narrower
one they cannot: the beams see the section's area and its blurred spread, the
sum of the section's and the blur's variances, and a free sigma slides along
that ridge to its bound (a narrow, deep rectangle: 5.5 mm deep for a 3-4 mm V
at 1 mrad). There sigma is pinned to the blur the caller knows: measured on the
same scan's resolved breaks (`analysis.py`), else the nominal footprint; unless the
point spacing, not the blur, is what hides the section (a coarse step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

from crackwatch.drivers.arrays import FloatArray

FOOTPRINT_M = 3.5e-3
FOOTPRINT_RANGE_M = 0.1
DIVERGENCE_RAD = 0.3e-3
FILL = {"rect": 1.0, "v": 0.5, "rounded": np.pi / 4}
# The blur may be up to this much wider than the nominal footprint (range and
# incidence spread it); wider, a blurred rectangle would pass for a V.
SIGMA_SLACK = 1.25
MAX_EVALUATIONS = 60
# A fitted blur this close to its upper bound is pinned there.
PINNED = 0.99
SHAPE_CHI2 = 9.0
RESOLVE_WIDTHS = 3.0
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(32)
# Grid nodes across a section whose beams' offsets are smeared (`_smeared`).
SMEAR_NODES = 321


def footprint_sigma_m(range_m: float) -> float:
    """Nominal standard deviation of the beam's footprint across a break at `range_m`."""
    diameter = FOOTPRINT_M + DIVERGENCE_RAD * max(range_m - FOOTPRINT_RANGE_M, 0.0)
    return diameter / 4.0


@dataclass(frozen=True)
class ScanBlur:
    """The beam's blur as measured on one scan's resolved sections, over the nominal.

    Attributes:
        ratio: the median of the fitted blur / nominal footprint sigma: the blur pinned
            on the sections too narrow to show their own.
        max_ratio: the largest: the cap on a resolved section's blur when its own fit
            ran to the nominal bound (a rectangle passing for a V by widening its blur).
        mixing_ratio: the median over the resolved rectangular sections, or None: a
            rectangle's floor returns as the face does, so its blur is the footprint's
            alone, and the blur of another shape is the footprint's up to this, a
            smear of the beams' offsets beyond (a bend, a narrowing break collapsed
            onto one section, which keeps each beam's own return).
        measured: False for `NOMINAL_BLUR`, the instrument's footprint as specified,
            which stands in where no section of the scan measured it.
    """

    ratio: float
    max_ratio: float
    mixing_ratio: float | None = None
    measured: bool = True

    def mixing_m(self, sigma0: float) -> float:
        """The footprint's mixing blur for a nominal `sigma0`, metres (inf: unknown)."""
        return np.inf if self.mixing_ratio is None else self.mixing_ratio * sigma0

    @property
    def pin_ratio(self) -> float:
        """The blur pinned on a section too narrow to show its own: the footprint's
        (`mixing_ratio`) where the rectangles measured it, else `ratio`."""
        return self.ratio if self.mixing_ratio is None else self.mixing_ratio


# The nominal footprint (FOOTPRINT_M, DIVERGENCE_RAD): what a scan with no
# resolved section has to go by.
NOMINAL_BLUR = ScanBlur(1.0, SIGMA_SLACK, None, measured=False)


def resolved(width0: float, sigma0: float, spacing_m: float, blur: ScanBlur | None = None) -> bool:
    """True when a section `width0` wide shows its shape and its blur: at least
    RESOLVE_WIDTHS footprint sigmas and point spacings across. The footprint is
    the nominal `sigma0`, or the scan's as its resolved sections measured it
    (`blur`: an ideal beam's is a tenth of the nominal)."""
    footprint = sigma0 if blur is None else blur.pin_ratio * sigma0
    return width0 >= RESOLVE_WIDTHS * max(footprint, spacing_m)


@dataclass(frozen=True, eq=False)
class Brightness:
    """The beams' returned intensity across a break, over the face's.

    Attributes:
        relative: (n,) each fitted beam's intensity over the face's mean.
        face_sigma: the standard deviation of that ratio over the face's beams (its
            texture and the instrument's noise).
        n_face: how many face beams set the level.
    """

    relative: FloatArray
    face_sigma: float
    n_face: int


def section(shape: str, x: FloatArray) -> FloatArray:
    """The section's depth as a fraction of D at x = offset / (w / 2), for |x| <= 1."""
    if shape == "rect":
        return np.ones_like(x)
    if shape == "v":
        return 1.0 - np.abs(x)
    return np.sqrt(np.clip(1.0 - x**2, 0.0, None))


def floor_share(shape: str, deep_quantile: float) -> float:
    """D's share that a section's floor beams read, unblurred and sampled evenly across:
    the median depth fraction of its part at least half as deep as its `deep_quantile`
    (how `profile.py` picks the floor beams): 1 for a rectangle, about 0.72 for a V."""
    fraction = section(shape, np.linspace(-1.0, 1.0, 2001))
    return float(np.median(fraction[fraction >= 0.5 * np.quantile(fraction, deep_quantile)]))


def surface_weight(shape: str, width: float, depth: float, x: FloatArray) -> FloatArray:
    """Power returned by the section's surface at x = offset / (w / 2) (|x| <= 1), over
    the face's: the cosine of its slope, for a Lambertian surface and a beam square to
    the face. A rectangle's floor is flat (its walls have no width across); a V's walls
    have one slope; a rounded section's steepens to vertical at its edges."""
    if shape == "rect":
        return np.ones_like(x)
    if shape == "v":
        return np.full_like(x, _v_wall_weight(width, depth))
    # d = D sqrt(1 - x^2): slope^2 = (2 D / w)^2 x^2 / (1 - x^2), and 1 / sqrt(1 + slope^2)
    # is this, finite up to the vertical edge.
    height = np.sqrt(np.clip(1.0 - x**2, 0.0, None))
    return height / np.hypot(height, 2.0 * depth / width * x)


def _v_wall_weight(width: float, depth: float) -> float:
    """A V's walls' power over the face's: the cosine of their slope 2 D / w."""
    return float(width / np.hypot(width, 2.0 * depth))


def model_depth(
    v: FloatArray,
    shape: str,
    width: float,
    depth: float,
    centre: float,
    sigma: float,
    mixing: float = np.inf,
) -> FloatArray:
    """(n,) modelled depth at offsets `v` across the break, metres.

    A beam's range is the power-weighted mean of what its footprint covers
    (a Gaussian), and a wall tilted from the beam returns less power than the
    face (`surface_weight`): the footprint's integral of weight x depth over
    its integral of weight. The blur `sigma` is the footprint's up to `mixing`;
    beyond it (sigma^2 = mixing^2 + smear^2) the beams' offsets are smeared,
    each beam keeping its own return (`_smeared`).
    """
    weighted, power = _means(v, shape, width, depth, centre, sigma, mixing)
    return weighted / power


def model_brightness(
    v: FloatArray,
    shape: str,
    width: float,
    depth: float,
    centre: float,
    sigma: float,
    mixing: float = np.inf,
) -> FloatArray:
    """(n,) modelled return power at offsets `v` across the break, over the face's."""
    return _means(v, shape, width, depth, centre, sigma, mixing)[1]


def _means(
    v: FloatArray,
    shape: str,
    width: float,
    depth: float,
    centre: float,
    sigma: float,
    mixing: float,
) -> tuple[FloatArray, FloatArray]:
    """The means of weight x depth and of weight that `model_depth` divides."""
    # A rectangle's floor returns as the face does: mixing and smearing blur it alike.
    if shape == "rect" or mixing >= sigma:
        return _footprint_means(v, shape, width, depth, centre, sigma)
    return _smeared(v, shape, width, depth, centre, mixing, np.sqrt(sigma**2 - mixing**2))


def _smeared(
    v: FloatArray,
    shape: str,
    width: float,
    depth: float,
    centre: float,
    mixing: float,
    smear: float,
) -> tuple[FloatArray, FloatArray]:
    """`_footprint_means` under a footprint `mixing` wide, each beam's depth and power
    then averaged over offsets spread by a Gaussian `smear` (on a grid)."""
    reach = width / 2 + 4.0 * (mixing + smear) + smear
    u, step = np.linspace(centre - reach, centre + reach, SMEAR_NODES, retstep=True)
    weighted, power = _footprint_means(u, shape, width, depth, centre, mixing)
    taps = np.arange(-min(int(np.ceil(4.0 * smear / step)), SMEAR_NODES // 2), 1)
    taps = np.r_[taps, -taps[-2::-1]]
    kernel = np.exp(-0.5 * (taps * step / smear) ** 2)
    kernel /= kernel.sum()
    # Outside the grid lies the face, depth 0 and power 1: the zeros convolve pads with.
    depth_u = np.convolve(weighted / power, kernel, mode="same")
    power_u = 1.0 + np.convolve(power - 1.0, kernel, mode="same")
    seen_depth = np.interp(v, u, depth_u, left=0.0, right=0.0)
    seen_power = np.interp(v, u, power_u, left=1.0, right=1.0)
    return seen_depth * seen_power, seen_power


def _footprint_means(
    v: FloatArray, shape: str, width: float, depth: float, centre: float, sigma: float
) -> tuple[FloatArray, FloatArray]:
    """The footprint's means of weight x depth and of weight at offsets `v`."""
    u = v - centre
    half = width / 2
    if shape == "rect":
        if sigma <= 0:
            return np.where(np.abs(u) <= half, depth, 0.0), np.ones_like(u)
        return depth * (ndtr((u + half) / sigma) - ndtr((u - half) / sigma)), np.ones_like(u)
    if shape == "v":
        # The V is three ramps, (R(u + h) - 2 R(u) + R(u - h)) / h with R(u) = max(u, 0),
        # and a ramp blurred by a Gaussian has a closed form: exact, and a third of
        # the quadrature's cost in the fit. Its walls' weight q is one constant, so the
        # footprint's weight is 1 less (1 - q) times its share inside the mouth.
        q = _v_wall_weight(width, depth)
        ramps = _blurred_ramp(u + half, sigma) - 2 * _blurred_ramp(u, sigma)
        blurred = depth / half * (ramps + _blurred_ramp(u - half, sigma))
        if sigma <= 0:
            inside = (np.abs(u) <= half).astype(np.float64)
        else:
            inside = ndtr((u + half) / sigma) - ndtr((u - half) / sigma)
        return q * blurred, 1.0 - (1.0 - q) * inside
    if sigma <= 0:
        x = np.clip(u / half, -1.0, 1.0)
        mouth = np.abs(u) <= half
        local = np.where(mouth, surface_weight(shape, width, depth, x), 1.0)
        return np.where(mouth, local * depth * section(shape, x), 0.0), local
    p = section(shape, _NODES)
    weight = surface_weight(shape, width, depth, _NODES)
    z = (u[:, None] - half * _NODES[None, :]) / sigma
    kernel = np.exp(-0.5 * z**2) * (half / (sigma * np.sqrt(2 * np.pi))) * _WEIGHTS[None, :]
    return depth * (kernel @ (weight * p)), 1.0 - kernel @ (1.0 - weight)


def seen_fraction(
    shape: str,
    width: float,
    depth: float,
    centre: float,
    sigma: float,
    mixing: float = np.inf,
) -> float:
    """The integral across the break of the modelled depth over the section's area.

    Blurring alone keeps the integral (1); the walls' weaker returns pull the
    beams that straddle them towards the face, so a V or a rounded section
    blurred by a footprint as wide as itself shows less than its area.
    """
    reach = width / 2 + 6.0 * sigma
    v = np.linspace(centre - reach, centre + reach, 1201)
    seen = np.trapezoid(model_depth(v, shape, width, depth, centre, sigma, mixing), v)
    return float(seen / (FILL[shape] * width * depth))


def _blurred_ramp(u: FloatArray, sigma: float) -> FloatArray:
    """max(u, 0) blurred by a Gaussian of standard deviation `sigma` (>= 0)."""
    if sigma <= 0:
        return np.maximum(u, 0.0)
    z = u / sigma
    return u * ndtr(z) + sigma * np.exp(-0.5 * z**2) / np.sqrt(2 * np.pi)


@dataclass(frozen=True)
class SectionFit:
    shape: str
    width_m: float
    depth_m: float
    centre_m: float
    sigma_m: float
    rms_m: float
    sigma_bound_m: float
    mixing_m: float = np.inf

    @property
    def fill(self) -> float:
        return FILL[self.shape]

    @property
    def seen(self) -> float:
        """`seen_fraction` of the fitted section."""
        return seen_fraction(*self.model_args)

    @property
    def model_args(self) -> tuple[str, float, float, float, float, float]:
        """(shape, width, depth, centre, sigma, mixing): `model_depth`'s parameters."""
        return (
            self.shape,
            self.width_m,
            self.depth_m,
            self.centre_m,
            self.sigma_m,
            self.mixing_m,
        )

    @property
    def at_bound(self) -> bool:
        """The blur ended at (or was pinned to) its upper bound: it says nothing of the beam."""
        return self.sigma_m >= PINNED * self.sigma_bound_m


def _fit(
    shape: str,
    v: FloatArray,
    d: FloatArray,
    width0: float,
    depth0: float,
    sigma0: float,
    pinned_sigma: float | None = None,
    max_sigma: float | None = None,
    mixing: float = np.inf,
    dimming: Dimming | None = None,
    start_fit: SectionFit | None = None,
) -> SectionFit:
    """Least-squares fit of one shape's (width, depth, centre, blur) to the depths;
    with `dimming`, to its integral too, weighed against the depths by their
    scatter about `start_fit` (the fit to the depths alone, where it starts)."""

    def depth_residual(p: FloatArray) -> FloatArray:
        return model_depth(v, shape, p[0], p[1], p[2], p[3], mixing) - d

    residual = depth_residual
    if dimming is not None and start_fit is not None:
        scale = max(start_fit.rms_m, 1e-9) / dimming.sigma_m

        def residual(p: FloatArray) -> FloatArray:
            trial = SectionFit(shape, p[0], p[1], p[2], p[3], 0.0, np.inf, mixing)
            modelled = model_dimming_m(trial, dimming.centre_m, dimming.half_m, dimming.tan)
            return np.append(depth_residual(p), scale * (modelled - dimming.seen_m))

    lo = [1e-5, 1e-5, -width0, 0.0]
    top = SIGMA_SLACK * sigma0 if max_sigma is None else min(SIGMA_SLACK * sigma0, max_sigma)
    hi = [10 * width0 + 0.01, 10 * depth0 + 0.01, width0, top + 1e-6]
    if pinned_sigma is not None:
        # least_squares needs lo < hi: a band far inside the blur's own uncertainty.
        lo[3], hi[3] = pinned_sigma * (1 - 1e-6), pinned_sigma * (1 + 1e-6) + 1e-12
    first = [width0, depth0, 0.0, sigma0]
    if start_fit is not None:
        first = [start_fit.width_m, start_fit.depth_m, start_fit.centre_m, start_fit.sigma_m]
    start = np.clip(first, lo, hi)
    sol = least_squares(residual, start, bounds=(lo, hi), x_scale="jac", max_nfev=MAX_EVALUATIONS)
    w, dd, c, s = sol.x
    rms = float(np.sqrt(np.mean(depth_residual(sol.x) ** 2)))
    return SectionFit(shape, float(w), float(dd), float(c), float(s), rms, float(hi[3]), mixing)


def fit_section(
    v: FloatArray,
    d: FloatArray,
    width0: float,
    depth0: float,
    sigma0: float,
    spacing_m: float,
    blur: ScanBlur | None = None,
    brightness: Brightness | None = None,
    tan_across: float = 0.0,
) -> SectionFit:
    """Fit every shape to offsets `v` and depths `d` (metres); keep the best.

    The shape is told apart by the depths only on a break wide enough to show
    it (`resolved`). A narrower one has its blur pinned to the scan's footprint
    (`blur.pin_ratio` times `sigma0`; default: the nominal `sigma0`) where that
    blur, not the point spacing, is what hides the section (else the blur stays
    free); it is taken as rectangular (blurred, a narrow V and a narrower
    rectangle look alike) unless the scan's blur was measured and `brightness`
    is given, which then picks the shape as below. On a resolved one the blur is
    free up to SIGMA_SLACK times the nominal, or up to the widest the scan's
    resolved sections showed (`blur.max_ratio`) where given. With `brightness`
    (the beams' intensity over the face's), the shape kept is the one with the
    least sum of its depth chi-square (against the best fit's residual variance)
    and its dimming chi-square (`_choose`), among those whose blur is not at its
    upper bound where any is not. Without it, the shapes that explain the depths
    alike (within SHAPE_CHI2: one degree of freedom at about 3 sigma) compete,
    those at the blur's bound drop out, and the rectangle wins a tie.
    """
    if not resolved(width0, sigma0, spacing_m, blur):
        pin_m = sigma0 if blur is None else min(blur.pin_ratio, SIGMA_SLACK) * sigma0
        # The grid spreads a section too, as a box of one spacing (standard deviation
        # spacing / sqrt(12)); where that spread is the wider, the blur is not what
        # hides the section, and the fit keeps its freedom.
        pin = pin_m if pin_m >= spacing_m / np.sqrt(12.0) else None
        # A free blur is the measured one's stand-in only: left free under a
        # nominal one, the fits slide along the area's ridge.
        if brightness is None or blur is None or (pin is None and not blur.measured):
            return _fit("rect", v, d, width0, depth0, sigma0, pinned_sigma=pin)
        mixing = blur.mixing_m(sigma0)
        # Blurred, a narrow V and a narrower rectangle give alike depths, but the
        # V's walls still dim the beams that see them; what they show is read
        # through the scan's measured blur only (a nominal one may be far off: an
        # ideal beam's is none).
        fits = {
            s: _fit(s, v, d, width0, depth0, sigma0, pinned_sigma=pin, mixing=mixing) for s in FILL
        }
        # The depths of a section this narrow tell its area, hardly its width and
        # depth apart (a narrower, deeper one reads alike); the dimming, an
        # integral of the walls' slope, tells them apart, so each shape is fitted
        # to both.
        dimming = _seen_dimming(v, brightness, fits, spacing_m, tan_across)
        fits = {
            s: _fit(
                s,
                v,
                d,
                width0,
                depth0,
                sigma0,
                pinned_sigma=pin,
                mixing=mixing,
                dimming=dimming,
                start_fit=f,
            )
            for s, f in fits.items()
        }
        return _choose(fits, v, brightness, spacing_m, tan_across, dimming)
    cap = None if blur is None else blur.max_ratio * sigma0
    mixing = np.inf if blur is None else blur.mixing_m(sigma0)
    fits = {s: _fit(s, v, d, width0, depth0, sigma0, max_sigma=cap, mixing=mixing) for s in FILL}
    return _choose(fits, v, brightness, spacing_m, tan_across)


def alike_fits(
    v: FloatArray,
    d: FloatArray,
    sizes: tuple[float, float, float],
    spacing_m: float,
    blur: ScanBlur | None = None,
    every: bool = False,
) -> list[SectionFit]:
    """Every shape fitted to the depths alone (`sizes`: the rough width, depth and the
    nominal footprint sigma), the blur pinned as `fit_section` pins it on a section too
    narrow to show its own; those that explain the depths alike (within SHAPE_CHI2 of
    the best): the sections the depths cannot tell apart. With `every`, all of them:
    on a section too narrow to show its shape (`resolved`), a misfit within the noise
    says nothing of it."""
    width0, depth0, sigma0 = sizes
    pin_m = sigma0 if blur is None else min(blur.pin_ratio, SIGMA_SLACK) * sigma0
    pin = pin_m if pin_m >= spacing_m / np.sqrt(12.0) else None
    fits = [_fit(s, v, d, width0, depth0, sigma0, pinned_sigma=pin) for s in FILL]
    if every:
        return fits
    best = min(f.rms_m for f in fits)
    variance = max(best, 1e-9) ** 2
    return [f for f in fits if len(v) * (f.rms_m**2 - best**2) / variance <= SHAPE_CHI2]


def _choose(
    fits: dict[str, SectionFit],
    v: FloatArray,
    brightness: Brightness | None,
    bin_m: float,
    tan_across: float,
    dimming: Dimming | None = None,
) -> SectionFit:
    """The shape `fit_section` keeps of `fits`, one per shape (see there); `dimming`
    the beams' dimming the fits were made to (default: read over these fits)."""
    best = min(fits.values(), key=lambda f: f.rms_m)
    variance = max(best.rms_m, 1e-9) ** 2
    chi2 = {s: len(v) * (f.rms_m**2 - best.rms_m**2) / variance for s, f in fits.items()}
    # A shape that matches the beams only with the widest blur allowed is
    # smoothing its wrong corners away (a rectangle or a rounded section
    # passing for a V): when another explains them without, it goes.
    if brightness is not None:
        # The shapes differ in what their walls return: a rectangle's floor as
        # much as the face, a V's or a rounded section's tilted walls less.
        # Compared as integrals across the break, which no blur changes (nor a
        # fitted blur that stands for something else, such as a bend).
        seen = dimming or _seen_dimming(v, brightness, fits, bin_m, tan_across)
        free = {s: f for s, f in fits.items() if not f.at_bound} or fits

        def score(f: SectionFit) -> float:
            modelled = model_dimming_m(f, seen.centre_m, seen.half_m, seen.tan)
            return chi2[f.shape] + ((modelled - seen.seen_m) / seen.sigma_m) ** 2

        return min(free.values(), key=score)
    alike = {s: f for s, f in fits.items() if chi2[s] <= SHAPE_CHI2}
    pool = {s: f for s, f in alike.items() if not f.at_bound} or alike
    if "rect" in pool:
        return pool["rect"]
    return min(pool.values(), key=lambda f: f.rms_m)


@dataclass(frozen=True)
class Dimming:
    """The beams' integral of 1 - brightness across a break, metres.

    Attributes:
        seen_m, sigma_m: the integral and its standard uncertainty.
        centre_m, half_m: the window it was taken over (offset and half-width).
        tan: tangent of the beams' incidence across the break (`model_dimming_m`).
    """

    seen_m: float
    sigma_m: float
    centre_m: float
    half_m: float
    tan: float


def _seen_dimming(
    v: FloatArray,
    brightness: Brightness,
    fits: dict[str, SectionFit],
    bin_m: float,
    tan_across: float,
) -> Dimming:
    """The beams' dimming over a window that holds every fit's section and its
    blur, as far as the beams reach."""
    centre = min(fits.values(), key=lambda f: f.rms_m).centre_m
    offset = v - centre
    widest = max(f.width_m / 2 + 3.0 * f.sigma_m for f in fits.values()) + bin_m
    half = min(widest, float(np.abs(offset).max()))
    inside = np.abs(offset) <= half
    which = np.floor((offset[inside] + half) / bin_m).astype(np.intp)
    count = np.bincount(which)
    total = np.bincount(which, weights=1.0 - brightness.relative[inside])
    seen = count > 0
    # Each bin's mean scatters as the face does over its beams; the level's own
    # error runs through the whole window.
    spread = bin_m**2 * np.sum(1.0 / count[seen]) + (2 * half) ** 2 / brightness.n_face
    sigma = brightness.face_sigma * np.sqrt(spread)
    integral = float((total[seen] / count[seen]).sum() * bin_m)
    return Dimming(integral, float(sigma), centre, half, tan_across)


def model_dimming_m(fit: SectionFit, centre: float, half: float, tan_across: float) -> float:
    """The integral of 1 - `model_brightness` of `fit` over [centre - half, centre +
    half], metres, with what a beam oblique by `tan_across` across the break changes:
    on a rectangle it hits the far wall over D tan of the mouth (at most all of
    it), which returns tan of the floor's power; on a V one wall turns towards it
    and one away, which returns 2 D tan^2 sin(slope) more in all."""
    v = np.linspace(centre - half, centre + half, 1201)
    power = model_brightness(v, *fit.model_args)
    dimming = float(np.trapezoid(1.0 - power, v))
    t = min(abs(tan_across), 1.0)
    if fit.shape == "rect":
        return dimming + min(fit.depth_m * t, fit.width_m) * (1.0 - t)
    if fit.shape == "v":
        # sin(slope) = sqrt(1 - cos^2), the cosine being the walls' weight.
        sine = np.sqrt(1.0 - _v_wall_weight(fit.width_m, fit.depth_m) ** 2)
        return dimming - 2.0 * fit.depth_m * t**2 * sine
    return dimming
