"""The `Scan`: one acquisition of a terrestrial laser scanner, as an organized grid.

A scan is a rows x columns grid of beams. Each beam has a position in the scanner
frame (metres), an intensity and a validity flag (a missing return is invalid).
The grid is kept because neighbouring beams are neighbours on the object, which
the measurement uses; `.points` gives the unorganized valid points.

This module holds data only: no I/O, no geometry beyond reshaping.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import BoolArray, FloatArray


@dataclass(frozen=True)
class ScanSettings:
    """How the scan was taken.

    Angles are radians inside the code; `step_rad` is the angular step between
    neighbouring beams (the HDS 7000's 7 mrad by default). The window is the
    azimuth and elevation range covered, in radians, or None where unknown.
    """

    step_rad: float | None = None
    quality: str = "normal"
    azimuth_window_rad: tuple[float, float] | None = None
    elevation_window_rad: tuple[float, float] | None = None
    scanner: str = "unknown"

    def to_json(self) -> dict[str, Any]:
        return {
            "step_mrad": None if self.step_rad is None else self.step_rad * 1e3,
            "quality": self.quality,
            "azimuth_window_rad": self.azimuth_window_rad,
            "elevation_window_rad": self.elevation_window_rad,
            "scanner": self.scanner,
        }


@dataclass(frozen=True, eq=False)
class Scan:
    """An organized scan.

    Attributes:
        xyz: (rows, columns, 3) float64, metres, scanner frame.
        intensity: (rows, columns) float64, the instrument's scale (PTX: 0..1).
        valid: (rows, columns) bool, False where the beam returned nothing.
        pose: (4, 4) float64, scanner frame to project frame.
        time: acquisition time, timezone-aware UTC.
        settings: how the scan was taken.
        scanner_position: (3,) metres, the scanner origin in the scanner frame
            (PTX stores it; zero for a scan in its own frame).
        position_known: False where the file stores no scanner position (XYZ, PTS,
            PLY, LAS, an E57 cloud without a pose): `scanner_position` is then only
            a placeholder, to be given by the user before the scan is measured.
    """

    xyz: FloatArray
    intensity: FloatArray
    valid: BoolArray
    pose: FloatArray = field(default_factory=lambda: np.eye(4))
    time: dt.datetime = field(default_factory=lambda: dt.datetime.now(dt.UTC))
    settings: ScanSettings = field(default_factory=ScanSettings)
    scanner_position: FloatArray = field(default_factory=lambda: np.zeros(3))
    position_known: bool = True

    def __post_init__(self) -> None:
        xyz = np.asarray(self.xyz, dtype=np.float64)
        if xyz.ndim != 3 or xyz.shape[2] != 3:
            raise ValueError(f"xyz must be (rows, columns, 3), got {xyz.shape}")
        rows, cols = xyz.shape[:2]
        intensity = np.asarray(self.intensity, dtype=np.float64)
        valid = np.asarray(self.valid, dtype=bool)
        if intensity.shape != (rows, cols) or valid.shape != (rows, cols):
            raise ValueError(
                f"intensity {intensity.shape} and valid {valid.shape} must be ({rows}, {cols})"
            )
        pose = np.asarray(self.pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"pose must be 4x4, got {pose.shape}")
        if self.time.tzinfo is None:
            raise ValueError("scan time must be timezone-aware (UTC)")
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "intensity", intensity)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "time", self.time.astimezone(dt.UTC))
        object.__setattr__(
            self, "scanner_position", np.asarray(self.scanner_position, dtype=np.float64)
        )

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the grid."""
        return (self.xyz.shape[0], self.xyz.shape[1])

    @property
    def points(self) -> FloatArray:
        """The valid points, (n, 3) metres, in row-major grid order."""
        return self.xyz[self.valid]

    @property
    def valid_index(self) -> npt.NDArray[np.intp]:
        """(n, 2) grid (row, column) of each row of `.points`."""
        return np.argwhere(self.valid)
