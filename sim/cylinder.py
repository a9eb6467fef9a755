"""Exact scans of a column (a circular cylinder) with one straight rectangular groove.

A column seen from a metre is no height field over one plane: at 0.15 m radius its
visible face spans some +/-80 degrees round its side. This module casts an ideal beam
(one exact ray per beam, Gaussian range noise) onto such a column, closed form, so that
the cylindrical reference surface and the measurement on the unrolled face can be
checked against a known one.

The groove is straight on the unrolled face (arc length s = R theta round the axis, z
along it): along the axis, round it, or oblique (a helix). Its walls are square to the
face at its centreline (parallel, as a saw cut's), its floor the cylinder `depth` below
the face, so its width on the face is exactly its width. It models no footprint, mixing
or intensity, and one groove only.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan

_BISECTION_ROUNDS = 48


@dataclass(frozen=True)
class Column:
    """A column of `radius_m` whose face nearest the scanner is `range_m` along +y, its
    axis vertical leaned `tilt_rad` sideways (towards +x) and `lean_rad` towards the
    scanner, seen over `height_m` along the axis.

    The groove is centred at arc length `groove_s_m` from the face nearest the scanner
    (positive towards +x) and mid-height, and runs `groove_angle_rad` from the axis on the
    unrolled face (0: along the axis, pi/2: round it).
    """

    radius_m: float = 0.15
    range_m: float = 1.0
    tilt_rad: float = 0.0
    lean_rad: float = 0.0
    height_m: float = 0.2
    groove_s_m: float = 0.0
    groove_angle_rad: float = 0.35
    groove_width_m: float = 0.005
    groove_depth_m: float = 0.004
    groove_length_m: float = 0.12

    def __post_init__(self) -> None:
        if not 0.05 <= self.radius_m <= 5.0:
            raise InputError(f"column radius must be within 0.05-5 m, got {self.radius_m}")
        if not 0.3 <= self.range_m <= 5.0:
            raise InputError(f"column range must be within 0.3-5 m, got {self.range_m}")
        if not 0 < self.groove_depth_m < self.radius_m / 2:
            raise InputError(f"groove depth must be within 0-R/2, got {self.groove_depth_m}")

    def frame(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Axis point, unit axis, unit direction from the axis to the face nearest the
        scanner (theta = 0) and the unit tangent there (s grows along it)."""
        cos_tilt = np.cos(self.tilt_rad)
        axis = np.array(
            [
                np.sin(self.tilt_rad),
                -np.sin(self.lean_rad) * cos_tilt,
                np.cos(self.lean_rad) * cos_tilt,
            ]
        )
        centre = np.array([0.0, self.range_m + self.radius_m, 0.0])
        toward = -centre + (centre @ axis) * axis
        toward /= np.linalg.norm(toward)
        return centre, axis, toward, np.cross(axis, toward)

    def on_face(self, s_m: FloatArray, z_m: FloatArray, below_m: float = 0.0) -> FloatArray:
        """(n, 3) points at arc length `s_m`, axial `z_m`, `below_m` under the face."""
        centre, axis, toward, tangent = self.frame()
        theta = s_m / self.radius_m
        radius = self.radius_m - below_m
        radial = np.cos(theta)[:, None] * toward + np.sin(theta)[:, None] * tangent
        return centre + z_m[:, None] * axis + radius * radial

    def truth(self, samples: int = 121) -> dict[str, object]:
        """The groove in the scorer's truth format: its centreline on the face (metres)."""
        along = np.linspace(-self.groove_length_m / 2, self.groove_length_m / 2, samples)
        s = self.groove_s_m + along * np.sin(self.groove_angle_rad)
        z = along * np.cos(self.groove_angle_rad)
        return {
            "breaks": [
                {
                    "centerline_m": self.on_face(s, z).tolist(),
                    "width_m": self.groove_width_m,
                    "depth_m": self.groove_depth_m,
                }
            ]
        }


def parse_column(spec: str) -> Column:
    """A column from `key=value,...` of `Column`'s fields (metres, radians), e.g.
    `radius_m=0.15,tilt_rad=0.3,groove_angle_rad=1.5708`; an empty spec is the default."""
    names = {f.name for f in fields(Column)}
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in spec.split(","))):
        key, sep, text = item.partition("=")
        if not sep or key not in names:
            raise InputError(f"--column: {item!r} is not KEY=VALUE of {', '.join(sorted(names))}")
        try:
            values[key] = float(text)
        except ValueError:
            raise InputError(f"--column: {key} must be a number, got {text!r}") from None
    return Column(**values)


def _hits(rays: FloatArray, column: Column, radius_m: float) -> tuple[FloatArray, FloatArray]:
    """Near and far ray parameters of the crossings of the cylinder of `radius_m` about
    the column's axis (NaN where the ray misses it), rays from the origin."""
    centre, axis, _, _ = column.frame()
    d_perp = rays - (rays @ axis)[..., None] * axis
    c_perp = centre - (centre @ axis) * axis
    a = np.sum(d_perp**2, axis=-1)
    b = d_perp @ c_perp
    c = c_perp @ c_perp - radius_m**2
    root = np.sqrt(np.where(b * b - a * c >= 0, b * b - a * c, np.nan))
    return (b - root) / a, (b + root) / a


def _groove_excess(points: FloatArray, column: Column) -> FloatArray:
    """How far (n, 3) points lie outside the groove, metres (negative: inside it, or
    below its mouth). Below the face a point's offset round the axis from the groove's
    centreline is its arc at its own radius, so the walls are square to the face there
    (parallel, not radial)."""
    centre, axis, toward, tangent = column.frame()
    rel = points - centre
    z = rel @ axis
    x, y = rel @ toward, rel @ tangent
    s = column.radius_m * np.arctan2(y, x)
    cos, sin = np.cos(column.groove_angle_rad), np.sin(column.groove_angle_rad)
    along = (s - column.groove_s_m) * sin + z * cos
    s_centre = column.groove_s_m + along * sin
    s = s_centre + np.hypot(x, y) / column.radius_m * (s - s_centre)
    across = (s - column.groove_s_m) * cos - z * sin
    return np.maximum(
        np.abs(across) - column.groove_width_m / 2, np.abs(along) - column.groove_length_m / 2
    )


def column_scan(
    column: Column, *, step_rad: float = 2e-3, noise_m: float = 0.3e-3, seed: int = 0
) -> Scan:
    """An ideal-beam scan of `column`: the face, the groove's floor or its wall (found by
    bisection along the beam between the face and the floor); rays that miss the column
    or meet it beyond its seen height return nothing."""
    centre_distance = column.range_m + column.radius_m
    half_height = column.height_m / 2
    az_half = (
        np.arcsin(column.radius_m / centre_distance)
        + abs(np.tan(column.tilt_rad)) * half_height / column.range_m
        + 0.02
    )
    el_half = (half_height + column.radius_m * abs(np.sin(column.lean_rad))) / column.range_m
    el, az = np.meshgrid(
        np.arange(-el_half - 0.02, el_half + 0.02, step_rad),
        np.arange(-az_half, az_half, step_rad),
        indexing="ij",
    )
    rays = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], -1)
    t_face, t_exit = _hits(rays, column, column.radius_m)
    t_floor, _ = _hits(rays, column, column.radius_m - column.groove_depth_m)
    hit = np.isfinite(t_face)
    t_face = np.where(hit, t_face, 1.0)
    mouth = hit & (_groove_excess(rays * t_face[..., None], column) < 0)
    t_far = np.where(np.isfinite(t_floor), t_floor, np.where(np.isfinite(t_exit), t_exit, 1.0))
    floor = mouth & np.isfinite(t_floor) & (_groove_excess(rays * t_far[..., None], column) < 0)
    wall = mouth & ~floor & (_groove_excess(rays * t_far[..., None], column) >= 0)
    lo, hi = t_face.copy(), t_far.copy()
    for _ in range(_BISECTION_ROUNDS):
        mid = (lo + hi) / 2
        inside = _groove_excess(rays * mid[..., None], column) < 0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    t = np.where(floor, t_floor, np.where(wall, (lo + hi) / 2, t_face))
    centre, axis, _, _ = column.frame()
    z = (rays * t[..., None] - centre) @ axis
    valid = hit & (np.abs(z) <= half_height) & (~mouth | floor | wall)
    t = t + noise_m * np.random.default_rng(seed).standard_normal(t.shape)
    xyz = rays * t[..., None]
    xyz[~valid] = np.nan
    return Scan(xyz=xyz, intensity=np.where(valid, 0.5, 0.0), valid=valid)
