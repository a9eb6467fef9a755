"""Ground truth of a simulated scan: where each groove is and how wide it is at scan time.

Measurements are compared against this. The centreline endpoints lie on the panel's
face (the groove's mouth), in the scanner frame, like the centreline of the result JSON.
This module holds data and its JSON; it does no ray casting.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import InputError
from crackwatch.sim.scene import Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class GrooveTruth:
    """One groove at scan time; endpoints (3,) metres in the scanner frame, on the face."""

    index: int
    start_m: FloatArray
    end_m: FloatArray
    width_m: float
    depth_m: float
    length_m: float

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "start_m": self.start_m.tolist(),
            "end_m": self.end_m.tolist(),
            "width_m": self.width_m,
            "depth_m": self.depth_m,
            "length_m": self.length_m,
        }


@dataclass(frozen=True, eq=False)
class Truth:
    """The grooves of a scene at `time`, and the panel's face plane (point and normal
    toward the scanner, scanner frame) as the reference surface."""

    time: dt.datetime
    grooves: tuple[GrooveTruth, ...]
    face_center_m: FloatArray
    face_normal: FloatArray

    def to_json(self) -> dict[str, Any]:
        return {
            "time": self.time.isoformat(),
            "face_center_m": self.face_center_m.tolist(),
            "face_normal": self.face_normal.tolist(),
            "grooves": [g.to_json() for g in self.grooves],
        }


def truth_at(scene: Scene, at: dt.datetime) -> Truth:
    """The truth of `scene` at time `at`."""
    frame = scene.frame
    grooves = tuple(
        GrooveTruth(
            index=i,
            start_m=frame.to_scanner(*g.start_m),
            end_m=frame.to_scanner(*g.end_m),
            width_m=g.width_at(at),
            depth_m=g.depth_m,
            length_m=g.length_m,
        )
        for i, g in enumerate(scene.grooves)
    )
    return Truth(
        time=at.astimezone(dt.UTC),
        grooves=grooves,
        face_center_m=frame.origin_m.copy(),
        face_normal=frame.n.copy(),
    )


def write_truth(path: str | Path, truth: Truth) -> None:
    """Write `truth` as JSON atomically (temp file beside it, fsync, rename)."""
    try:
        atomic_write_text(path, json.dumps(truth.to_json(), indent=2) + "\n")
    except OSError as e:
        raise InputError(f"{path}: cannot write truth: {e.strerror}") from None
