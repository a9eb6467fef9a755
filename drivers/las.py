"""ASPRS LAS and LAZ files through laspy (LAZ also needs lazrs or laszip).

A LAS file is an unorganized cloud with no scanner position. Its points keep the file's
frame (georeferenced coordinates included, offset and scale applied by laspy); intensity
is scaled from 16 bits to 0..1; the time is the file's modification time.

A cloud merged from several stations says which point came from which through its point
source ids: a file with more than one id becomes one scan per id, in ascending id order
(`settings.scanner` is "las:ID"), so that each is measured from its own station. Every flaw
raises `ScanFormatError` naming the file (and point); a file is read whole or not at all.

Not here: writing, waveforms, files larger than memory.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.loading import cloud_scan, file_time, optional_module
from crackwatch.drivers.scan import Scan


def read_las(path: Path) -> list[Scan]:
    """LAS or LAZ through laspy: one scan per point source id, ascending."""
    laspy = optional_module("laspy", path)
    try:
        las = laspy.read(os.fspath(path))
        xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=-1)
        intensity = np.asarray(las.intensity, dtype=np.float64) / 65535.0
        source = np.asarray(las.point_source_id)
    except Exception as exc:  # laspy and its LAZ backends raise many kinds
        raise ScanFormatError(path, f"LAS cannot be read: {exc}") from None
    declared = int(las.header.point_count)
    if len(xyz) != declared:
        raise ScanFormatError(
            path, f"header declares {declared} points, but {len(xyz)} could be read"
        )
    if len(xyz) == 0:
        raise ScanFormatError(path, "LAS file holds no points")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise ScanFormatError(path, f"point {int(np.argmax(bad))}: non-finite coordinate")
    time = file_time(path)
    ids = np.unique(source)
    if len(ids) == 1:
        return [cloud_scan(xyz, intensity, time, "las", position_known=False)]
    return [
        cloud_scan(
            xyz[source == i], intensity[source == i], time, f"las:{int(i)}", position_known=False
        )
        for i in ids
    ]
