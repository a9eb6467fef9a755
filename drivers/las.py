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
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.loading import cloud_scan, file_time, optional_module
from crackwatch.drivers.scan import Scan


def read_las(path: Path) -> list[Scan]:
    """LAS or LAZ through laspy: one scan per point source id, ascending."""
    laspy = optional_module("laspy", path)
    try:
        las = laspy.read(os.fspath(path))
        xyz = _coordinates(las)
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
    # LAS stores integers: a point is finite wherever the header's scale and offset are
    header = las.header
    if not (np.isfinite(header.scales).all() and np.isfinite(header.offsets).all()):
        raise ScanFormatError(path, "header: non-finite scale or offset")
    time = file_time(path)
    if len(source) == 0 or source.min() == source.max():
        return [cloud_scan(xyz, intensity, time, "las", position_known=False)]
    return [
        cloud_scan(
            xyz[source == i], intensity[source == i], time, f"las:{int(i)}", position_known=False
        )
        for i in np.unique(source)
    ]


def _coordinates(las: Any) -> FloatArray:
    """(n, 3) metres: the raw integers scaled and offset straight into one array (laspy's
    `x`, `y`, `z` would each make a scaled copy first)."""
    header = las.header
    # one contiguous row an axis, given back transposed: strided writes are slower
    axes = np.empty((3, len(las.points)))
    for k, raw in enumerate((las.X, las.Y, las.Z)):
        np.multiply(raw, header.scales[k], out=axes[k])
        axes[k] += header.offsets[k]
    return axes.T
