"""ASTM E57 files through pye57 (libE57Format): every scan of a file as a `Scan`.

- Coordinates: cartesian (`cartesianX/Y/Z`) where the file has them, else spherical
  (`sphericalRange`, `sphericalAzimuth`, `sphericalElevation`, radians), converted to
  cartesian in the scan's own frame. The matching invalid-state field marks missing
  returns (0 is a point; 1, a direction only, and 2 are not).
- Organized where the file has `rowIndex` and `columnIndex`: the grid is rebuilt from
  them and the angular step estimated from the beams as for PTX; otherwise a one-row
  cloud.
- The pose is the scan's rotation and translation (scan frame to file frame); the points
  stay in the scan's frame, where the scanner stands at the origin.
- Point fields crackwatch does not use are skipped, including extensions libE57Format
  cannot map (CloudCompare's normals, `nor:normalX/Y/Z`).
- Intensity is kept on the file's scale (0 where the file has none); the time is the
  file's modification time.

Every flaw raises `ScanFormatError` naming the file and the scan (and point); a file is
read whole or not at all. Not here: writing E57, images, E57 files larger than memory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.loading import cloud_scan, file_time, optional_module
from crackwatch.drivers.ptx import estimate_step_rad
from crackwatch.drivers.scan import Scan, ScanSettings

_CARTESIAN = ("cartesianX", "cartesianY", "cartesianZ")
_SPHERICAL = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")


def read_e57(path: Path) -> list[Scan]:
    """Every scan of an E57 file, in the scanner's frame with its pose; needs pye57."""
    pye57 = optional_module("pye57", path)
    try:
        e57 = pye57.E57(os.fspath(path))
    except Exception as exc:  # libE57Format's errors carry no common base
        raise ScanFormatError(path, f"E57 cannot be opened: {exc}") from None
    try:
        if e57.scan_count == 0:
            raise ScanFormatError(path, "E57 file holds no scans")
        return [_e57_scan(path, e57, i) for i in range(e57.scan_count)]
    finally:
        e57.close()


def _e57_scan(path: Path, e57: Any, index: int) -> Scan:
    where = f"scan {index + 1}"
    try:
        header = e57.get_header(index)
        raw = e57.read_scan_raw(index, ignore_unsupported_fields=True)
        pose = np.eye(4)
        pose[:3, :3] = header.rotation_matrix
        pose[:3, 3] = header.translation
    except Exception as exc:
        raise ScanFormatError(path, f"{where}: cannot be read: {exc}") from None
    xyz, present = _coordinates(path, raw, where)
    n = len(xyz)
    intensity = np.asarray(raw.get("intensity", np.zeros(n)), dtype=np.float64)
    time = file_time(path)
    if "rowIndex" not in raw or "columnIndex" not in raw:
        return cloud_scan(
            xyz[present], intensity[present], time, "e57", pose, position_known=header.has_pose()
        )
    row = np.asarray(raw["rowIndex"], dtype=np.int64)
    col = np.asarray(raw["columnIndex"], dtype=np.int64)
    if n and (row.min() < 0 or col.min() < 0):
        raise ScanFormatError(path, f"{where}: negative row or column index")
    shape = (int(row.max()) + 1, int(col.max()) + 1) if n else (1, 1)
    cell = row * shape[1] + col
    if len(np.unique(cell[present])) < int(present.sum()):
        raise ScanFormatError(path, f"{where}: two points share one row and column index")
    grid = np.full((*shape, 3), np.nan)
    grid_intensity = np.zeros(shape)
    valid = np.zeros(shape, dtype=bool)
    grid[row[present], col[present]] = xyz[present]
    grid_intensity[row, col] = intensity
    valid[row[present], col[present]] = True
    origin = np.zeros(3)
    settings = ScanSettings(step_rad=estimate_step_rad(grid, valid, origin), scanner="e57")
    return Scan(grid, grid_intensity, valid, pose, time, settings)


def _coordinates(path: Path, raw: dict[str, Any], where: str) -> tuple[FloatArray, BoolArray]:
    """(n, 3) cartesian points in the scan's frame and (n,) which of them are returns."""
    if all(k in raw for k in _CARTESIAN):
        xyz = np.stack([np.asarray(raw[k], dtype=np.float64) for k in _CARTESIAN], axis=-1)
        state = raw.get("cartesianInvalidState")
    elif all(k in raw for k in _SPHERICAL):
        r, azimuth, elevation = (np.asarray(raw[k], dtype=np.float64) for k in _SPHERICAL)
        flat = r * np.cos(elevation)
        xyz = np.column_stack(
            [flat * np.cos(azimuth), flat * np.sin(azimuth), r * np.sin(elevation)]
        )
        state = raw.get("sphericalInvalidState")
    else:
        fields = ", ".join(sorted(raw)) or "none"
        raise ScanFormatError(
            path,
            f"{where}: no cartesian ({'/'.join(_CARTESIAN)}) or spherical "
            f"({'/'.join(_SPHERICAL)}) coordinates; its point fields: {fields}",
        )
    present = np.ones(len(xyz), dtype=bool) if state is None else np.asarray(state) == 0
    bad = present & ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise ScanFormatError(path, f"{where}, point {int(np.argmax(bad))}: non-finite coordinate")
    return xyz, present
