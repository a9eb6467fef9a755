"""Measure every break of one scan: the detection and measurement stages.

`detect_panel` finds the panel before reconstruction (the paper's
"detecting the wooden pattern" step): the reference plane, each beam's depth
and mouth, the mixed pixels, and which beams fall on the panel. Only those are
reconstructed, so the background never sets the alpha. `measure_breaks` then
segments the reconstructed surface, traces each region's skeleton into
centreline paths (a branch is a break of its own) and measures each break
across its path. Geometry only: it never touches the store or the command line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.spatial import cKDTree

from crackwatch.daemon.measure import linefilter
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.bridge import GapBeams, bridged
from crackwatch.daemon.measure.centerline import (
    densify_uv,
    distance_to,
    joined_across,
    kept_spans,
    trace_paths,
)
from crackwatch.daemon.measure.face import fit_face
from crackwatch.daemon.measure.footprint import Mouths, beam_mouths, grid_edges
from crackwatch.daemon.measure.junction import (
    Junctions,
    Reaches,
    along_across,
    completed,
    joined_end_to_end,
    outside,
    shared_stretches,
    without_duplicates,
)
from crackwatch.daemon.measure.mixed import mixed_pixels
from crackwatch.daemon.measure.profile import (
    MIN_MEMBER_POINTS,
    BreakBeams,
    ProfileSettings,
    measure_path,
)
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.daemon.measure.section import NOMINAL_BLUR, ScanBlur, footprint_sigma_m
from crackwatch.daemon.measure.segment import (
    MIN_REGION_POINTS,
    connected_regions,
    detection_threshold_m,
    growth_threshold_m,
    inside_outline,
    merge_fragments,
)
from crackwatch.drivers.arrays import BoolArray, FloatArray, IntArray
from crackwatch.drivers.errors import GeometryError
from crackwatch.drivers.scan import Scan

# Points of the face: within this many noise sigmas of the reference plane.
FACE_SIGMAS = 3.0
# Longest surface edge that joins two break points, in point spacings: a grid
# diagonal. Longer edges joined breaks two spacings apart at the card's step;
# the pieces of one break narrower than the spacing (beams a few rows apart)
# are joined end to end by `merge_fragments` instead.
MAX_EDGE_SPACINGS = 1.5


@dataclass(frozen=True, eq=False)
class PanelDetection:
    """The panel in one scan; per-point arrays follow `scan.points`.

    Attributes:
        plane: the reference plane of the face.
        depth_m: (n,) depth below the plane, metres.
        mouths: where each beam crosses the plane, and the area it stands for.
        on_panel: (n,) True for beams inside the panel's outline and not in
            front of the face: the points to reconstruct.
        detection_m: depth below which a point is surface noise.
        mixed: (n,) True for mixed pixels (blends of two surfaces along the beam).
        intensity: (n,) each beam's returned intensity, the instrument's scale.
        grid_edges: (m, 2) point indices of neighbouring beams in the scan's grid.
        scanner_position: (3,) the beams' origin, metres.
        surface_taken: which surface of the scan was taken as the face, and why.
        line_hits: (n,) True for beams of a faint break along a grid line
            (`linefilter.line_hits`), where the grid is coarser than the footprint.
    """

    plane: ReferencePlane
    depth_m: FloatArray
    mouths: Mouths
    on_panel: BoolArray
    detection_m: float
    mixed: BoolArray
    intensity: FloatArray
    grid_edges: npt.NDArray[np.intp]
    scanner_position: FloatArray
    surface_taken: str = ""
    line_hits: BoolArray | None = None


@dataclass(frozen=True, eq=False)
class ScanMeasurement:
    """Everything measured on one scan."""

    panel: PanelDetection
    breaks: tuple[MeasuredBreak, ...]

    def to_json(self) -> dict[str, Any]:
        plane = self.panel.plane
        return {
            "noise_sigma_mm": round(plane.noise_sigma_m * 1e3, 4),
            "point_spacing_mm": round(self.panel.mouths.spacing_m * 1e3, 3),
            "detection_threshold_mm": round(self.panel.detection_m * 1e3, 4),
            "normal": np.round(plane.normal, 6).tolist(),
            "panel_points": int(self.panel.on_panel.sum()),
            "mixed_pixels": int((self.panel.mixed & self.panel.on_panel).sum()),
            **plane.describe(),
        }


def detect_panel(scan: Scan) -> PanelDetection:
    """The reference plane of `scan` and the beams that fall on its panel."""
    points = scan.points
    if len(points) == 0:
        raise GeometryError("the scan has no valid points")
    taken = fit_face(points, scan.scanner_position)
    plane = taken.plane
    depth = plane.depth(points)
    mouths = beam_mouths(scan, plane)
    detection = detection_threshold_m(plane.noise_sigma_m, len(points))
    face = np.abs(depth) <= FACE_SIGMAS * plane.noise_sigma_m
    on_panel = inside_outline(mouths.uv, mouths.uv[face], mouths.spacing_m) & (depth >= -detection)
    range_m = float(np.median(np.linalg.norm(mouths.xyz - scan.scanner_position, axis=1)))
    hits = None
    if linefilter.needed(mouths.spacing_m, footprint_sigma_m(range_m)):
        index = np.full(scan.valid.shape, -1, dtype=np.intp)
        index[scan.valid] = np.arange(len(points))
        hits = linefilter.line_hits(index, depth, on_panel)
    return PanelDetection(
        plane=plane,
        depth_m=depth,
        mouths=mouths,
        on_panel=on_panel,
        detection_m=detection,
        mixed=mixed_pixels(scan, depth, detection),
        intensity=scan.intensity[scan.valid],
        grid_edges=grid_edges(scan),
        scanner_position=scan.scanner_position,
        surface_taken=taken.statement(),
        line_hits=hits,
    )


def measure_breaks(
    panel: PanelDetection, mesh: trimesh.Trimesh, settings: ProfileSettings | None = None
) -> ScanMeasurement:
    """Find and measure the breaks on the reconstructed surface `mesh` of the panel.

    `mesh.vertices` must be the panel's points (`scan.points[panel.on_panel]`) in
    order, as `alpha_shape` returns them.
    """
    regions = _break_regions(panel, mesh)
    spacing = panel.mouths.spacing_m
    uv, area = panel.mouths.uv, panel.mouths.area_m2
    paths: list[FloatArray] = []
    of_region: list[int] = []
    for i, r in enumerate(regions):
        traced = trace_paths(uv[r], area[r], spacing, panel.depth_m[r])
        paths += traced
        of_region += [i] * len(traced)
    if not paths:
        return ScanMeasurement(panel=panel, breaks=())
    owners = _owners(paths, of_region, regions, uv, spacing)
    widths = _widths(paths, owners, area, spacing)
    paths = joined_across(paths, [w / 2 + spacing for w in widths], spacing)
    reaches_m = [w / 2 + spacing for w in widths]
    gap_beams = GapBeams(uv, panel.depth_m, panel.plane.noise_sigma_m, spacing)
    paths, of_region, regions = _joined_through(
        paths, of_region, regions, (reaches_m, spacing), gap_beams
    )
    owners = _owners(paths, of_region, regions, uv, spacing)
    widths = _widths(paths, owners, area, spacing)
    spans = kept_spans(paths, [w / 2 + spacing for w in widths], spacing / 4)
    kept = [k for k, span in enumerate(spans) if span is not None]
    full = [paths[k] for k in kept]
    kept_spans_ = [span for span in spans if span is not None]
    of_region = [of_region[k] for k in kept]
    paths = [p[a : b + 1] for p, (a, b) in zip(full, kept_spans_, strict=True)]
    owners = _owners(paths, of_region, regions, uv, spacing)
    widths = _widths(paths, owners, area, spacing)
    range_m = float(np.median(np.linalg.norm(panel.mouths.xyz - panel.scanner_position, axis=1)))
    reaches = Reaches([w / 2 for w in widths], footprint_sigma_m(range_m), spacing)
    nearest_path = _nearest_paths(full, uv, reaches)
    window_m = (settings or ProfileSettings()).window_spacings * spacing
    shared, owners, allowed = _unshared(panel, (full, owners, nearest_path), reaches, window_m)
    junctions = Junctions(full, kept_spans_, spacing, spacing, shared, window_m)

    def measure(k: int, blur: ScanBlur | None) -> MeasuredBreak | None:
        beams = BreakBeams(
            depth_m=panel.depth_m,
            mouths=panel.mouths,
            plane=panel.plane,
            detection_m=panel.detection_m,
            scanner_position=panel.scanner_position,
            allowed=allowed[k],
            mixed=panel.mixed,
            intensity=panel.intensity,
            traced=panel.line_hits,
        )
        return measure_path(paths[k], owners[k], beams, settings, blur)

    measured = [measure(k, None) for k in range(len(paths))]
    # The beam's blur is a property of the instrument and the scan, not of one
    # break: where the scan's resolved breaks measured it, the breaks that did not
    # (too narrow to show their own, or a fit that ran to the blur's bound) are
    # measured again with it (README, "Measured accuracy"); where none did, with
    # the instrument's nominal footprint. The footprint's own blur shows on the
    # rectangular sections (their floor returns as the face does); the other
    # shapes' fits are made again with it.
    ratios = [b.blur_ratio for b in measured if b is not None and b.blur_ratio is not None]
    rect = [b.blur_ratio for b in measured if _resolved_rect(b)]
    mixing = float(np.median(rect)) if rect else None
    blur = NOMINAL_BLUR
    if ratios:
        blur = ScanBlur(float(np.median(ratios)), float(np.max(ratios)), mixing)
    measured = [b if _keeps(b, mixing) else measure(k, blur) for k, b in enumerate(measured)]
    measured = completed(measured, junctions, panel.plane)
    return ScanMeasurement(panel=panel, breaks=tuple(b for b in measured if b is not None))


def _joined_through(
    paths: list[FloatArray],
    of_region: list[int],
    regions: list[npt.NDArray[np.intp]],
    reaches: tuple[list[float], float],
    gap_beams: GapBeams,
) -> tuple[list[FloatArray], list[int], list[npt.NDArray[np.intp]]]:
    """The paths without the stretches that trace another again
    (`junction.without_duplicates`), joined end to end where they run on straight
    (`junction.joined_end_to_end`) and where they are pieces of one break in line across
    a gap (`bridge.bridged`), `reaches` the paths' reaches and the spacing; the regions a
    joined path spans made one."""
    reaches_m, spacing = reaches
    paths, kept = without_duplicates(paths, reaches_m, spacing)
    of_region = [of_region[k] for k in kept]
    kept_reaches = [reaches_m[k] for k in kept]
    joined, groups = joined_end_to_end(paths, kept_reaches, spacing)
    group_reaches = [max(kept_reaches[k] for k in g) for g in groups]
    joined, bridges = bridged(joined, group_reaches, gap_beams)
    groups = [sorted(k for b in bridge for k in groups[b]) for bridge in bridges]
    if len(joined) == len(paths):
        return paths, of_region, regions
    label = list(range(len(regions)))

    def root(i: int) -> int:
        while label[i] != i:
            i = label[i]
        return i

    for group in groups:
        first = root(of_region[group[0]])
        for k in group[1:]:
            label[root(of_region[k])] = first
    roots = sorted({root(i) for i in range(len(regions))})
    index = {r: n for n, r in enumerate(roots)}
    merged = [
        np.concatenate([regions[i] for i in range(len(regions)) if root(i) == r]) for r in roots
    ]
    return joined, [index[root(of_region[g[0]])] for g in groups], merged


def _nearest_paths(full: list[FloatArray], uv: FloatArray, reaches: Reaches) -> IntArray:
    """(n,) per beam, the break whose whole path (to its junction nodes) is nearest
    to it, -1 beyond any break's reach (its width, the footprint, a spacing or two).

    A beam is integrated across that break only, so breaks that meet or run close
    do not count each other's beams; bounding the search keeps it cheap on a fine
    scan."""
    spacing = reaches.spacing_m
    dense = [densify_uv(p, spacing / 4)[0] for p in full]
    bound = 2 * max(reaches.half_widths_m) + 3 * reaches.sigma_m + 2 * spacing
    labels = np.append(np.repeat(np.arange(len(full)), [len(d) for d in dense]), -1)
    _, j = cKDTree(np.vstack(dense)).query(uv, distance_upper_bound=bound)
    return labels[np.minimum(j, len(labels) - 1)]


def _unshared(
    panel: PanelDetection,
    breaks: tuple[list[FloatArray], list[npt.NDArray[np.intp]], IntArray],
    reaches: Reaches,
    window_m: float,
) -> tuple[list[FloatArray], list[npt.NDArray[np.intp]], list[BoolArray]]:
    """Per break (its whole path, its region's beams, each beam's nearest break): the
    stretches of it shared with another break (`junction.shared_stretches`), its
    region's beams outside them, and the (n,) beams that may be integrated across it
    (on the panel, nearest to it, outside them). A break whose deep beams outside
    them span less than one station's window keeps them all and no stretch: it has
    no others."""
    full, owners, nearest = breaks
    uv, step = panel.mouths.uv, reaches.spacing_m / 4
    allowed = [panel.on_panel & (nearest == k) for k in range(len(full))]
    shared = shared_stretches(full, [uv[a] for a in allowed], reaches, window_m)
    kept_owners = []
    for k, own in enumerate(owners):
        if not len(shared[k]):
            kept_owners.append(own)
            continue
        clean = own[outside(full[k], shared[k], uv[own], step)]
        deep = clean[panel.depth_m[clean] > panel.detection_m]
        along = along_across(full[k], uv[deep], step)[0]
        if len(deep) < MIN_MEMBER_POINTS or np.ptp(along) < window_m:
            shared[k] = np.zeros((0, 2))
            kept_owners.append(own)
            continue
        kept_owners.append(clean)
        index = np.flatnonzero(allowed[k])
        allowed[k][index] = outside(full[k], shared[k], uv[index], step)
    return shared, kept_owners, allowed


def _break_regions(panel: PanelDetection, mesh: trimesh.Trimesh) -> list[npt.NDArray[np.intp]]:
    """The panel's beams that lie in breaks, one array of beam indices per break region."""
    index = np.flatnonzero(panel.on_panel)
    if len(mesh.vertices) != len(index):
        raise GeometryError(
            f"mesh has {len(mesh.vertices)} vertices but the panel {len(index)} points"
        )
    seed = panel.on_panel & (panel.depth_m > panel.detection_m)
    mean_degree = 2.0 * len(panel.grid_edges) / len(panel.depth_m)
    growth = growth_threshold_m(panel.plane.noise_sigma_m, mean_degree)
    candidate = panel.on_panel & (panel.depth_m > growth)
    if panel.line_hits is not None:
        seed = seed | panel.line_hits
        candidate = candidate | panel.line_hits
    # The surface's edges join what the alpha shape keeps on its boundary; where
    # it closes over a break's floor (the paper's "lowest point" problem) those
    # floor points are inside the solid, so the grid's neighbours join them too.
    # A longer edge bridges a gap (a large alpha spans between breaks), so it
    # joins nothing.
    mesh_edges = index[np.asarray(mesh.edges_unique, dtype=np.intp)]
    longest = MAX_EDGE_SPACINGS * panel.mouths.spacing_m
    mouth = panel.mouths.xyz
    short = np.linalg.norm(mouth[mesh_edges[:, 0]] - mouth[mesh_edges[:, 1]], axis=1) <= longest
    edges = np.vstack([mesh_edges[short], panel.grid_edges])
    fragments = connected_regions(candidate, edges, min_points=1, seed=seed)
    return [
        r
        for r in merge_fragments(fragments, panel.mouths.uv, panel.mouths.spacing_m, seed)
        if len(r) >= MIN_REGION_POINTS
    ]


def _owners(
    paths: list[FloatArray],
    of_region: list[int],
    regions: list[npt.NDArray[np.intp]],
    uv: FloatArray,
    spacing_m: float,
) -> list[npt.NDArray[np.intp]]:
    """The beams of each path: those of its region nearest to it of the region's paths."""
    owners: list[npt.NDArray[np.intp]] = [np.zeros(0, dtype=np.intp)] * len(paths)
    for i, r in enumerate(regions):
        ks = [k for k, region in enumerate(of_region) if region == i]
        if not ks:
            continue
        distance = np.column_stack([distance_to(paths[k], uv[r], spacing_m / 4) for k in ks])
        nearest = np.argmin(distance, axis=1)
        for n, k in enumerate(ks):
            owners[k] = r[nearest == n]
    return owners


def _widths(
    paths: list[FloatArray],
    owners: list[npt.NDArray[np.intp]],
    area_m2: FloatArray,
    spacing_m: float,
) -> list[float]:
    """Each path's rough width, metres: its beams' area over its length."""
    lengths = [float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in paths]
    return [
        float(area_m2[o].sum()) / max(length, spacing_m)
        for length, o in zip(lengths, owners, strict=True)
    ]


def _resolved_rect(b: MeasuredBreak | None) -> bool:
    return b is not None and b.blur_ratio is not None and b.shape == "rect"


def _keeps(b: MeasuredBreak | None, mixing: float | None) -> bool:
    """Whether the first measurement of a break stands once the scan's blur is known:
    measured by the family (which fits its own blur), or resolved, and rectangular,
    or with at least half its blur's variance the footprint's mixing (more is a
    smear, such as an ideal beam's break collapsed onto one section; less leaves the
    fit as it was, the split being uncertain)."""
    if b is not None and b.section is not None and b.section.method == "family":
        return True
    if b is None or b.blur_ratio is None:
        return False
    return b.shape == "rect" or mixing is None or b.blur_ratio**2 <= 2.0 * mixing**2
