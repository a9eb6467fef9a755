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
Tilted walls return less power than the face, which pulls a straddling beam
towards the face: the integral shows that share less of the section
(`SectionFit.seen`), by which it is divided.

At oblique incidence a beam entering the mouth next to the far wall hits that
wall rather than the floor; for walls square to the face (rectangular and
rounded sections) that loses D x tan(incidence across the break) / 2 of
width, which is added back.

Depth is the fitted section's D: the floor returns, not the reconstructed
surface, which closes over the bottom (the paper's "lowest point" problem).

The break is found by segmentation (`segment.py`) and traced by its skeleton
(`centerline.py`): a rough path through its points. Each beam is placed along
the path (arc length) and across it (offset); the centreline is the path
displaced, station by station, to the middle of the break's deep beams, so it
follows a curved break, and branches are measured as breaks of their own.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.centerline import SMOOTH_SPACINGS, densify_uv
from crackwatch.daemon.measure.crosssection import collapse
from crackwatch.daemon.measure.footprint import Mouths
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.daemon.measure.section import (
    Brightness,
    ScanBlur,
    fit_section,
    floor_share,
    footprint_sigma_m,
    resolved,
)
from crackwatch.drivers.arrays import FloatArray, IntArray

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
MAX_FIT_BEAMS = 1500
# The face's intensity level is the median of at least this many beams clear of
# the break; it is taken as clipped when more than this share, and more than one
# beam, sit at the top value: clipping piles the face up there (the 0.8 m scene:
# all of it), while one beam is always at the maximum and intensities stored to
# four decimals (PTX) tie there now and then.
MIN_FACE_BEAMS = 20
SATURATED_SHARE = 0.05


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


def _local_scales(
    sorted_u: FloatArray,
    depth_m: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    integral: FloatArray,
    seen: npt.NDArray[np.bool_],
    deep_quantile: float,
) -> tuple[FloatArray, FloatArray]:
    """Per station, the break's local depth and width over their medians (ones where
    unknown): how `measure_path` collapses a break onto one section.

    The depth is the `deep_quantile` of the depths of the window's deep beams (at
    `sorted_u`); the width is the window's area (`integral` of depth across, which no
    blur changes) over that depth. Not the count of deep beams: that is a share of a
    V's width that shrinks as it gets shallower, and on a section narrower than the
    footprint it is the blur's spread.
    """
    depth_scale = np.ones(len(lo))
    deep = _window_quantile(sorted_u, depth_m, lo, hi, deep_quantile)
    known = np.isfinite(deep)
    if known.any():
        deep = np.interp(0.5 * (lo + hi), 0.5 * (lo + hi)[known], deep[known])
        depth_scale = np.clip(deep / np.median(deep), 0.5, 2.0)
    width = np.clip(integral / (hi - lo), 0.0, None) / depth_scale
    middle = float(np.median(width[seen]))
    if not middle > 0:
        return depth_scale, np.ones(len(lo))
    return depth_scale, np.clip(width / middle, 0.25, 4.0)


def _window_quantile(
    sorted_u: FloatArray, values: FloatArray, lo: FloatArray, hi: FloatArray, q: float
) -> FloatArray:
    """The q-quantile of `values` of points with sorted_u in [lo, hi), per station
    (NaN where none)."""
    i_lo = np.searchsorted(sorted_u, lo, side="left")
    i_hi = np.searchsorted(sorted_u, hi, side="left")
    size = i_hi - i_lo
    out = np.full(len(lo), np.nan)
    if not len(values) or size.max() == 0:
        return out
    index = i_lo[:, None] + np.arange(size.max())[None, :]
    inside = index < i_hi[:, None]
    table = np.where(inside, values[np.minimum(index, len(values) - 1)], np.nan)
    some = size > 0
    out[some] = np.nanquantile(table[some], q, axis=1)
    return out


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


def relative_brightness(beams: FloatArray, face: FloatArray) -> Brightness | None:
    """Intensities `beams` over the face's mean (`face`: the intensities of beams
    clear of the break), or None where they say nothing: too few face beams to set
    the level, a level clipped at the instrument's top (a saturated return hides
    how much less a wall returns), or a face of one value (a file without
    intensities, written as a constant: no scatter to weigh the beams by)."""
    if len(face) < MIN_FACE_BEAMS or np.ptp(face) == 0:
        return None
    top = max(float(beams.max()), float(face.max()))
    level = float(np.mean(face))
    at_top = np.count_nonzero(face >= top)
    if not level > 0 or at_top > max(1.0, SATURATED_SHARE * len(face)):
        return None
    return Brightness(beams / level, float(np.std(face / level)), len(face))


def _tan_incidence_across(
    mouth_xyz: FloatArray, scanner_position: FloatArray, plane: ReferencePlane, along_uv: FloatArray
) -> float:
    """Median tangent of the beams' incidence angle, in the plane across the break;
    `along_uv` (n, 2) the break's direction at each beam."""
    e1, e2 = plane.basis()
    across = -along_uv[:, 1:] * e1 + along_uv[:, :1] * e2
    rays = mouth_xyz - scanner_position
    return float(
        np.median(np.abs(np.einsum("ij,ij->i", rays, across)) / np.abs(rays @ plane.normal))
    )


def _stations_on(
    dense: FloatArray, arc: FloatArray, tangents: FloatArray, s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Points (k, 2) and unit normals (k, 2) of a densified path at arc lengths `s`,
    continued straight past its ends."""
    clipped = np.clip(s, arc[0], arc[-1])
    point = np.column_stack([np.interp(clipped, arc, dense[:, i]) for i in range(2)])
    tangent = np.column_stack([np.interp(clipped, arc, tangents[:, i]) for i in range(2)])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    point += (s - clipped)[:, None] * tangent
    return point, np.column_stack([-tangent[:, 1], tangent[:, 0]])


def measure_path(
    path_uv: FloatArray,
    region: IntArray,
    depth_m: FloatArray,
    mouths: Mouths,
    plane: ReferencePlane,
    detection_m: float,
    scanner_position: FloatArray,
    allowed: npt.NDArray[np.bool_],
    mixed: npt.NDArray[np.bool_],
    settings: ProfileSettings | None = None,
    blur: ScanBlur | None = None,
    intensity: FloatArray | None = None,
) -> MeasuredBreak | None:
    """Measure the break along the rough centreline `path_uv` (k, 2) on the plane, made
    of the points `region` (indices into the scan's points).

    `allowed` marks the beams that may be integrated across it (on the panel and
    nearer to this break than to any other); `mixed` the mixed pixels, which
    count in the integral but never for the depth. `blur` is the beam's blur as
    measured on the scan's resolved breaks (`section.fit_section`; default: the
    nominal footprint). `intensity` (n,), each beam's returned intensity, tells
    the sections apart that the depths alone do not (`section.fit_section`).
    Returns None when too few of its points lie deep enough to measure.
    """
    settings = settings or ProfileSettings()
    d = depth_m[region]
    members = region[d > detection_m]
    if len(members) < MIN_MEMBER_POINTS:
        return None
    deep_level = float(np.quantile(d, settings.deep_quantile))
    floor = region[d >= max(detection_m, 0.5 * deep_level)]
    if (~mixed[floor]).sum() >= MIN_MEMBER_POINTS:
        floor = floor[~mixed[floor]]
    d_floor = float(np.median(depth_m[floor]))
    spacing = mouths.spacing_m
    dense, arc, tangents = densify_uv(path_uv, spacing / 4)
    finder = cKDTree(dense)

    def project(uv_points: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        _, j = finder.query(uv_points)
        rel = uv_points - dense[j]
        t = tangents[j]
        return arc[j] + np.einsum("ij,ij->i", rel, t), rel[:, 1] * t[:, 0] - rel[:, 0] * t[:, 1], j

    area = mouths.area_m2[members]
    u, v, _ = project(mouths.uv[members])
    order = np.argsort(u)
    u, v, area = u[order], v[order], area[order]
    member_depth = depth_m[members][order]

    # The break runs half a spacing past its outermost beams; stations cover
    # it end to end, each window clipped to the break, so the ends get widths
    # from shorter (noisier) stretches rather than no centreline at all.
    start, end = u[0] - spacing / 2, u[-1] + spacing / 2
    extent = float(end - start)
    window = min(settings.window_spacings * spacing, extent)
    n_stations = max(2, int(np.ceil(extent / spacing)) + 1)
    stations = np.linspace(start, end, n_stations)
    lo = np.maximum(start, stations - window / 2)
    hi = np.minimum(end, stations + window / 2)
    lo, hi = np.minimum(lo, end - window / 2), np.maximum(hi, start + window / 2)
    sums = _window_sums(u, area[:, None], lo, hi)[:, 0]
    seen = sums > 0
    count_profile = sums / (hi - lo)
    count_width = float(np.median(count_profile[seen]))
    # The centre is averaged over as much of the break as the skeleton's path
    # (several spacings, and twice its width): over less, the ragged edges of
    # a wide break make it zigzag, and the centreline grows longer than the break.
    half = min(max(SMOOTH_SPACINGS * spacing, 2 * count_width), extent) / 2
    c_lo = np.clip(stations - half, start, end - 2 * half)
    centring = _window_sums(u, np.column_stack([area, area * v]), c_lo, c_lo + 2 * half)
    seen_c = centring[:, 0] > 0
    # A window over a gap between fragments has no member: the centreline
    # crosses it straight, between the offsets on either side.
    offset = np.interp(stations, stations[seen_c], centring[seen_c, 1] / centring[seen_c, 0])
    station_uv, station_normal = _stations_on(dense, arc, tangents, stations)
    line_uv = station_uv + offset[:, None] * station_normal
    length = float(np.linalg.norm(np.diff(line_uv, axis=0), axis=1).sum())

    # The beams across the break: every allowed one within the section's
    # reach (half its width, three footprint sigmas, a spacing) of the centreline.
    range_m = float(np.median(np.linalg.norm(mouths.xyz[members] - scanner_position, axis=1)))
    sigma0 = footprint_sigma_m(range_m)
    reach = count_width / 2 + 3 * sigma0 + spacing
    # The face's brightness is read in a ring clear of any section the fit may
    # take (a V's mouth is up to twice the count width, whose fill is 1).
    ring = (count_width + 3 * sigma0 + spacing, count_width + 3 * sigma0 + 5 * spacing)
    margin = max(2 * reach, ring[1]) + spacing
    lo_uv = dense.min(axis=0) - margin
    hi_uv = dense.max(axis=0) + margin
    near = np.flatnonzero(allowed & np.all((mouths.uv >= lo_uv) & (mouths.uv <= hi_uv), axis=1))
    along_near, across_near, foot = project(mouths.uv[near])
    offset_near = across_near - np.interp(along_near, stations, offset)
    inside = (along_near >= start) & (along_near <= end) & (np.abs(offset_near) <= reach)
    band = near[inside]
    along_band, offset_band, foot = along_near[inside], offset_near[inside], foot[inside]
    thin = slice(None, None, max(1, len(band) // MAX_FIT_BEAMS))
    fit_sample = band[thin]
    width0 = max(count_width, spacing / 4)
    section_resolved = resolved(width0, sigma0, spacing, blur)
    by_u = np.argsort(along_band)
    integral = _window_sums(
        along_band[by_u], (mouths.area_m2[band] * depth_m[band])[by_u, None], lo, hi
    )[:, 0]
    # One section for the whole break: each beam's offset and depth scaled by its
    # station's width and depth, so a break that narrows, widens or deepens still
    # collapses to one shape.
    depth_scale, width_scale = _local_scales(
        u, member_depth, lo, hi, integral, seen, settings.deep_quantile
    )
    scale = 1.0 / np.interp(along_band[thin], stations, width_scale)
    fit_depth_scale = np.interp(along_band[thin], stations, depth_scale)
    tan_across = _tan_incidence_across(mouths.xyz[band], scanner_position, plane, tangents[foot])
    brightness = None
    if intensity is not None:
        distance = np.abs(offset_near)
        face = near[
            (along_near >= start)
            & (along_near <= end)
            & (distance > ring[0])
            & (distance <= ring[1])
            & ~mixed[near]
        ]
        brightness = relative_brightness(intensity[fit_sample], intensity[face])
    fit = fit_section(
        offset_band[thin] * scale,
        depth_m[fit_sample] / fit_depth_scale,
        width0,
        d_floor,
        sigma0,
        spacing,
        blur,
        brightness,
        tan_across,
    )
    measured_blur = fit.sigma_m / sigma0 if section_resolved and not fit.at_bound else None

    # A rectangular floor is read from the beams that see it alone: two
    # footprint sigmas inside both edges, clear of the far wall's shadow. On a
    # break too narrow for that (or not rectangular) the fitted D is the depth.
    depth = fit.depth_m
    if fit.shape == "rect":
        clear = fit.width_m / 2 - 2 * fit.sigma_m - fit.depth_m * tan_across
        inner = band[(np.abs(offset_band - fit.centre_m) < clear) & ~mixed[band]]
        if len(inner) >= MIN_MEMBER_POINTS:
            depth = float(np.median(depth_m[inner]))
    share = floor_share(fit.shape, settings.deep_quantile)
    if not 0.5 * d_floor <= depth * share <= 2.0 * d_floor:
        # The section did not fit (a junction of two breaks, a bend, too few
        # beams): its D is not the break's; the floor beams' is. A V's floor
        # beams read less of its D than a rectangle's (`floor_share`).
        fit = dataclasses.replace(fit, shape="rect")
        depth = d_floor
    wall_loss = 0.0 if fit.shape == "v" else depth * tan_across / 2
    # Surface noise integrates to either sign; a width is never negative, and a
    # region whose median width is not positive was noise, not a break.
    local_depth = depth * depth_scale
    profile = np.maximum(
        (integral / (hi - lo) / fit.seen + wall_loss * local_depth) / (local_depth * fit.fill),
        0.0,
    )
    if not np.median(profile) > 0:
        return None

    centerline = plane.point_at(line_uv)

    # Two sources of uncertainty: the spread of the profile over independent
    # windows, and how finely the beams sample the break's two edges.
    n_independent = max(1.0, length / window)
    spread = float(np.std(profile)) / np.sqrt(n_independent)
    half = float(np.median(profile)) / 2
    phase = _edge_resolution_m(offset_band, (-half, half), spacing, fit.sigma_m)
    return MeasuredBreak(
        centerline_m=centerline,
        width_profile_m=profile,
        width_sigma_m=float(np.hypot(spread, phase)),
        length_m=length,
        depth_m=depth,
        n_points=len(region),
        shape=fit.shape,
        section_resolved=section_resolved,
        blur_ratio=measured_blur,
        # Every beam of the band, unscaled: the local width and depth that the fit's
        # sample is scaled by are re-measured (with fresh noise) in each scan, the
        # offsets and depths are not (change.py compares two scans' sections).
        cross_section=collapse(offset_band, depth_m[band], sigma0, reach, along_band),
    )
