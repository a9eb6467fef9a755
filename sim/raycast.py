"""Exact ray casting from the scanner origin into a `Scene`.

The panel is a box and every groove a box cut into its face, so each ray needs only
slab intersections: the panel box first; a ray entering through the face inside a
groove's mouth travels on inside that groove's box and hits where it leaves it (floor,
side wall or end wall), which is solid wood because grooves lie inside the face and do
not overlap. Rays that miss the panel hit the background wall or return nothing.

This module is geometry only: no noise, no beam footprint (every beam is a single ray),
no mixed pixels and no intensity model.
"""

from __future__ import annotations

import datetime as dt
import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import InputError
from crackwatch.sim.scene import Scene

FloatArray = npt.NDArray[np.float64]


class Surface(enum.IntEnum):
    """What a ray hit; the values are the int8 codes of `cast`."""

    NONE = 0
    FACE = 1
    GROOVE_WALL = 2
    GROOVE_FLOOR = 3
    PANEL_SIDE = 4
    BACKGROUND = 5


# Slab axis 2 is depth in both the panel and the groove frame.
_DEPTH_AXIS = 2


@dataclass(frozen=True, eq=False)
class Hits:
    """Per-ray results of `cast_detailed`.

    Attributes:
        range_m: (n,) distance from the origin to the hit, NaN where nothing was hit.
        surface: (n,) int8 `Surface` codes.
        groove: (n,) int16 index of the groove hit (wall or floor), -1 elsewhere.
        cos_incidence: (n,) |cos| of the angle between ray and surface normal, 0 for no hit.
    """

    range_m: FloatArray
    surface: npt.NDArray[np.int8]
    groove: npt.NDArray[np.int16]
    cos_incidence: FloatArray


def cast(
    directions: npt.ArrayLike, scene: Scene, at: dt.datetime
) -> tuple[FloatArray, npt.NDArray[np.int8]]:
    """Range (metres, NaN for no return) and `Surface` code of each ray from the origin.

    `directions` is (n, 3), any non-zero length (normalized here); groove widths are
    taken at time `at`.
    """
    hits = cast_detailed(directions, scene, at)
    return hits.range_m, hits.surface


def cast_detailed(directions: npt.ArrayLike, scene: Scene, at: dt.datetime) -> Hits:
    """`cast` plus the groove index and the incidence of each hit."""
    d = _unit_directions(directions)
    n_rays = d.shape[0]
    scene.validate_at(at)
    panel, frame = scene.panel, scene.frame

    range_m = np.full(n_rays, np.nan)
    surface = np.zeros(n_rays, dtype=np.int8)
    groove_index = np.full(n_rays, -1, dtype=np.int16)
    cos_inc = np.zeros(n_rays)

    rotation = frame.rotation
    o_p = rotation @ (-frame.origin_m)
    d_p = d @ rotation.T
    half_a, half_b = panel.width_m / 2.0, panel.height_m / 2.0
    lo = np.array([-half_a, -half_b, 0.0])
    hi = np.array([half_a, half_b, panel.thickness_m])
    t_in, t_out, axis_in, _ = _slab(o_p, d_p, lo, hi)
    on_panel = (t_in <= t_out) & (t_out > 0.0)

    side = on_panel & (axis_in != _DEPTH_AXIS)
    face = np.flatnonzero(on_panel & (axis_in == _DEPTH_AXIS))
    range_m[on_panel] = t_in[on_panel]
    surface[side] = Surface.PANEL_SIDE
    surface[face] = Surface.FACE
    cos_inc[on_panel] = np.abs(np.take_along_axis(d_p[on_panel], axis_in[on_panel, None], 1)[:, 0])

    face_ab = o_p[:2] + t_in[face, None] * d_p[face, :2]
    for k, (g, width_m) in enumerate(zip(scene.grooves, scene.widths_at(at), strict=True)):
        start = np.array(g.start_m)
        along = (np.array(g.end_m) - start) / g.length_m
        # Rows map panel-frame vectors to (u along, v across, depth) of the groove.
        to_groove = np.array([[along[0], along[1], 0.0], [-along[1], along[0], 0.0], [0, 0, 1]])
        uv = (face_ab - start) @ to_groove[:2, :2].T
        mouth = (uv[:, 0] >= 0.0) & (uv[:, 0] <= g.length_m) & (np.abs(uv[:, 1]) <= width_m / 2)
        rays = face[mouth]
        if rays.size == 0:
            continue
        o_g = to_groove @ (o_p - np.array([start[0], start[1], 0.0]))
        d_g = d_p[rays] @ to_groove.T
        g_lo = np.array([0.0, -width_m / 2, 0.0])
        g_hi = np.array([g.length_m, width_m / 2, g.depth_m])
        _, t_exit, _, axis_out = _slab(o_g, d_g, g_lo, g_hi)
        range_m[rays] = t_exit
        surface[rays] = np.where(
            axis_out == _DEPTH_AXIS, Surface.GROOVE_FLOOR, Surface.GROOVE_WALL
        ).astype(np.int8)
        groove_index[rays] = k
        cos_inc[rays] = np.abs(np.take_along_axis(d_g, axis_out[:, None], 1)[:, 0])

    if scene.background_distance_m is not None:
        wall = ~on_panel & (d[:, 1] > 0.0)
        range_m[wall] = scene.background_distance_m / d[wall, 1]
        surface[wall] = Surface.BACKGROUND
        cos_inc[wall] = d[wall, 1]
    return Hits(range_m=range_m, surface=surface, groove=groove_index, cos_incidence=cos_inc)


def _unit_directions(directions: npt.ArrayLike) -> FloatArray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise InputError(f"directions must be (n, 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(norm) & (norm > 0.0)):
        raise InputError("directions must be finite and non-zero")
    return d / norm[:, None]


def _slab(
    origin: FloatArray, d: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Entry and exit parameters of rays `origin + t d` through the box [lo, hi], with the
    axis of the entry and exit slabs; entry > exit means a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / d
        t2 = (hi - origin) / d
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    # A ray parallel to a slab is inside it for all t or for none.
    parallel = d == 0.0
    inside = (origin >= lo) & (origin <= hi)
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), t_near)
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), t_far)
    axis_in = np.argmax(t_near, axis=1)
    axis_out = np.argmin(t_far, axis=1)
    t_in = np.take_along_axis(t_near, axis_in[:, None], 1)[:, 0]
    t_out = np.take_along_axis(t_far, axis_out[:, None], 1)[:, 0]
    return t_in, t_out, axis_in, axis_out
