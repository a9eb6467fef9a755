"""Measure every break of one scan: the measurement stage of the pipeline.

Strings together the reference plane, the beams' mouths, segmentation on the
reconstructed surface and each break's profile. Geometry only: it never
touches the store or the command line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.footprint import beam_mouths
from crackwatch.daemon.measure.profile import ProfileSettings, measure_region
from crackwatch.daemon.measure.reference import ReferencePlane, fit_reference_plane
from crackwatch.daemon.measure.segment import (
    connected_regions,
    detection_threshold_m,
    inside_outline,
)
from crackwatch.drivers.errors import GeometryError
from crackwatch.drivers.scan import Scan

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ScanMeasurement:
    """Everything measured on one scan."""

    plane: ReferencePlane
    spacing_m: float
    detection_m: float
    breaks: tuple[MeasuredBreak, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "noise_sigma_mm": round(self.plane.noise_sigma_m * 1e3, 4),
            "point_spacing_mm": round(self.spacing_m * 1e3, 3),
            "detection_threshold_mm": round(self.detection_m * 1e3, 4),
            "normal": np.round(self.plane.normal, 6).tolist(),
        }


def measure_breaks(
    scan: Scan, mesh: trimesh.Trimesh, settings: ProfileSettings | None = None
) -> ScanMeasurement:
    """Find and measure the breaks of `scan` on its reconstructed surface `mesh`.

    `mesh.vertices` must be `scan.points` in order (as `alpha_shape` returns them).
    """
    points = scan.points
    if len(points) == 0:
        raise GeometryError("the scan has no valid points")
    if len(mesh.vertices) != len(points):
        raise GeometryError(
            f"mesh has {len(mesh.vertices)} vertices but the scan {len(points)} points"
        )
    plane = fit_reference_plane(points, scan.scanner_position)
    depth = plane.depth(points)
    mouths = beam_mouths(scan, plane)
    face = np.abs(depth) <= 3.0 * plane.noise_sigma_m
    detection = detection_threshold_m(plane.noise_sigma_m, len(points))
    candidate = (depth > detection) & inside_outline(mouths.uv, mouths.uv[face])
    regions = connected_regions(candidate, np.asarray(mesh.edges_unique, dtype=np.intp))
    measured = [measure_region(r, depth, mouths, plane, detection, settings) for r in regions]
    return ScanMeasurement(
        plane=plane,
        spacing_m=mouths.spacing_m,
        detection_m=detection,
        breaks=tuple(b for b in measured if b is not None),
    )
