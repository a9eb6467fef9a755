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

from crackwatch.daemon.measure.breaks import BreakSection, MeasuredBreak
from crackwatch.daemon.measure.centerline import SMOOTH_SPACINGS, densify_uv
from crackwatch.daemon.measure.crosssection import collapse
from crackwatch.daemon.measure.family import FamilyStart
from crackwatch.daemon.measure.footprint import Mouths
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.daemon.measure.section import (
    Brightness,
    ScanBlur,
    SectionFit,
    alike_fits,
    fit_section,
    floor_share,
    footprint_sigma_m,
    resolved,
)
from crackwatch.daemon.measure.width import (
    fallback_section,
    family_applies,
    family_width,
    scaled_profile,
)
from crackwatch.daemon.measure.windows import local_scales, window_sums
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
    e1, e2, normal = plane.frames(mouth_xyz)
    across = -along_uv[:, 1:] * e1 + along_uv[:, :1] * e2
    rays = mouth_xyz - scanner_position
    return float(
        np.median(
            np.abs(np.einsum("ij,ij->i", rays, across))
            / np.abs(np.einsum("ij,ij->i", rays, normal))
        )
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


@dataclass(frozen=True, eq=False)
class BreakBeams:
    """The scan's beams a break is measured from (per-point arrays in `scan.points`
    order).

    Attributes:
        depth_m: (n,) depth below the reference plane.
        mouths: where each beam crosses the plane, and the area it stands for.
        plane: the reference plane.
        detection_m: depth below which a point is surface noise.
        scanner_position: (3,) the beams' origin.
        allowed: (n,) the beams that may be integrated across this break (on the panel
            and nearer to it than to any other).
        mixed: (n,) the mixed pixels: in the integral, never for the depth.
        intensity: (n,) each beam's returned intensity, or None: it only helps the
            three-shape fallback tell its sections apart.
        traced: (n,) beams of a break below `detection_m` that a filter over many
            beams found (`linefilter`), or None: they extend its stations only.
    """

    depth_m: FloatArray
    mouths: Mouths
    plane: ReferencePlane
    detection_m: float
    scanner_position: FloatArray
    allowed: npt.NDArray[np.bool_]
    mixed: npt.NDArray[np.bool_]
    intensity: FloatArray | None = None
    traced: npt.NDArray[np.bool_] | None = None


@dataclass(frozen=True, eq=False)
class _Path:
    """A rough centreline densified, and how beams are placed along and across it."""

    dense: FloatArray
    arc: FloatArray
    tangents: FloatArray
    finder: cKDTree

    @classmethod
    def of(cls, path_uv: FloatArray, spacing_m: float) -> _Path:
        dense, arc, tangents = densify_uv(path_uv, spacing_m / 4)
        return cls(dense, arc, tangents, cKDTree(dense))

    def project(self, uv_points: FloatArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """Arc length along, offset across, and the nearest dense sample of each point."""
        _, j = self.finder.query(uv_points)
        rel = uv_points - self.dense[j]
        t = self.tangents[j]
        along = self.arc[j] + np.einsum("ij,ij->i", rel, t)
        return along, rel[:, 1] * t[:, 0] - rel[:, 0] * t[:, 1], j


@dataclass(frozen=True, eq=False)
class _Stations:
    """Stations along a break, one spacing apart, and their windows."""

    at: FloatArray
    lo: FloatArray
    hi: FloatArray
    start: float
    end: float
    window: float
    offset: FloatArray
    line_uv: FloatArray
    length: float
    count_width: float
    seen: npt.NDArray[np.bool_]


def _stations(
    path: _Path,
    members: tuple[FloatArray, FloatArray, FloatArray],
    spacing: float,
    window: float,
    extent: tuple[float, float],
) -> _Stations:
    """The stations from `extent[0]` to `extent[1]` along the path over the `members`
    (their places along, sorted, and across, and their areas), windows `window`
    spacings long, the centreline displaced to the middle of the break."""
    u, v, area = members
    window_sp = window
    # The break runs half a spacing past its outermost beams; stations cover
    # it end to end, each window clipped to the break, so the ends get widths
    # from shorter (noisier) stretches rather than no centreline at all.
    start, end = extent[0] - spacing / 2, extent[1] + spacing / 2
    extent = float(end - start)
    window = min(window_sp * spacing, extent)
    stations = np.linspace(start, end, max(2, int(np.ceil(extent / spacing)) + 1))
    lo = np.maximum(start, stations - window / 2)
    hi = np.minimum(end, stations + window / 2)
    lo, hi = np.minimum(lo, end - window / 2), np.maximum(hi, start + window / 2)
    sums = window_sums(u, area[:, None], lo, hi)[:, 0]
    seen = sums > 0
    count_width = float(np.median((sums / (hi - lo))[seen]))
    # The centre is averaged over as much of the break as the skeleton's path
    # (several spacings, and twice its width): over less, the ragged edges of
    # a wide break make it zigzag, and the centreline grows longer than the break.
    half = min(max(SMOOTH_SPACINGS * spacing, 2 * count_width), extent) / 2
    c_lo = np.clip(stations - half, start, end - 2 * half)
    centring = window_sums(u, np.column_stack([area, area * v]), c_lo, c_lo + 2 * half)
    seen_c = centring[:, 0] > 0
    # A window over a gap between fragments has no member: the centreline
    # crosses it straight, between the offsets on either side.
    offset = np.interp(stations, stations[seen_c], centring[seen_c, 1] / centring[seen_c, 0])
    station_uv, station_normal = _stations_on(path.dense, path.arc, path.tangents, stations)
    line_uv = station_uv + offset[:, None] * station_normal
    length = float(np.linalg.norm(np.diff(line_uv, axis=0), axis=1).sum())
    return _Stations(
        stations, lo, hi, float(start), float(end), window, offset, line_uv, length,
        count_width, seen,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Band:
    """The beams across the break (indices, place along, offset from the centreline),
    and the face's beams in a ring beyond it."""

    index: IntArray
    along: FloatArray
    offset: FloatArray
    foot: IntArray
    face: IntArray
    reach: float
    sigma0: float


def _band(path: _Path, st: _Stations, beams: BreakBeams, sigma0: float) -> _Band:
    """Every allowed beam within the section's reach (half its width, three footprint
    sigmas, a spacing) of the centreline; the face's ring beyond it."""
    spacing = beams.mouths.spacing_m
    reach = st.count_width / 2 + 3 * sigma0 + spacing
    # The face's brightness is read in a ring clear of any section the fit may
    # take (a V's mouth is up to twice the count width, whose fill is 1).
    ring = (st.count_width + 3 * sigma0 + spacing, st.count_width + 3 * sigma0 + 5 * spacing)
    margin = max(2 * reach, ring[1]) + spacing
    uv = beams.mouths.uv
    lo_uv = path.dense.min(axis=0) - margin
    hi_uv = path.dense.max(axis=0) + margin
    near = np.flatnonzero(beams.allowed & np.all((uv >= lo_uv) & (uv <= hi_uv), axis=1))
    along, across, foot = path.project(uv[near])
    offset = across - np.interp(along, st.at, st.offset)
    within = (along >= st.start) & (along <= st.end)
    inside = within & (np.abs(offset) <= reach)
    distance = np.abs(offset)
    face = near[within & (distance > ring[0]) & (distance <= ring[1]) & ~beams.mixed[near]]
    return _Band(near[inside], along[inside], offset[inside], foot[inside], face, reach, sigma0)


def measure_path(
    path_uv: FloatArray,
    region: IntArray,
    beams: BreakBeams,
    settings: ProfileSettings | None = None,
    blur: ScanBlur | None = None,
) -> MeasuredBreak | None:
    """Measure the break along the rough centreline `path_uv` (k, 2) on the plane, made
    of the points `region` (indices into the scan's points), from `beams`.

    `blur` is the beam's blur as measured on the scan's resolved breaks (default:
    the nominal footprint); only the three-shape fallback uses it. Returns None when
    too few of its points lie deep enough to measure.
    """
    settings = settings or ProfileSettings()
    d = beams.depth_m[region]
    members = region[d > beams.detection_m]
    if len(members) < MIN_MEMBER_POINTS:
        return None
    deep_level = float(np.quantile(d, settings.deep_quantile))
    floor = region[d >= max(beams.detection_m, 0.5 * deep_level)]
    if (~beams.mixed[floor]).sum() >= MIN_MEMBER_POINTS:
        floor = floor[~beams.mixed[floor]]
    d_floor = float(np.median(beams.depth_m[floor]))
    spacing = beams.mouths.spacing_m
    path = _Path.of(path_uv, spacing)
    u, v, _ = path.project(beams.mouths.uv[members])
    order = np.argsort(u)
    placed = (u[order], v[order], beams.mouths.area_m2[members][order])
    # Beams a filter over many found extend the stations where no beam passes alone.
    found = (
        members if beams.traced is None else region[(d > beams.detection_m) | beams.traced[region]]
    )
    reached = path.project(beams.mouths.uv[found])[0]
    extent = (min(u[order[0]], float(reached.min())), max(u[order[-1]], float(reached.max())))
    st = _stations(path, placed, spacing, settings.window_spacings, extent)
    member_depth = beams.depth_m[members][order]
    to_scanner = beams.mouths.xyz[members] - beams.scanner_position
    range_m = float(np.median(np.linalg.norm(to_scanner, axis=1)))
    sigma0 = footprint_sigma_m(range_m)
    band = _band(path, st, beams, sigma0)
    by_u = np.argsort(band.along)
    volume = beams.mouths.area_m2[band.index] * beams.depth_m[band.index]
    integral = window_sums(band.along[by_u], volume[by_u, None], st.lo, st.hi)[:, 0]
    # One section for the whole break: each beam's offset and depth scaled by its
    # station's width and depth, so a break that narrows, widens or deepens still
    # collapses to one shape.
    depth_scale, width_scale = local_scales(
        (u[order], member_depth), st.lo, st.hi, (integral, st.seen), settings.deep_quantile
    )
    tan_across = _tan_incidence_across(
        beams.mouths.xyz[band.index], beams.scanner_position, beams.plane, path.tangents[band.foot]
    )
    scales = (width_scale, depth_scale)
    # The footprint is elongated across the break by the incidence there.
    sigma_across = sigma0 * float(np.hypot(1.0, tan_across))
    width0 = max(st.count_width, spacing / 4)
    if family_applies(width0, sigma_across, spacing):
        read = _family_read(beams, band, st, scales, (width0, d_floor, sigma_across, sigma0))
    else:
        known = _Integral(
            integral, width_scale, depth_scale, tan_across, d_floor, settings.deep_quantile
        )
        read = _three_shape_read(beams, band, st, known, blur)
    if read is None:
        return None
    return _measured(beams, band, st, read, len(region))


@dataclass(frozen=True, eq=False)
class _Read:
    """What a width method read: the profile, depth, label, section, the fit's own
    standard uncertainty of the width, the blur measured, the edges' blur."""

    profile: FloatArray
    depth_m: float
    label: str
    section: BreakSection
    fit_sigma_m: float
    blur_ratio: float | None
    edge_blur_m: float
    section_resolved: bool


def _family_read(
    beams: BreakBeams,
    band: _Band,
    st: _Stations,
    scales: tuple[FloatArray, FloatArray],
    sizes: tuple[float, float, float, float],
) -> _Read:
    """The family's width (`width.family_width`) of the break's collapsed beams."""
    width_scale, depth_scale = scales
    width0, d_floor, sigma_across, sigma0 = sizes
    v = band.offset / np.interp(band.along, st.at, width_scale)
    dd = beams.depth_m[band.index] / np.interp(band.along, st.at, depth_scale)
    collapsed = collapse(v, dd, sigma0, band.reach)
    start = FamilyStart(width0, d_floor, 0.0, sigma_across, beams.plane.noise_sigma_m)
    got = family_width(collapsed, start, sigma0)
    return _Read(
        profile=scaled_profile(got.width_m, width_scale),
        depth_m=got.depth_m,
        label=got.label,
        section=got.section,
        fit_sigma_m=got.fit.width_sigma_m,
        blur_ratio=got.blur_ratio,
        edge_blur_m=got.fit.sigma_m,
        section_resolved=True,
    )


@dataclass(frozen=True, eq=False)
class _Integral:
    """What the fallback turns into a width: the depth integral per station, the local
    width and depth factors, the incidence across, the floor beams' depth."""

    integral: FloatArray
    width_scale: FloatArray
    depth_scale: FloatArray
    tan_across: float
    d_floor: float
    deep_quantile: float


def _three_shape_read(
    beams: BreakBeams, band: _Band, st: _Stations, known: _Integral, blur: ScanBlur | None
) -> _Read | None:
    """The fallback's width: the integral of depth across over the depth and fill of a
    section fitted to the depths alone (`section.fit_section`, which takes a section too
    narrow to show its shape as rectangular); its uncertainty includes the spread of
    the widths of every section that explains the depths alike (`section.alike_fits`).
    The intensities are not used: their transfer is the instrument's and unknown."""
    spacing = beams.mouths.spacing_m
    sigma0 = footprint_sigma_m(_range_m(beams, band))
    thin = slice(None, None, max(1, len(band.index) // MAX_FIT_BEAMS))
    sample = band.index[thin]
    v = band.offset[thin] / np.interp(band.along[thin], st.at, known.width_scale)
    d = beams.depth_m[sample] / np.interp(band.along[thin], st.at, known.depth_scale)
    width0 = max(st.count_width, spacing / 4)
    fit = fit_section(v, d, width0, known.d_floor, sigma0, spacing, blur, None, known.tan_across)
    read = _integral_width(beams, band, st, known, fit)
    if read is None:
        return None
    profile, depth, fit = read
    widths = [float(np.median(profile))]
    section_resolved = resolved(width0, sigma0, spacing, blur)
    # A section too narrow to show its shape lies anywhere between a rectangle and a V
    # of its depth integral: every shape's width counts, however alike they fit.
    sizes = (width0, known.d_floor, sigma0)
    for other in alike_fits(v, d, sizes, spacing, blur, every=not section_resolved):
        alt = _integral_width(beams, band, st, known, other)
        if alt is not None:
            widths.append(float(np.median(alt[0])))
    return _Read(
        profile=profile,
        depth_m=depth,
        label=fit.shape,
        section=fallback_section(fit.shape, fit.fill, depth, fit.sigma_m),
        # The chosen width may lie at either end of the alike widths: their whole
        # range is within two of these sigmas of it.
        fit_sigma_m=0.5 * float(np.ptp(widths)),
        blur_ratio=fit.sigma_m / sigma0 if section_resolved and not fit.at_bound else None,
        edge_blur_m=fit.sigma_m,
        section_resolved=section_resolved,
    )


def _range_m(beams: BreakBeams, band: _Band) -> float:
    """The median range of the band's beams' mouths."""
    to_scanner = beams.mouths.xyz[band.index] - beams.scanner_position
    return float(np.median(np.linalg.norm(to_scanner, axis=1)))


def _integral_width(
    beams: BreakBeams, band: _Band, st: _Stations, known: _Integral, fit: SectionFit
) -> tuple[FloatArray, float, SectionFit] | None:
    """The width profile, depth and section of the integral method under `fit`; None
    where the median width is not positive (noise, not a break)."""
    # A rectangular floor is read from the beams that see it alone: two
    # footprint sigmas inside both edges, clear of the far wall's shadow. On a
    # break too narrow for that (or not rectangular) the fitted D is the depth.
    depth = fit.depth_m
    tan_across = known.tan_across
    if fit.shape == "rect":
        clear = fit.width_m / 2 - 2 * fit.sigma_m - fit.depth_m * tan_across
        inner = band.index[(np.abs(band.offset - fit.centre_m) < clear) & ~beams.mixed[band.index]]
        if len(inner) >= MIN_MEMBER_POINTS:
            depth = float(np.median(beams.depth_m[inner]))
    share = floor_share(fit.shape, known.deep_quantile)
    if not 0.5 * known.d_floor <= depth * share <= 2.0 * known.d_floor:
        # The section did not fit (a junction of two breaks, a bend, too few
        # beams): its D is not the break's; the floor beams' is. A V's floor
        # beams read less of its D than a rectangle's (`floor_share`).
        fit = dataclasses.replace(fit, shape="rect")
        depth = known.d_floor
    wall_loss = 0.0 if fit.shape == "v" else depth * tan_across / 2
    # Surface noise integrates to either sign; a width is never negative, and a
    # region whose median width is not positive was noise, not a break.
    local_depth = depth * known.depth_scale
    profile = np.maximum(
        (known.integral / (st.hi - st.lo) / fit.seen + wall_loss * local_depth)
        / (local_depth * fit.fill),
        0.0,
    )
    if not np.median(profile) > 0:
        return None
    return profile, depth, fit


def _measured(
    beams: BreakBeams, band: _Band, st: _Stations, read: _Read, n_points: int
) -> MeasuredBreak | None:
    """The break's measurement from what its width method read."""
    profile = read.profile
    if not np.median(profile) > 0:
        return None
    spacing = beams.mouths.spacing_m
    # The uncertainty: the fit's own (every section the beams cannot tell from the
    # best, for the family), the spread of the profile over independent windows,
    # and how finely the beams sample the break's two edges.
    n_independent = max(1.0, st.length / st.window)
    spread = float(np.std(profile)) / np.sqrt(n_independent)
    half = float(np.median(profile)) / 2
    phase = _edge_resolution_m(band.offset, (-half, half), spacing, read.edge_blur_m)
    return MeasuredBreak(
        centerline_m=beams.plane.point_at(st.line_uv),
        width_profile_m=profile,
        width_sigma_m=float(np.sqrt(read.fit_sigma_m**2 + spread**2 + phase**2)),
        length_m=st.length,
        depth_m=read.depth_m,
        n_points=n_points,
        shape=read.label,
        section_resolved=read.section_resolved,
        blur_ratio=read.blur_ratio,
        # Every beam of the band, unscaled: the local width and depth that the fit's
        # sample is scaled by are re-measured (with fresh noise) in each scan, the
        # offsets and depths are not (change.py compares two scans' sections).
        cross_section=collapse(
            band.offset, beams.depth_m[band.index], band.sigma0, band.reach, band.along
        ),
        section=read.section,
    )
