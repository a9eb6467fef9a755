"""`MeasuredBreak`: what measurement hands to the store and the result JSON.

Plain data only. Geometry is in metres in the scan's frame; the millimetre
figures of the public result JSON are derived here, in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.drivers.arrays import FloatArray


@dataclass(frozen=True)
class BreakSection:
    """The cross-section a break's width was read from (metres, offsets from the
    centreline across the collapsed section of the break's median width).

    Attributes:
        method: "family" (the continuous family, `family.py`) or "three-shape" (the
            fallback on breaks too few beams wide, `width.py`).
        left_m, right_m: the mouth's edges (NaN for the fallback).
        deepest_m, depth_m: where the deepest point is, and its depth.
        exponent, exponent_right: the left and right walls' superellipse exponents;
        wall_share: the share of the depth that drops vertically at the mouth (NaN
            for the fallback).
        fill: the section's area over width x depth.
        blur_m: the footprint's blur across the break the fit used or found.
        width_interval_m: the width's 2-sigma interval over the family (NaN for the
            fallback).
        note: why the fallback was used; empty for the family.
    """

    method: str
    left_m: float
    right_m: float
    deepest_m: float
    depth_m: float
    exponent: float
    exponent_right: float
    wall_share: float
    fill: float
    blur_m: float
    width_interval_m: tuple[float, float]
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        """The result JSON's `section` object (docs/result.schema.json): millimetres,
        null where the method has no such value."""

        def mm(value: float) -> float | None:
            return None if not math.isfinite(value) else round(value * 1e3, 3)

        def plain(value: float) -> float | None:
            return None if not math.isfinite(value) else round(value, 4)

        return {
            "method": self.method,
            "left_mm": mm(self.left_m),
            "right_mm": mm(self.right_m),
            "deepest_mm": mm(self.deepest_m),
            "depth_mm": mm(self.depth_m),
            "exponent": plain(self.exponent),
            "exponent_right": plain(self.exponent_right),
            "wall_share": plain(self.wall_share),
            "fill": plain(self.fill),
            "blur_mm": mm(self.blur_m),
            "width_interval_mm": [mm(self.width_interval_m[0]), mm(self.width_interval_m[1])],
            "note": self.note,
        }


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
        shape: a word for the fitted cross-section: "rect", "v" or "rounded" (for the
            family, a label of its fill factor; no width depends on it).
        section_resolved: the section was wide enough (several footprints and
            spacings) to show its shape and edges; where not, its shape is taken as
            rectangular and a V's depth reads short (README, "Measured accuracy").
        blur_ratio: where the section resolved and its fitted blur stayed inside its
            bound, that blur over the nominal footprint; else None.
        cross_section: the break collapsed onto one section and binned
            (`crosssection.py`), which the store compares from scan to scan; None
            where the measurement made none.
        section: the section the width was read from and how (`BreakSection`); None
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
    section: BreakSection | None = None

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
        out = {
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
        if self.section is not None:
            out["section"] = self.section.to_json()
        return out
