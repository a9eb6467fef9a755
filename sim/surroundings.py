"""What a panel is mounted in: planes around it (a floor, a side wall) besides the wall behind.

A scan of a flat face alone cannot tell where the scanner stood along that face: any
shift within its plane leaves the face where it was. A real installation sees more: the
floor the panel stands over, the wall beside it, the wall behind. `Plane` is one such
infinite plane, `room` gives a panel a floor just below it and a wall just left of it
(`crackwatch.sim.moves.with_room`: a scene with them),
and `first_plane_hit` casts rays onto the planes (the nearest one in front of each ray).
The panel stays in front of every plane (checked by `check_in_front`), so a ray that meets
the panel meets it before any plane. Planes return as the background wall does (its
reflectance, `Surface.BACKGROUND`).

No ray casting of the panel here, and no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray, IntArray
from crackwatch.drivers.errors import InputError

# How far the floor and the side wall of `room` stand off the panel's box.
ROOM_GAP_M = 0.1


@dataclass(frozen=True)
class Plane:
    """The plane `normal . p = offset_m` (scene frame); the scanner's side is `< offset_m`.

    `normal` is a unit vector pointing away from the scanner's side.
    """

    normal: tuple[float, float, float]
    offset_m: float

    def __post_init__(self) -> None:
        try:
            normal = np.array([float(v) for v in self.normal])
        except (TypeError, ValueError):
            raise InputError(f"plane normal must be three numbers, got {self.normal!r}") from None
        length = float(np.linalg.norm(normal)) if normal.shape == (3,) else 0.0
        if not (math.isfinite(length) and length > 0.0):
            raise InputError(f"plane normal must be three finite numbers, not all 0: {normal}")
        if not math.isfinite(self.offset_m):
            raise InputError(f"plane offset_m must be finite, got {self.offset_m}")
        object.__setattr__(self, "normal", tuple(float(v) for v in normal / length))
        object.__setattr__(self, "offset_m", float(self.offset_m) / length)


def room(corners_m: FloatArray, gap_m: float = ROOM_GAP_M) -> tuple[Plane, ...]:
    """A floor `gap_m` below the panel box's lowest corner and a wall `gap_m` left of its
    leftmost one (`corners_m` (8, 3), scene frame)."""
    floor = Plane((0.0, 0.0, -1.0), -(float(corners_m[:, 2].min()) - gap_m))
    side = Plane((-1.0, 0.0, 0.0), -(float(corners_m[:, 0].min()) - gap_m))
    return (floor, side)


def check_in_front(planes: tuple[Plane, ...], points_m: FloatArray, what: str) -> None:
    """Refuse planes that `points_m` (n, 3) are not strictly in front of."""
    for i, plane in enumerate(planes):
        side = points_m @ np.asarray(plane.normal) - plane.offset_m
        if np.any(side >= 0.0):
            raise InputError(
                f"surroundings[{i}] (normal {plane.normal}, offset {plane.offset_m:.4f} m) "
                f"cuts or stands in front of {what}"
            )


def first_plane_hit(
    origins: FloatArray, directions: FloatArray, planes: tuple[Plane, ...]
) -> tuple[FloatArray, IntArray]:
    """Range along each ray (n,) to the nearest plane ahead of it (inf: none) and its index
    (-1: none); rays start on the scanner's side of every plane."""
    n = len(directions)
    if not planes:
        return np.full(n, np.inf), np.full(n, -1, dtype=np.intp)
    normals = np.array([p.normal for p in planes])
    offsets = np.array([p.offset_m for p in planes])
    towards = directions @ normals.T
    gap = offsets[None, :] - origins @ normals.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(towards > 0.0, gap / towards, np.inf)
    nearest = np.argmin(t, axis=1)
    t_min = t[np.arange(n), nearest]
    return t_min, np.where(np.isfinite(t_min), nearest, -1)


def incidence_cos(directions: FloatArray, planes: tuple[Plane, ...], index: IntArray) -> FloatArray:
    """|cos| of the incidence of each ray (n,) on its plane `index` (n,), 0 for none."""
    if not planes:
        return np.zeros(len(directions))
    normals = np.array([p.normal for p in planes])
    cos = np.abs(np.einsum("ij,ij->i", directions, normals[np.maximum(index, 0)]))
    return np.where(index >= 0, cos, 0.0)
