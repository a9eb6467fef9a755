"""A scene's breaks at one time as straight segments, and the depth of their voids.

The ray caster asks two things of the breaks: which segments lie near a face point (a
broad-phase grid over the face, `slot_grid`) and how deep the deepest break's void is
there (`break_depth`). A segment carries its linear width and depth, its section
(`crackwatch.sim.sections`), the arc length at its start (jagged sections vary along the
break) and whether its ends are cut square (the break's own ends) or round (joints
between segments). Across a segment the section is read at the signed offset from the
centreline in half-widths, positive to the left of the tangent.

No ray marching, no roughness, no normals here.
"""

from __future__ import annotations

import datetime as dt
import functools
import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import BoolArray, FloatArray, IntArray
from crackwatch.sim.scene import Scene
from crackwatch.sim.sections import N_COEFFICIENTS, depth_fraction

_MAX_GRID_CELLS = 250_000


@dataclass(frozen=True, eq=False)
class Segments:
    """The breaks at one time as straight segments, each with linear width and depth."""

    start: FloatArray  # (s, 2)
    tangent: FloatArray  # (s, 2) unit
    length: FloatArray  # (s,)
    width0: FloatArray
    width1: FloatArray
    depth0: FloatArray
    depth1: FloatArray
    shape: IntArray  # section codes
    coefficients: FloatArray  # (s, N_COEFFICIENTS) section parameters
    arc0: FloatArray  # arc length of the break at the segment's start
    square_start: BoolArray  # the segment starts a break: its end is cut square
    square_end: BoolArray
    groove: IntArray

    @property
    def depth(self) -> FloatArray:
        return np.maximum(self.depth0, self.depth1)


@functools.lru_cache(maxsize=8)
def segment_table(scene: Scene, at: dt.datetime) -> Segments | None:
    """The segments of every break of `scene` at `at` (None for a scene without breaks)."""
    rows: list[tuple[float, ...]] = []
    coefficients: list[tuple[float, ...]] = []
    for k, g in enumerate(scene.grooves):
        vertices, widths, depths = g.profile_at(at)
        last = len(vertices) - 2
        arc = 0.0
        coef = g.section.coefficients()
        for i in range(len(vertices) - 1):
            step = vertices[i + 1] - vertices[i]
            length = float(np.hypot(*step))
            rows.append(
                (
                    *vertices[i],
                    *(step / length),
                    length,
                    widths[i],
                    widths[i + 1],
                    depths[i],
                    depths[i + 1],
                    g.section.code,
                    i == 0,
                    i == last,
                    k,
                    arc,
                )
            )
            coefficients.append(coef)
            arc += length
    if not rows:
        return None
    a = np.array(rows, dtype=np.float64)
    return Segments(
        start=a[:, 0:2],
        tangent=a[:, 2:4],
        length=a[:, 4],
        width0=a[:, 5],
        width1=a[:, 6],
        depth0=a[:, 7],
        depth1=a[:, 8],
        shape=a[:, 9].astype(np.intp),
        coefficients=np.array(coefficients, dtype=np.float64).reshape(-1, N_COEFFICIENTS),
        arc0=a[:, 13],
        square_start=a[:, 10] > 0.5,
        square_end=a[:, 11] > 0.5,
        groove=a[:, 12].astype(np.intp),
    )


@functools.lru_cache(maxsize=8)
def slot_grid(scene: Scene, at: dt.datetime, margin_mm: int) -> tuple[float, int, int, IntArray]:
    """A grid over the face: cell size, cells along a and b, and per cell the (cells, m)
    indices (-1 padded) of the segments whose mouth lies within `margin_mm` of it."""
    table = segment_table(scene, at)
    assert table is not None
    half = scene.face_half_m
    margin_m = margin_mm * 1e-3
    cell = max(2e-3, math.sqrt(4 * half[0] * half[1] / _MAX_GRID_CELLS))
    n_a = math.ceil(2 * half[0] / cell)
    n_b = math.ceil(2 * half[1] / cell)
    ca = (np.arange(n_a) + 0.5) * cell - half[0]
    cb = (np.arange(n_b) + 0.5) * cell - half[1]
    centres = np.stack(np.meshgrid(ca, cb, indexing="ij"), -1).reshape(-1, 2)
    reach = margin_m + cell * math.sqrt(0.5)
    near = np.zeros((table.length.size, centres.shape[0]), dtype=bool)
    for s in range(table.length.size):
        rel = centres - table.start[s]
        u = np.clip(
            rel[:, 0] * table.tangent[s, 0] + rel[:, 1] * table.tangent[s, 1], 0.0, table.length[s]
        )
        gap = np.hypot(*(rel - u[:, None] * table.tangent[s]).T)
        near[s] = gap <= 0.5 * max(table.width0[s], table.width1[s]) + reach
    count = near.sum(0)
    slots = np.full((centres.shape[0], max(int(count.max()), 1)), -1, dtype=np.intp)
    filled = np.zeros(centres.shape[0], dtype=np.intp)
    for s in range(table.length.size):
        cells = np.flatnonzero(near[s])
        slots[cells, filled[cells]] = s
        filled[cells] += 1
    return cell, n_a, n_b, slots


def break_depth(
    ab: FloatArray, slots: IntArray, table: Segments
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Depth of the deepest break at face points (n, 2) among their slot segments, the
    slot column giving it, and that segment's local full depth (for the floor test)."""
    n = ab.shape[0]
    depth, col, full = np.zeros(n), np.zeros(n, dtype=np.intp), np.zeros(n)
    # Most points have one segment near them; only those near a joint need the rest.
    several = slots[:, 1] >= 0 if slots.shape[1] > 1 else np.zeros(n, dtype=bool)
    one = np.flatnonzero(~several)
    d1, f1 = segment_depths(ab[one], slots[one, :1], table)
    depth[one], full[one] = d1[:, 0], f1[:, 0]
    many = np.flatnonzero(several)
    if many.size:
        dm, fm = segment_depths(ab[many], slots[many], table)
        cm = np.argmax(dm, axis=1)
        rows = np.arange(many.size)
        depth[many], col[many], full[many] = dm[rows, cm], cm, fm[rows, cm]
    return depth, col, full


def segment_depths(
    ab: FloatArray, slots: IntArray, table: Segments
) -> tuple[FloatArray, FloatArray]:
    """(n, m) depth of each slot segment's void at face points (n, 2), and the segment's
    full depth there."""
    valid = slots >= 0
    s = np.where(valid, slots, 0)
    rel_a = ab[:, 0, None] - table.start[s, 0]
    rel_b = ab[:, 1, None] - table.start[s, 1]
    ta, tb = table.tangent[s, 0], table.tangent[s, 1]
    length = table.length[s]
    u_raw = rel_a * ta + rel_b * tb
    u = np.clip(u_raw, 0.0, length)
    v = np.hypot(rel_a - u * ta, rel_b - u * tb)
    # Left of the tangent is positive; at a round end the offset keeps that side's sign.
    side = np.where(rel_b * ta - rel_a * tb >= 0.0, 1.0, -1.0)
    f = u / length
    half_w = 0.5 * (table.width0[s] + f * (table.width1[s] - table.width0[s]))
    full = table.depth0[s] + f * (table.depth1[s] - table.depth0[s])
    profile = depth_fraction(
        table.shape[s], table.coefficients[s], side * v / half_w, table.arc0[s] + u_raw
    )
    cut = (
        (table.square_start[s] & (u_raw < 0.0)) | (table.square_end[s] & (u_raw > length)) | ~valid
    )
    return np.where(cut, 0.0, full * profile), full
