"""A scanner that moves between scans: a jump (bumped, taken down and put back) and a drift.

`ScannerMove` says how the scanner's pose goes through a series: before scan
`jump_after` (0-based: the jump is between scans jump_after - 1 and jump_after) it turns
by `jump_mrad` about an axis and shifts by `jump_mm` along a direction, both drawn once
from the seed; between every two scans it also drifts, a random walk whose steps turn
by `drift_mrad` and shift by `drift_mm` in directions drawn afresh for each step. The
first scan is at the nominal pose. `pose(index, seed)` gives the scanner's rotation
vector (radians) and origin (metres) in the scene's frame for scan `index`.

`with_room` gives a scene the surroundings (`crackwatch.sim.surroundings.room`) that fix
a moved scanner's pose.

Not modelled: a move within a scan, a scanner that comes back to where it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from crackwatch.drivers.errors import InputError
from crackwatch.sim.scene import Scene
from crackwatch.sim.surroundings import ROOM_GAP_M, room

# Beyond these the scanner is not at "its" station any more (and the simulator's pose
# limits, 50 mrad and 0.2 m, hold over a long drift).
MAX_JUMP_MRAD = 20.0
MAX_JUMP_MM = 50.0
MAX_DRIFT_MRAD = 1.0
MAX_DRIFT_MM = 2.0
_JUMP_STREAM = 0x6A756D70
_DRIFT_STREAM = 0x64726674

Pose = tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class ScannerMove:
    """How the scanner moves through a series (module docstring)."""

    jump_after: int | None = None
    jump_mrad: float = 0.0
    jump_mm: float = 0.0
    drift_mrad: float = 0.0
    drift_mm: float = 0.0

    def __post_init__(self) -> None:
        after = self.jump_after
        if after is not None and (isinstance(after, bool) or not isinstance(after, int)):
            raise InputError(f"move jump_after must be an integer, got {after!r}")
        if after is not None and after < 1:
            raise InputError(f"move jump_after must be 1 or more (scan 0 is nominal), got {after}")
        for name, high in (
            ("jump_mrad", MAX_JUMP_MRAD),
            ("jump_mm", MAX_JUMP_MM),
            ("drift_mrad", MAX_DRIFT_MRAD),
            ("drift_mm", MAX_DRIFT_MM),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"move {name} must be a number, got {value!r}")
            if not (math.isfinite(value) and 0.0 <= value <= high):
                raise InputError(f"move {name} must be in [0, {high:g}], got {value}")
        if after is None and (self.jump_mrad or self.jump_mm):
            raise InputError("move jump_mrad and jump_mm need jump_after (the scan it is before)")

    @property
    def still(self) -> bool:
        return not (self.jump_mrad or self.jump_mm or self.drift_mrad or self.drift_mm)

    def pose(self, index: int, seed: int) -> Pose:
        """(rotation vector rad, origin m) of the scanner at scan `index`, scene frame."""
        rotation = Rotation.identity()
        origin = np.zeros(3)
        for step in range(1, index + 1):
            if self.drift_mrad or self.drift_mm:
                turn, shift = _random_step(
                    np.random.default_rng([seed, step, _DRIFT_STREAM]),
                    self.drift_mrad,
                    self.drift_mm,
                )
                rotation, origin = turn * rotation, origin + shift
            if step == self.jump_after:
                turn, shift = _random_step(
                    np.random.default_rng([seed, _JUMP_STREAM]), self.jump_mrad, self.jump_mm
                )
                rotation, origin = turn * rotation, origin + shift
        rotvec = rotation.as_rotvec()
        return (
            (float(rotvec[0]), float(rotvec[1]), float(rotvec[2])),
            (float(origin[0]), float(origin[1]), float(origin[2])),
        )


def _random_step(rng: np.random.Generator, mrad: float, mm: float) -> tuple[Rotation, np.ndarray]:
    """A turn by `mrad` about a random axis and a shift by `mm` along a random direction."""
    axis, direction = rng.standard_normal((2, 3))
    axis /= np.linalg.norm(axis)
    direction /= np.linalg.norm(direction)
    return Rotation.from_rotvec(axis * mrad * 1e-3), direction * mm * 1e-3


def with_room(scene: Scene, gap_m: float = ROOM_GAP_M) -> Scene:
    """`scene` with the `room` of its panel added to its surroundings."""
    planes = room(scene.panel.corners_m(), gap_m)
    return replace(scene, surroundings=(*scene.surroundings, *planes))
