"""One break's centreline, width profile, length and depth, from the beams across it.

Widths are integrals. Each beam stands for a known area of the reference plane
(`footprint.py`) and returns a depth below it; across a break the integral of
depth over the plane, divided by the section's depth D and fill factor (its
area over width x depth: 1 for rectangular, 1/2 for V, pi/4 for rounded, from
`section.py`), is the mouth width times the stretch's length. Blurring by the
beam's footprint preserves that integral, so a beam straddling an edge (a
mixed pixel, returning a depth between face and floor) counts for exactly the
part of it that fell inside; no edge is located between two beams, and where
the grid crosses the break at an angle the beams cycle through every phase.

At oblique incidence a beam entering the mouth next to the far wall hits that
wall rather than the floor; for walls square to the face (rectangular and
rounded sections) that loses D x tan(incidence across the break) / 2 of
width, which is added back.

Depth is the fitted section's D: the floor returns, not the reconstructed
surface, which closes over the bottom (the paper's "lowest point" problem).

The break is found by segmentation (`segment.py`): its points deeper than the
noise. The centreline is straight along their principal axis, displaced across
it station by station, so it follows a gently curved break; a strongly curved
or branched break needs a skeleton (not done here).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.footprint import Mouths
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.daemon.measure.section import fit_section, footprint_sigma_m

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

# Stations are one point spacing apart and each averages over this many
# spacings of centreline: fewer beams per window make the width a count of one
# or two beams, more blur a width that changes along the break.
WINDOW_SPACINGS = 4.0
# The "deep level" of a break is this quantile of its points' depths: robust to
# noise spikes, and on the floor for any break at least a few beams wide.
DEEP_QUANTILE = 0.9
MIN_MEMBER_POINTS = 3
# The section fit uses at most this many beams (evenly thinned): enough for
# four parameters, and it bounds the fit's cost on fine scans.
MAX_FIT_BEAMS = 3000


@dataclass(frozen=True)
class ProfileSettings:
    window_spacings: float = WINDOW_SPACINGS
    deep_quantile: float = DEEP_QUANTILE


def _window_sums(
    sorted_u: FloatArray, values: FloatArray, lo: FloatArray, hi: FloatArray
) -> FloatArray:
    """Sums of `values` (k, m) of points with sorted_u in [lo, hi), per station."""
    cumulative = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    i_lo = np.searchsorted(sorted_u, lo, side="left")
    i_hi = np.searchsorted(sorted_u, hi, side="left")
    return cumulative[i_hi] - cumulative[i_lo]


def _edge_resolution_m(
    v_near: FloatArray, edges_v: tuple[float, float], spacing: float, blur_m: float
) -> float:
    """Standard uncertainty of the width from where the beams sample each edge, metres.

    Across the break, the beams near an edge sit at a set of offsets. A sharp
    edge is known to within the largest gap g between them (uniform error,
    g / sqrt(12)): a grid crossing the break at an irrational angle fills the
    offsets densely, at a small-integer slope they repeat and leave gaps. A
    footprint blurred by sigma turns the edge into a ramp whose integral is
    sampled far better: the sampling error's leading term falls by
    exp(-2 pi^2 sigma^2 / g^2) (the comb's first harmonic through a Gaussian).
    """
    variances = []
    for edge in edges_v:
        near = np.sort(v_near[np.abs(v_near - edge) <= spacing])
        gaps = np.diff(near)
        largest = float(gaps.max()) if len(gaps) else 2.0 * spacing
        attenuation = np.exp(-2.0 * np.pi**2 * (blur_m / max(largest, 1e-9)) ** 2)
        variances.append((largest * attenuation) ** 2 / 12.0)
    return float(np.sqrt(sum(variances)))


def _tan_incidence_across(
    mouth_xyz: FloatArray, scanner_position: FloatArray, plane: ReferencePlane, axis_uv: FloatArray
) -> float:
    """Median tangent of the beams' incidence angle, in the plane across the break."""
    e1, e2 = plane.basis()
    across = -axis_uv[1] * e1 + axis_uv[0] * e2
    rays = mouth_xyz - scanner_position
    return float(np.median(np.abs(rays @ across) / np.abs(rays @ plane.normal)))


def measure_region(
    region: IntArray,
    depth_m: FloatArray,
    mouths: Mouths,
    plane: ReferencePlane,
    detection_m: float,
    scanner_position: FloatArray,
    on_panel: npt.NDArray[np.bool_],
    settings: ProfileSettings | None = None,
) -> MeasuredBreak | None:
    """Measure the break made of the points `region` (indices into the scan's points).

    `on_panel` marks the beams that may be integrated across it. Returns None
    when too few of its points lie deep enough to measure.
    """
    settings = settings or ProfileSettings()
    d = depth_m[region]
    members = region[d > detection_m]
    if len(members) < MIN_MEMBER_POINTS:
        return None
    deep_level = float(np.quantile(d, settings.deep_quantile))
    floor = region[d >= max(detection_m, 0.5 * deep_level)]
    d_floor = float(np.median(depth_m[floor]))
    spacing = mouths.spacing_m
    uv = mouths.uv[members]
    area = mouths.area_m2[members]
    centre = np.average(uv, axis=0, weights=area)
    cov = np.cov((uv - centre).T, aweights=area)
    axis = np.linalg.eigh(cov)[1][:, -1]
    across = np.array([-axis[1], axis[0]])
    u = (uv - centre) @ axis
    v = (uv - centre) @ across
    order = np.argsort(u)
    u, v, area = u[order], v[order], area[order]

    # The break runs half a spacing past its outermost beams; stations cover
    # it end to end, each window clipped to the break, so the ends get widths
    # from shorter (noisier) stretches rather than no centreline at all.
    start, end = u[0] - spacing / 2, u[-1] + spacing / 2
    length = float(end - start)
    window = min(settings.window_spacings * spacing, length)
    n_stations = max(2, int(np.ceil(length / spacing)) + 1)
    stations = np.linspace(start, end, n_stations)
    lo = np.maximum(start, stations - window / 2)
    hi = np.minimum(end, stations + window / 2)
    lo, hi = np.minimum(lo, end - window / 2), np.maximum(hi, start + window / 2)
    sums = _window_sums(u, np.column_stack([area, area * v]), lo, hi)
    offset = np.divide(sums[:, 1], sums[:, 0], out=np.zeros(len(stations)), where=sums[:, 0] > 0)
    count_profile = sums[:, 0] / (hi - lo)
    count_width = float(np.median(count_profile))

    # The beams across the break: everything on the panel within the section's
    # reach (half its width, three footprint sigmas, a spacing) of the centreline.
    range_m = float(np.median(np.linalg.norm(mouths.xyz[members] - scanner_position, axis=1)))
    sigma0 = footprint_sigma_m(range_m)
    rel = mouths.uv - centre
    along_all, across_all = rel @ axis, rel @ across
    offset_all = across_all - np.interp(along_all, stations, offset)
    reach = count_width / 2 + 3 * sigma0 + spacing
    band = np.flatnonzero(
        on_panel & (along_all >= start) & (along_all <= end) & (np.abs(offset_all) <= reach)
    )
    fit_sample = band[:: max(1, len(band) // MAX_FIT_BEAMS)]
    # One section for the whole break: each station's offsets scaled to the
    # median width, so a break that narrows and widens still collapses to one
    # shape (the local width from the deep beams' area is good enough to scale).
    local = np.interp(along_all[fit_sample], stations, count_profile)
    scale = count_width / np.clip(local, count_width / 4, None)
    fit = fit_section(
        offset_all[fit_sample] * scale,
        depth_m[fit_sample],
        max(count_width, spacing / 4),
        d_floor,
        sigma0,
        spacing,
    )

    band = band[np.argsort(along_all[band])]
    integral = _window_sums(
        along_all[band], (mouths.area_m2[band] * depth_m[band])[:, None], lo, hi
    )[:, 0]
    # A rectangular floor is read from the beams that see it alone: two
    # footprint sigmas inside both edges, clear of the far wall's shadow. On a
    # break too narrow for that (or not rectangular) the fitted D is the depth.
    tan_across = _tan_incidence_across(mouths.xyz[members], scanner_position, plane, axis)
    depth = fit.depth_m
    if fit.shape == "rect":
        clear = fit.width_m / 2 - 2 * fit.sigma_m - fit.depth_m * tan_across
        inner = band[np.abs(offset_all[band] - fit.centre_m) < clear]
        if len(inner) >= MIN_MEMBER_POINTS:
            depth = float(np.median(depth_m[inner]))
    if not 0.5 * d_floor <= depth <= 2.0 * d_floor:
        # The section did not fit (a junction of two breaks, a bend, too few
        # beams): its D is not the break's; the floor beams' is.
        fit = dataclasses.replace(fit, shape="rect")
        depth = d_floor
    wall_loss = 0.0 if fit.shape == "v" else depth * tan_across / 2
    # Surface noise integrates to either sign; a width is never negative, and a
    # region whose median width is not positive was noise, not a break.
    profile = np.maximum((integral / (hi - lo) + wall_loss * depth) / (depth * fit.fill), 0.0)
    if not np.median(profile) > 0:
        return None

    e1, e2 = plane.basis()
    line_uv = centre + stations[:, None] * axis + offset[:, None] * across
    centerline = plane.origin + line_uv[:, :1] * e1 + line_uv[:, 1:] * e2

    # Two sources of uncertainty: the spread of the profile over independent
    # windows, and how finely the beams sample the break's two edges.
    n_independent = max(1.0, length / window)
    spread = float(np.std(profile)) / np.sqrt(n_independent)
    half = float(np.median(profile)) / 2
    phase = _edge_resolution_m(offset_all[band], (-half, half), spacing, fit.sigma_m)
    return MeasuredBreak(
        centerline_m=centerline,
        width_profile_m=profile,
        width_sigma_m=float(np.hypot(spread, phase)),
        length_m=length,
        depth_m=depth,
        n_points=len(region),
        shape=fit.shape,
    )
