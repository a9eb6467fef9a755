"""Plane polyline geometry for scene validation: clipping to the face, distances, overlap.

Small loops over a scene's few centreline segments (validation, not a hot path). No
scene types here: arrays in face coordinates (a, b), metres.
"""

from __future__ import annotations

import itertools

import numpy as np

from crackwatch.drivers.arrays import FloatArray


def clip_to_face(vertices_m: FloatArray, half_m: FloatArray) -> list[tuple[int, float, float]]:
    """The parts of a polyline (k, 2) on the face |a|, |b| <= half, as (segment, u0, u1):
    segment i from vertex i to i + 1 lies on the face for parameters u0 < u <= u1 in [0, 1]."""
    pieces = []
    for i, (p, q) in enumerate(itertools.pairwise(vertices_m)):
        d = q - p
        lo, hi = 0.0, 1.0
        for axis in (0, 1):
            if d[axis] == 0.0:
                if abs(p[axis]) > half_m[axis]:
                    lo, hi = 1.0, 0.0
                continue
            t1 = (-half_m[axis] - p[axis]) / d[axis]
            t2 = (half_m[axis] - p[axis]) / d[axis]
            lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        if hi > lo:
            pieces.append((i, float(lo), float(hi)))
    return pieces


def distance_to_polyline(
    point: FloatArray, vertices: FloatArray, widths: FloatArray
) -> tuple[float, float]:
    """Distance from `point` to the polyline and the interpolated width at the nearest point."""
    p, q = vertices[:-1], vertices[1:]
    d = q - p
    u = np.clip(np.einsum("ij,ij->i", point - p, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    gaps = np.linalg.norm(p + u[:, None] * d - point, axis=1)
    k = int(np.argmin(gaps))
    return float(gaps[k]), float(widths[k] + u[k] * (widths[k + 1] - widths[k]))


def segment_distance(p0: FloatArray, p1: FloatArray, q0: FloatArray, q1: FloatArray) -> float:
    """Smallest distance between two segments in the plane (0 where they cross)."""

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    if (cross(p0, p1, q0) * cross(p0, p1, q1) < 0.0) and (
        cross(q0, q1, p0) * cross(q0, q1, p1) < 0.0
    ):
        return 0.0

    def to_segment(x: FloatArray, a: FloatArray, b: FloatArray) -> float:
        ab = b - a
        u = min(max(float((x - a) @ ab / (ab @ ab)), 0.0), 1.0)
        return float(np.linalg.norm(a + u * ab - x))

    return min(
        to_segment(p0, q0, q1),
        to_segment(p1, q0, q1),
        to_segment(q0, p0, p1),
        to_segment(q1, p0, p1),
    )


def polylines_overlap(
    first: tuple[FloatArray, FloatArray], second: tuple[FloatArray, FloatArray]
) -> bool:
    """Whether two breaks' mouths may overlap: some pair of segments closer than the sum of
    their largest half-widths (conservative at square ends); touching does not overlap."""
    (pv, pw), (qv, qw) = first, second
    for i in range(len(pv) - 1):
        for j in range(len(qv) - 1):
            reach = (max(pw[i], pw[i + 1]) + max(qw[j], qw[j + 1])) / 2.0
            if segment_distance(pv[i], pv[i + 1], qv[j], qv[j + 1]) < reach:
                return True
    return False
