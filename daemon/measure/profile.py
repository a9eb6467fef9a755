"""One break's centreline, width profile, length and depth, from its points.

Widths are areas: the beams of a break stand for known areas of the reference
plane (`footprint.py`), so the break's width over a stretch of its centreline is
the area of its beams in that stretch divided by the stretch's length. This
needs no edge to be located between two beams, and it is unbiased when the
grid crosses the break at an angle, because the beams' positions across the
break then cycle through every phase.

A beam belongs to the break's width when it returns from deeper than the
surface noise explains: it entered the break's mouth, whether it then hit the
floor or, at oblique incidence, a wall (counting only floor hits would lose a
strip of width depth x tan(incidence) at the far wall). Beams that enter the
mouth next to the far wall and hit it shallower than the detection threshold
are lost all the same; for walls square to the face that strip is
threshold x tan(incidence across the break), which is added back. A beam that straddles
an edge (a mixed pixel, not simulated yet) counts whole here; weighting such
beams by the fraction inside is the next step.

Depth is the median depth of the beams deeper than half the break's deep
level: the returns from the floor, not the reconstructed surface, which closes
over the bottom (the paper's "lowest point" problem).

The centreline is straight along the break's principal axis, displaced across
it station by station, so it follows a gently curved break; a strongly curved
or branched break needs a skeleton (not done here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.footprint import Mouths
from crackwatch.daemon.measure.reference import ReferencePlane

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


@dataclass(frozen=True)
class ProfileSettings:
    window_spacings: float = WINDOW_SPACINGS
    deep_quantile: float = DEEP_QUANTILE


def _window_sums(sorted_u: FloatArray, values: FloatArray, lo: FloatArray, hi: FloatArray):
    """Sums of `values` (k, m) of points with sorted_u in [lo, hi), per station."""
    cumulative = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    i_lo = np.searchsorted(sorted_u, lo, side="left")
    i_hi = np.searchsorted(sorted_u, hi, side="left")
    return cumulative[i_hi] - cumulative[i_lo]


def _edge_resolution_m(v_near: FloatArray, edges_v: tuple[float, float], spacing: float) -> float:
    """Standard uncertainty of the width from where the beams sample each edge, metres.

    Across the break, the beams near an edge sit at a set of offsets; the
    width can only change when the edge passes one of them, so each edge is
    known to within the largest gap between those offsets (uniform error,
    gap / sqrt(12)). A grid crossing the break at an irrational angle fills
    the offsets densely; at a small-integer slope they repeat and leave gaps.
    """
    variances = []
    for edge in edges_v:
        near = np.sort(v_near[np.abs(v_near - edge) <= spacing])
        gaps = np.diff(near)
        largest = float(gaps.max()) if len(gaps) else 2.0 * spacing
        variances.append(largest**2 / 12.0)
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
    settings: ProfileSettings | None = None,
) -> MeasuredBreak | None:
    """Measure the break made of the points `region` (indices into the scan's points).

    Returns None when too few of its points lie deep enough to measure.
    """
    settings = settings or ProfileSettings()
    d = depth_m[region]
    members = region[d > detection_m]
    if len(members) < MIN_MEMBER_POINTS:
        return None
    deep_level = float(np.quantile(d, settings.deep_quantile))
    floor = region[d >= max(detection_m, 0.5 * deep_level)]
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
    profile = sums[:, 0] / (hi - lo) + detection_m * _tan_incidence_across(
        mouths.xyz[members], scanner_position, plane, axis
    )
    offset = np.divide(sums[:, 1], sums[:, 0], out=np.zeros(len(stations)), where=sums[:, 0] > 0)

    e1, e2 = plane.basis()
    line_uv = centre + stations[:, None] * axis + offset[:, None] * across
    centerline = plane.origin + line_uv[:, :1] * e1 + line_uv[:, 1:] * e2

    # Two sources of uncertainty: the spread of the profile over independent
    # windows, and how finely the beams sample the break's two edges.
    n_independent = max(1.0, length / window)
    spread = float(np.std(profile)) / np.sqrt(n_independent)
    half = float(np.median(profile)) / 2
    all_uv = mouths.uv - centre
    along_all, across_all = all_uv @ axis, all_uv @ across
    band = (along_all >= u[0]) & (along_all <= u[-1]) & (np.abs(across_all) <= half + spacing)
    phase = _edge_resolution_m(
        across_all[band] - np.interp(along_all[band], stations, offset), (-half, half), spacing
    )
    return MeasuredBreak(
        centerline_m=centerline,
        width_profile_m=profile,
        width_sigma_m=float(np.hypot(spread, phase)),
        length_m=length,
        depth_m=float(np.median(depth_m[floor])),
        n_points=len(region),
    )
