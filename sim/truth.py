"""Ground truth of a simulated scan: each break as it is at scan time, and the mixed pixels.

Measurements are compared against this. A break's centreline is the part of its polyline
that lies on the face, sampled at most `SAMPLE_SPACING_M` apart along its length, in the
scanner frame, on the face (the break's mouth) like the centreline of the result JSON,
with the true width and depth at each sample. `width_m` is the length-weighted median of
that width profile (the nominal width for a break of constant width), `depth_m` its
largest depth, `length_m` the centreline length on the face, `shape` the section's kind
and `section` its kind with parameters. The mixed-pixel mask has one
flag per beam of the scan grid (True: a valid point whose footprint straddled surfaces);
the JSON stores it run-length encoded in row-major order.

This module holds data and its JSON; it does no ray casting.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import InputError
from crackwatch.sim.scene import Scene, clip_to_face

SAMPLE_SPACING_M = 1e-3


@dataclass(frozen=True, eq=False)
class GrooveTruth:
    """One break at scan time; points (3,) or (k, 3) metres in the scanner frame, on the
    face; profiles (k,) metres, one per centreline sample."""

    index: int
    start_m: FloatArray
    end_m: FloatArray
    width_m: float
    depth_m: float
    length_m: float
    shape: str = "rect"
    parent: int | None = None
    section: dict[str, Any] | None = None
    centerline_m: FloatArray | None = None
    arc_m: FloatArray | None = None
    width_profile_m: FloatArray | None = None
    depth_profile_m: FloatArray | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "index": self.index,
            "start_m": self.start_m.tolist(),
            "end_m": self.end_m.tolist(),
            "width_m": self.width_m,
            "depth_m": self.depth_m,
            "length_m": self.length_m,
            "shape": self.shape,
            "section": self.section,
            "parent": self.parent,
        }
        for name in ("centerline_m", "arc_m", "width_profile_m", "depth_profile_m"):
            value = getattr(self, name)
            out[name] = None if value is None else value.tolist()
        return out


@dataclass(frozen=True, eq=False)
class Truth:
    """The breaks of a scene at `time`, the panel's face plane (point and normal toward
    the scanner, scanner frame) as the reference surface, and the mixed-pixel mask
    (rows, columns) of the scan (None for truth without a scan)."""

    time: dt.datetime
    grooves: tuple[GrooveTruth, ...]
    face_center_m: FloatArray
    face_normal: FloatArray
    mixed: BoolArray | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "time": self.time.isoformat(),
            "face_center_m": self.face_center_m.tolist(),
            "face_normal": self.face_normal.tolist(),
            "grooves": [g.to_json() for g in self.grooves],
        }
        if self.mixed is not None:
            out["mixed_pixels"] = {
                "shape": list(self.mixed.shape),
                "order": "row-major",
                "count": int(self.mixed.sum()),
                "runs": run_length(self.mixed.ravel()),
            }
        return out


def run_length(flags: BoolArray) -> list[list[int]]:
    """[start, length] of every run of True in a 1D bool array."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    starts, stops = edges[::2], edges[1::2]
    return [[int(a), int(b - a)] for a, b in zip(starts, stops, strict=True)]


def mask_from_runs(runs: list[list[int]], shape: tuple[int, int]) -> BoolArray:
    """The (rows, columns) mask back from `run_length` runs."""
    flags = np.zeros(shape[0] * shape[1], dtype=bool)
    for start, length in runs:
        flags[start : start + length] = True
    return flags.reshape(shape)


def truth_at(scene: Scene, at: dt.datetime) -> Truth:
    """The truth of `scene` at time `at` (without a mixed-pixel mask)."""
    frame = scene.frame
    grooves = []
    for i, g in enumerate(scene.grooves):
        vertices, widths, depths = g.profile_at(at)
        ab, arc, w, d = _sample_on_face(vertices, widths, depths, scene.face_half_m)
        centreline = frame.to_scanner(ab[:, 0], ab[:, 1])
        grooves.append(
            GrooveTruth(
                index=i,
                start_m=centreline[0],
                end_m=centreline[-1],
                width_m=_weighted_median(w, arc),
                depth_m=float(d.max()),
                length_m=float(arc[-1]),
                shape=g.section.kind,
                parent=g.parent,
                section=g.section.to_json(),
                centerline_m=centreline,
                arc_m=arc,
                width_profile_m=w,
                depth_profile_m=d,
            )
        )
    return Truth(
        time=at.astimezone(dt.UTC),
        grooves=tuple(grooves),
        face_center_m=frame.origin_m.copy(),
        face_normal=frame.n.copy(),
    )


def _sample_on_face(
    vertices: FloatArray, widths: FloatArray, depths: FloatArray, half: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Samples (k, 2) of the polyline's parts on the face, their arc length along those
    parts (k,), and the width and depth interpolated at each."""
    steps = np.diff(vertices, axis=0)
    seg_length = np.hypot(steps[:, 0], steps[:, 1])
    cumulative = np.concatenate([[0.0], np.cumsum(seg_length)])
    u_parts, seg_parts = [], []
    for i, u0, u1 in clip_to_face(vertices, half):
        n = max(2, math.ceil((u1 - u0) * seg_length[i] / SAMPLE_SPACING_M) + 1)
        u = np.linspace(u0, u1, n)
        # A piece that continues the previous one would repeat the shared vertex.
        if seg_parts and seg_parts[-1][-1] == i - 1 and u0 == 0.0 and u_parts[-1][-1] == 1.0:
            u = u[1:]
        u_parts.append(u)
        seg_parts.append(np.full(u.size, i))
    u_all, seg = np.concatenate(u_parts), np.concatenate(seg_parts)
    ab = vertices[seg] + u_all[:, None] * steps[seg]
    s = cumulative[seg] + u_all * seg_length[seg]
    gaps = np.hypot(*np.diff(ab, axis=0).T)
    # Parts of a break that leaves the face and comes back: the gap between them is not
    # break length on the face.
    jumps = np.diff(s) > gaps + 1e-12
    arc = np.concatenate([[0.0], np.cumsum(np.where(jumps, 0.0, gaps))])
    return ab, arc, np.interp(s, cumulative, widths), np.interp(s, cumulative, depths)


def _weighted_median(values: FloatArray, arc: FloatArray) -> float:
    """Median of `values` sampled along `arc`, each weighted by the length it stands for."""
    if values.size == 1 or np.ptp(values) == 0.0:
        return float(values[0])
    weight = np.gradient(arc)
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weight[order])
    return float(values[order][np.searchsorted(cumulative, cumulative[-1] / 2.0)])


def write_truth(path: str | Path, truth: Truth) -> None:
    """Write `truth` as JSON atomically (temp file beside it, fsync, rename)."""
    try:
        atomic_write_text(path, json.dumps(truth.to_json(), indent=2) + "\n")
    except OSError as e:
        raise InputError(f"{path}: cannot write truth: {e.strerror}") from None
