"""A break cut into the simulator's panel: its centreline, width and depth profiles, growth.

`Groove` is plain, validated geometry in face coordinates (a, b): a polyline centreline,
a nominal width and depth with per-vertex factors, its cross-section (a
`crackwatch.sim.sections.Section`, written as a spec string such as "v" or
"trapezoid,floor_share=0.3"), an optional parent it branches off, and linear or
accelerating growth of its width and length. No ray casting, no scene, no file reading.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.growth import extend_tip, grown
from crackwatch.sim.sections import SECTION_KINDS, Section, section_of

# Cross-section kinds (crackwatch.sim.sections); the scene TOML's `shape` names one.
GROOVE_SHAPES = SECTION_KINDS


@dataclass(frozen=True)
class Groove:
    """A break cut into the panel's face.

    Attributes:
        start_m, end_m: centreline endpoints in face coordinates (a, b), metres; a along
            the panel's width, b along its height, origin at the face centre.
        width_m: nominal width across the centreline at `epoch`; the width at a centreline
            vertex is this times its `width_profile` factor.
        depth_m: nominal depth below the face (times the `depth_profile` factor).
        width_rate_m_per_s, width_accel_m_per_s2: growth of the nominal width (negative
            closes the break); the whole width profile scales with it.
        shape: cross-section: a kind of GROOVE_SHAPES, optionally with its parameters
            ("trapezoid,floor_share=0.3"), or a `Section`; `section` holds it parsed.
        epoch: when the break has `width_m` and its epoch length; None means the scene's
            epoch, which `Scene` fills in.
        via_m: interior centreline vertices between start and end (a deformed break).
        width_profile, depth_profile: one factor per vertex (start, via..., end), linear
            in between along the centreline; empty means all 1.
        length_rate_m_per_s, length_accel_m_per_s2: growth of the length; the end tip moves
            along the last segment.
        parent: index of the break this one branches off (its start lies in the parent's
            mouth), or None.
        crosses: index of a break this one crosses (an X: their mouths overlap where they
            cross, each runs on through the other), or None.

    The ends of the centreline are cut square (an end wall across the break); the break
    may run past the panel's edge, where it opens the panel's side.
    """

    start_m: tuple[float, float]
    end_m: tuple[float, float]
    width_m: float
    depth_m: float
    width_rate_m_per_s: float = 0.0
    shape: str | Section = "rect"
    epoch: dt.datetime | None = None
    via_m: tuple[tuple[float, float], ...] = ()
    width_profile: tuple[float, ...] = ()
    depth_profile: tuple[float, ...] = ()
    width_accel_m_per_s2: float = 0.0
    length_rate_m_per_s: float = 0.0
    length_accel_m_per_s2: float = 0.0
    parent: int | None = None
    crosses: int | None = None
    section: Section = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        start = _pair(self.start_m, "start_m")
        end = _pair(self.end_m, "end_m")
        via = tuple(_pair(v, f"via_m[{i}]") for i, v in enumerate(self.via_m))
        object.__setattr__(self, "start_m", start)
        object.__setattr__(self, "end_m", end)
        object.__setattr__(self, "via_m", via)
        for name in (
            "width_m",
            "depth_m",
            "width_rate_m_per_s",
            "width_accel_m_per_s2",
            "length_rate_m_per_s",
            "length_accel_m_per_s2",
        ):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"groove {name} must be finite, got {getattr(self, name)}")
        section = section_of(self.shape, "groove shape")
        object.__setattr__(self, "section", section)
        object.__setattr__(self, "shape", section.spec)
        if self.width_m <= 0.0:
            raise InputError(f"groove width_m must be positive, got {self.width_m}")
        if self.depth_m <= 0.0:
            raise InputError(f"groove depth_m must be positive, got {self.depth_m}")
        n_vertices = len(via) + 2
        for name in ("width_profile", "depth_profile"):
            factors = tuple(float(f) for f in getattr(self, name))
            if factors and len(factors) != n_vertices:
                raise InputError(
                    f"groove {name} has {len(factors)} factors for {n_vertices} vertices"
                )
            if not all(math.isfinite(f) and f > 0.0 for f in factors):
                raise InputError(f"groove {name} factors must be positive, got {factors}")
            object.__setattr__(self, name, factors)
        steps = np.diff(self.vertices_m, axis=0)
        if np.any(np.hypot(steps[:, 0], steps[:, 1]) <= 0.0):
            raise InputError(f"groove start_m and end_m must differ, both are {start}")
        if self.epoch is not None and self.epoch.tzinfo is None:
            raise InputError("groove epoch must be timezone-aware (UTC)")
        if self.parent is not None and (isinstance(self.parent, bool) or self.parent < 0):
            raise InputError(f"groove parent must be a break index >= 0, got {self.parent}")
        if self.crosses is not None and (isinstance(self.crosses, bool) or self.crosses < 0):
            raise InputError(f"groove crosses must be a break index >= 0, got {self.crosses}")

    @property
    def vertices_m(self) -> FloatArray:
        """(k, 2) centreline vertices at the epoch: start, via..., end."""
        return np.array([self.start_m, *self.via_m, self.end_m], dtype=np.float64)

    @property
    def length_m(self) -> float:
        """Centreline length at the epoch."""
        steps = np.diff(self.vertices_m, axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum())

    def _elapsed_s(self, t: dt.datetime, moving: bool) -> float:
        if not moving:
            return 0.0
        if self.epoch is None:
            raise InputError("groove has a growth rate but no epoch; put it in a Scene")
        if t.tzinfo is None:
            raise InputError("time must be timezone-aware (UTC)")
        return (t - self.epoch).total_seconds()

    def width_at(self, t: dt.datetime) -> float:
        """Nominal width at time `t` (timezone-aware)."""
        moving = self.width_rate_m_per_s != 0.0 or self.width_accel_m_per_s2 != 0.0
        elapsed = self._elapsed_s(t, moving)
        return grown(self.width_m, self.width_rate_m_per_s, self.width_accel_m_per_s2, elapsed)

    def length_at(self, t: dt.datetime) -> float:
        """Centreline length at time `t`."""
        moving = self.length_rate_m_per_s != 0.0 or self.length_accel_m_per_s2 != 0.0
        elapsed = self._elapsed_s(t, moving)
        return grown(self.length_m, self.length_rate_m_per_s, self.length_accel_m_per_s2, elapsed)

    def profile_at(self, t: dt.datetime) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Centreline vertices (k, 2), widths (k,) and depths (k,) at time `t`."""
        vertices = extend_tip(self.vertices_m, self.length_at(t) - self.length_m)
        k = vertices.shape[0]
        widths = self.width_at(t) * (
            np.array(self.width_profile) if self.width_profile else np.ones(k)
        )
        depths = self.depth_m * (np.array(self.depth_profile) if self.depth_profile else np.ones(k))
        return vertices, widths, depths

    @property
    def max_depth_m(self) -> float:
        return self.depth_m * (max(self.depth_profile) if self.depth_profile else 1.0)

    def corners_m(self, width_m: float) -> FloatArray:
        """(4, 2) face coordinates of the mouth's corners of a straight break of `width_m`."""
        start = np.array(self.start_m)
        along = (np.array(self.end_m) - start) / math.dist(self.start_m, self.end_m)
        across = np.array([-along[1], along[0]]) * (width_m / 2.0)
        end = np.array(self.end_m)
        return np.array([start - across, end - across, end + across, start + across])


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"groove {name} must be two numbers (a, b), got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InputError(f"groove {name} must be finite, got {value!r}")
    return (a, b)
