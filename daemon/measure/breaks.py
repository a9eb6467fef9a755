"""`MeasuredBreak`: what measurement hands to the store and the result JSON.

Plain data only. Geometry is in metres in the scan's frame; the millimetre
figures of the public result JSON are derived here, in one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.drivers.arrays import FloatArray


@dataclass(frozen=True, eq=False)
class MeasuredBreak:
    """One break found in one scan.

    Attributes:
        centerline_m: (k, 3) metres, points on the reference surface (the mouth).
        width_profile_m: (k,) metres, width across the centreline at each point.
        width_sigma_m: standard uncertainty of the break's median width, metres.
        length_m: length along the centreline, metres.
        depth_m: depth below the reference surface from the deepest reliable returns.
        n_points: scan points that make up the break.
        shape: the fitted cross-section: "rect", "v" or "rounded".
        section_resolved: the section was wide enough (several footprints and
            spacings) to show its shape and edges; where not, its shape is taken as
            rectangular and a V's depth reads short (README, "Measured accuracy").
        blur_ratio: where the section resolved and its fitted blur stayed inside its
            bound, that blur over the nominal footprint; else None.
        cross_section: the break collapsed onto one section and binned
            (`crosssection.py`), which the store compares from scan to scan; None
            where the measurement made none.
    """

    centerline_m: FloatArray
    width_profile_m: FloatArray
    width_sigma_m: float
    length_m: float
    depth_m: float
    n_points: int
    shape: str = "rect"
    section_resolved: bool = True
    blur_ratio: float | None = None
    cross_section: CrossSection | None = None

    @property
    def width_median_m(self) -> float:
        return float(np.median(self.width_profile_m))

    @property
    def width_mean_m(self) -> float:
        return float(np.mean(self.width_profile_m))

    @property
    def width_max_m(self) -> float:
        return float(np.max(self.width_profile_m))

    def to_json(self, break_id: str) -> dict[str, Any]:
        """The break's entry in the result JSON (docs/result.schema.json), millimetres."""
        return {
            "id": break_id,
            "centerline": np.round(self.centerline_m, 6).tolist(),
            "width_mm": {
                "median": round(self.width_median_m * 1e3, 3),
                "mean": round(self.width_mean_m * 1e3, 3),
                "max": round(self.width_max_m * 1e3, 3),
                "sigma": round(self.width_sigma_m * 1e3, 3),
                "profile_mm": np.round(self.width_profile_m * 1e3, 3).tolist(),
            },
            "length_mm": round(self.length_m * 1e3, 2),
            "depth_mm": round(self.depth_m * 1e3, 3),
            "n_points": self.n_points,
            "shape": self.shape,
            "section_resolved": self.section_resolved,
        }
