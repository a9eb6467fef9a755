"""ASPRS LAS and LAZ files through laspy (LAZ also needs lazrs or laszip).

A LAS file is an unorganized cloud with no scanner position. Its points keep the file's
frame (georeferenced coordinates included, offset and scale applied by laspy); intensity
is scaled from 16 bits to 0..1; the time is the file's modification time.

A cloud merged from several stations says which point came from which through its point
source ids: a file with more than one id becomes one scan per id, in ascending id order
(`settings.scanner` is "las:ID"), so that each is measured from its own station. Every flaw
raises `ScanFormatError` naming the file (and point); a file is read whole or not at all.

An uncompressed file's point records are mapped, not copied: only the fields a scan keeps
(coordinates, intensity, point source id) are read from them, straight into the arrays of
the scan. A compressed (LAZ) file goes through laspy's decompression.

Not here: writing, waveforms, files larger than memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.loading import cloud_scan, file_time, optional_module
from crackwatch.drivers.scan import Scan


@dataclass(frozen=True)
class Fields:
    """What a scan keeps of a LAS file's points: raw integer coordinates (3 arrays of n),
    scale and offset (3,), 16-bit intensity and point source id (n,)."""

    raw: tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32]]
    scales: FloatArray
    offsets: FloatArray
    intensity: npt.NDArray[np.uint16]
    source: npt.NDArray[np.uint16]


def read_las(path: Path) -> list[Scan]:
    """LAS or LAZ through laspy: one scan per point source id, ascending."""
    laspy = optional_module("laspy", path)
    try:
        fields = _fields(laspy, path)
    except ScanFormatError:
        raise
    except Exception as exc:  # laspy and its LAZ backends raise many kinds
        raise ScanFormatError(path, f"LAS cannot be read: {exc}") from None
    if len(fields.source) == 0:
        raise ScanFormatError(path, "LAS file holds no points")
    # LAS stores integers: a point is finite wherever the header's scale and offset are
    if not (np.isfinite(fields.scales).all() and np.isfinite(fields.offsets).all()):
        raise ScanFormatError(path, "header: non-finite scale or offset")
    xyz = coordinates(fields)
    intensity = fields.intensity / 65535.0
    time = file_time(path)
    source = fields.source
    if source.min() == source.max():
        return [cloud_scan(xyz, intensity, time, "las", position_known=False)]
    return [
        cloud_scan(
            xyz[source == i], intensity[source == i], time, f"las:{int(i)}", position_known=False
        )
        for i in np.unique(source)
    ]


def _fields(laspy: Any, path: Path) -> Fields:
    """The kept fields, mapped from an uncompressed file, decompressed from a LAZ one."""
    with laspy.open(os.fspath(path)) as reader:
        header = reader.header
        declared = int(header.point_count)
        if header.are_points_compressed:
            points = reader.read().points
            if len(points) != declared:
                raise ScanFormatError(
                    path, f"header declares {declared} points, but {len(points)} could be read"
                )
            return Fields(
                (points.X, points.Y, points.Z),
                np.asarray(header.scales, dtype=np.float64),
                np.asarray(header.offsets, dtype=np.float64),
                np.asarray(points.intensity),
                np.asarray(points.point_source_id),
            )
        dtype = header.point_format.dtype()
        offset = int(header.offset_to_point_data)
        scales = np.asarray(header.scales, dtype=np.float64)
        offsets = np.asarray(header.offsets, dtype=np.float64)
    held = max(path.stat().st_size - offset, 0) // dtype.itemsize
    if held < declared:
        raise ScanFormatError(path, f"header declares {declared} points, but {held} could be read")
    if declared == 0:
        empty = np.zeros(0, dtype=np.int32)
        return Fields(
            (empty, empty, empty), scales, offsets, np.zeros(0, np.uint16), np.zeros(0, np.uint16)
        )
    records = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(declared,))
    return Fields(
        (records["X"], records["Y"], records["Z"]),
        scales,
        offsets,
        np.asarray(records["intensity"]),
        np.asarray(records["point_source_id"]),
    )


def coordinates(fields: Fields) -> FloatArray:
    """(n, 3) metres: the raw integers scaled and offset straight into one array (laspy's
    `x`, `y`, `z` would each make a scaled copy first)."""
    n = len(fields.source)
    # one contiguous row an axis, given back transposed: strided writes are slower
    axes = np.empty((3, n))
    for k, raw in enumerate(fields.raw):
        np.multiply(raw, fields.scales[k], out=axes[k])
        axes[k] += fields.offsets[k]
    return axes.T
