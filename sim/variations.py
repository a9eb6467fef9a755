"""Named variations of a simulated scan: what a real instrument and a real crack can differ in.

`Variation` gathers, validated, the knobs that `crackwatch sim scan` and the robustness
benchmark turn: every break's section (`crackwatch.sim.sections`), the intensity
transfer (`crackwatch.sim.intensity`), the range mixing (`crackwatch.sim.mixing`), the
crack interior's reflectance relative to the face (0.3-1.5), the face's RMS roughness
(0-0.5 mm), the incidence on the panel (its yaw, 0-45 degrees), the range to the panel
(0.5-2 m) and the angular step (0.5-7 mrad). None leaves the scene's or the simulator's
own value. `apply` turns a scene into the varied one; `scan_options` gives the
instrument's side.

The ranges are those the simulator's models are meant for (a face Newton iteration for
moderate slopes, a footprint of a few millimetres); outside them it refuses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from crackwatch.drivers.errors import InputError
from crackwatch.sim.instrument import ScanOptions
from crackwatch.sim.intensity import IntensityTransfer
from crackwatch.sim.mixing import Mixing
from crackwatch.sim.scene import Scene
from crackwatch.sim.sections import Section

ROUGHNESS_MM = (0.0, 0.5)
INCIDENCE_DEG = (0.0, 45.0)
RANGE_M = (0.5, 2.0)
STEP_MRAD = (0.5, 7.0)
INTERIOR_REFLECTANCE = (0.3, 1.5)
# A background wall left in front of a moved panel goes this far behind its far corner.
_WALL_GAP_M = 0.5


@dataclass(frozen=True)
class Variation:
    """One variation of a scan; None keeps the scene's (or the simulator's) own value."""

    section: Section | None = None
    intensity: IntensityTransfer = IntensityTransfer()  # noqa: RUF009 - frozen, immutable
    mixing: Mixing = Mixing()  # noqa: RUF009 - frozen, immutable
    interior_reflectance: float | None = None
    roughness_mm: float | None = None
    incidence_deg: float | None = None
    range_m: float | None = None
    step_mrad: float | None = None

    def __post_init__(self) -> None:
        for name, (low, high) in (
            ("interior_reflectance", INTERIOR_REFLECTANCE),
            ("roughness_mm", ROUGHNESS_MM),
            ("incidence_deg", INCIDENCE_DEG),
            ("range_m", RANGE_M),
            ("step_mrad", STEP_MRAD),
        ):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and low <= value <= high):
                raise InputError(f"{name} must be in [{low:g}, {high:g}], got {value}")

    @classmethod
    def parse(
        cls,
        section: str | None = None,
        intensity: str | None = None,
        mixing: str | None = None,
        **values: float | None,
    ) -> Variation:
        """A variation from spec strings (section, intensity, mixing) and numbers."""
        return cls(
            section=Section.parse(section) if section else None,
            intensity=IntensityTransfer.parse(intensity) if intensity else IntensityTransfer(),
            mixing=Mixing.parse(mixing) if mixing else Mixing(),
            **values,  # type: ignore[arg-type]
        )

    def apply(self, scene: Scene) -> Scene:
        """The scene with this variation's section, reflectance, roughness and pose."""
        changes: dict[str, object] = {}
        if self.section is not None:
            changes["grooves"] = tuple(replace(g, shape=self.section) for g in scene.grooves)
        if self.interior_reflectance is not None:
            changes["interior_reflectance"] = float(self.interior_reflectance)
        if self.roughness_mm is not None:
            changes["roughness_m"] = self.roughness_mm * 1e-3
        panel = scene.panel
        if self.incidence_deg is not None:
            panel = replace(panel, yaw_rad=math.radians(self.incidence_deg))
        if self.range_m is not None:
            panel = replace(panel, distance_m=float(self.range_m))
        if panel != scene.panel:
            changes["panel"] = panel
            wall = scene.background_distance_m
            if wall is not None:
                wall += panel.distance_m - scene.panel.distance_m
                far_y = float(panel.corners_m()[:, 1].max())
                changes["background_distance_m"] = max(wall, far_y + _WALL_GAP_M)
        return replace(scene, **changes) if changes else scene

    def scan_options(
        self,
        pose_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
        position_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> ScanOptions:
        """The instrument's side of this variation, at a scanner pose and position."""
        return ScanOptions(
            mixing=self.mixing, intensity=self.intensity, pose_rad=pose_rad, position_m=position_m
        )

    def step_rad(self, default_mrad: float) -> float:
        return (self.step_mrad if self.step_mrad is not None else default_mrad) * 1e-3
