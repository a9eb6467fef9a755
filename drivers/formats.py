"""Scan files of every supported format behind one reader: `read_scan(path) -> list[Scan]`.

The suffix picks the reader:

- `.ptx`: Leica PTX (crackwatch.drivers.ptx), organized, one or more scans;
- `.xyz`, `.txt`, `.asc`: plain text, `x y z [intensity] [r g b]` per line (3, 4, 6 or 7
  numbers; `#` starts a comment);
- `.pts`: Leica PTS, a point count line and then `x y z intensity [r g b]` lines;
- `.ply`: PLY (ASCII or binary) through trimesh; an `intensity` (or `scalar_intensity`)
  vertex property is kept;
- `.e57`: ASTM E57 through pye57, every scan of the file, organized where the file has
  row and column indices; optional, needs `pip install pye57`;
- `.las`, `.laz`: ASPRS LAS through laspy (LAZ also needs lazrs); optional.

Optional libraries are looked up when a file needs them, so importing this module never
fails. Unorganized clouds (XYZ, PTS, PLY, LAS, E57 without indices) become a one-row
grid; intensity is kept on the file's own scale (0 where the file has none); the time is
the file's modification time. Every flaw raises `ScanFormatError` naming the file and,
for a text format, the 1-based line (for a binary one, the scan or point); a file is read
whole or not at all.

Not here: writing (PTX only, in ptx.py), streaming of files larger than memory.
"""

from __future__ import annotations

import datetime as dt
import importlib
import io
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.ptx import NUMBER_TOKEN, read_ptx_scans, show_token
from crackwatch.drivers.scan import FloatArray, Scan, ScanSettings

Reader = Callable[[Path], list[Scan]]

# What numpy.loadtxt accepts as a float; the diagnosis must agree with the fast path.
_XYZ_WIDTHS = (3, 4, 6, 7)
_PTS_WIDTHS = (4, 7)
_INTENSITY_NAMES = ("intensity", "scalar_intensity", "scalar_Intensity", "reflectance")


def read_scan(path: str | Path) -> list[Scan]:
    """Every scan in the file at `path`, by its suffix; ScanFormatError on any flaw."""
    path = Path(path)
    suffix = path.suffix.lower()
    reader = READERS.get(suffix)
    if reader is None:
        raise ScanFormatError(
            path, f"unknown scan file type {suffix or '(none)'!r}; known: {', '.join(READERS)}"
        )
    try:
        return reader(path)
    except OSError as exc:
        raise ScanFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None


def available_suffixes() -> list[str]:
    """The suffixes whose reader can run here (optional libraries installed)."""
    return [s for s in READERS if _OPTIONAL.get(s) is None or _has(_OPTIONAL[s])]


# --------------------------------------------------------------------------- text tables


def _mtime(path: Path) -> dt.datetime:
    return dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC)


def _table(path: Path, data: bytes, widths: tuple[int, ...], skip_lines: int) -> FloatArray:
    """The numbers of the text lines after `skip_lines`, each line of one allowed width.

    numpy.loadtxt reads it; only when that fails, or finds a NaN, does a line-by-line
    pass run to name the flawed line.
    """
    parts = data.split(b"\n", skip_lines)
    body = parts[skip_lines] if len(parts) > skip_lines else b""
    if not body.strip():
        raise _diagnose(path, data, widths, skip_lines)
    try:
        with warnings.catch_warnings():  # a comments-only file is diagnosed below
            warnings.simplefilter("ignore", UserWarning)
            values = np.loadtxt(
                io.BytesIO(body), dtype=np.float64, comments="#", ndmin=2, encoding="latin1"
            )
    except ValueError:
        values = None
    if (
        values is not None
        and values.shape[0] > 0
        and values.shape[1] in widths
        and np.isfinite(values).all()
    ):
        return values
    raise _diagnose(path, data, widths, skip_lines)


def _diagnose(path: Path, data: bytes, widths: tuple[int, ...], skip_lines: int) -> ScanFormatError:
    """The error for the first bad line: the slow, error-only path."""
    if b"\r" in data.replace(b"\r\n", b""):
        line = data[: data.replace(b"\r\n", b"\n\n").find(b"\r")].count(b"\n") + 1
        return ScanFormatError(path, "carriage return inside a line (CR without LF)", line=line)
    first_width: tuple[int, int] | None = None
    lines = data.split(b"\n")
    for number, raw in enumerate(lines[skip_lines:], start=skip_lines + 1):
        tokens = raw.split(b"#", 1)[0].split()
        if not tokens:
            continue
        if len(tokens) not in widths:
            allowed = ", ".join(map(str, widths))
            return ScanFormatError(
                path, f"expected {allowed} numbers per point, got {len(tokens)}", line=number
            )
        if first_width is None:
            first_width = (len(tokens), number)
        elif len(tokens) != first_width[0]:
            return ScanFormatError(
                path,
                f"mixed column counts: {len(tokens)} numbers here, {first_width[0]} on line "
                f"{first_width[1]}",
                line=number,
            )
        for token in tokens:
            if not NUMBER_TOKEN.fullmatch(token):
                return ScanFormatError(path, f"not a number: {_show(token)}", line=number)
        if not np.isfinite([float(t) for t in tokens]).all():
            return ScanFormatError(path, "non-finite value (NaN or infinity)", line=number)
    if first_width is None:
        return ScanFormatError(path, "no point lines", line=len(lines))
    return ScanFormatError(path, "cannot read the point lines", line=skip_lines + 1)


def _show(token: bytes) -> str:
    return show_token(token, width=40)


def _cloud(xyz: FloatArray, intensity: FloatArray | None, time: dt.datetime, kind: str) -> Scan:
    """An unorganized cloud as a one-row scan."""
    n = len(xyz)
    return Scan(
        xyz=np.asarray(xyz, dtype=np.float64).reshape(1, n, 3),
        intensity=(np.zeros(n) if intensity is None else intensity).reshape(1, n),
        valid=np.ones((1, n), dtype=bool),
        time=time,
        settings=ScanSettings(scanner=kind),
    )


def read_xyz(path: Path) -> list[Scan]:
    """Plain XYZ text: `x y z [intensity] [r g b]`; colours are dropped."""
    data = path.read_bytes()
    values = _table(path, data, _XYZ_WIDTHS, 0)
    intensity = values[:, 3] if values.shape[1] in (4, 7) else None
    return [_cloud(values[:, :3], intensity, _mtime(path), "xyz")]


def read_pts(path: Path) -> list[Scan]:
    """Leica PTS: the number of points, then `x y z intensity [r g b]` lines."""
    data = path.read_bytes()
    head = data.split(b"\n", 1)[0].strip()
    if not head.isdigit():
        raise ScanFormatError(
            path, f"expected the number of points (one integer), got {_show(head)}", line=1
        )
    declared = int(head)
    values = _table(path, data, _PTS_WIDTHS, 1)
    if len(values) != declared:
        raise ScanFormatError(
            path,
            f"header declares {declared} points, but the file holds {len(values)} point lines",
            line=1,
        )
    return [_cloud(values[:, :3], values[:, 3], _mtime(path), "pts")]


# --------------------------------------------------------------------------- PLY


def read_ply(path: Path) -> list[Scan]:
    """PLY through trimesh: the vertices (of a point cloud or a mesh) and their intensity."""
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise ScanFormatError(path, "not a PLY file: it must start with 'ply'", line=1)
    header_end = data.find(b"end_header")
    if header_end < 0:
        raise ScanFormatError(path, "no 'end_header' line", line=data.count(b"\n") + 1)
    header_lines = data[:header_end].count(b"\n") + 1
    header = data[:header_end].decode("latin1").split("\n")
    ascii_format = any(line.split()[:2] == ["format", "ascii"] for line in header)
    if ascii_format:
        _check_ascii_ply(path, data, header, header_lines)
    trimesh = _optional("trimesh", path)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    except Exception as exc:  # trimesh raises anything from a damaged file
        raise ScanFormatError(path, f"PLY cannot be read: {exc}") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[0] == 0:
        raise ScanFormatError(path, "PLY holds no vertices")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        # ASCII vertex lines were checked with their line numbers above
        raise ScanFormatError(path, f"vertex {k}: non-finite coordinate (NaN or infinity)")
    return [_cloud(vertices, _ply_intensity(loaded, len(vertices)), _mtime(path), "ply")]


def _check_ascii_ply(path: Path, data: bytes, header: list[str], header_lines: int) -> None:
    """Vertex lines of an ASCII PLY: count, width and numbers, with line numbers."""
    declared: int | None = None
    properties = 0
    in_vertex = False
    for number, line in enumerate(header, start=1):
        words = line.split()
        if words[:1] == ["element"]:
            in_vertex = words[1:2] == ["vertex"]
            if in_vertex:
                if len(words) != 3 or not words[2].isdigit():
                    raise ScanFormatError(path, f"bad element line {line.strip()!r}", line=number)
                declared = int(words[2])
        elif words[:1] == ["property"] and in_vertex:
            if words[1:2] == ["list"]:
                raise ScanFormatError(
                    path, "list properties of vertices are not supported", line=number
                )
            properties += 1
    if declared is None:
        raise ScanFormatError(path, "no 'element vertex' in the header")
    lines = data.split(b"\n")[header_lines : header_lines + declared]
    if len(lines) < declared or (lines and not lines[-1].strip()):
        raise ScanFormatError(
            path,
            f"header declares {declared} vertices, but the file ends first",
            line=data.rstrip(b"\n").count(b"\n") + 1,
        )
    # The face lines after the vertices are trimesh's to read; only vertices are checked.
    vertex_block = b"\n".join(lines)
    _table(path, b"\n" * header_lines + vertex_block, (properties,), header_lines)


def _ply_intensity(loaded: Any, n: int) -> FloatArray | None:
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {})
    try:
        vertex = raw["vertex"]["data"]
    except (KeyError, TypeError):
        return None
    # trimesh gives ASCII PLY columns as a dict, binary ones as a structured array
    names = vertex.keys() if isinstance(vertex, dict) else (vertex.dtype.names or ())
    for name in _INTENSITY_NAMES:
        if name in names and len(vertex[name]) == n:
            return np.asarray(vertex[name], dtype=np.float64).reshape(n)
    return None


# --------------------------------------------------------------------------- E57


def read_e57(path: Path) -> list[Scan]:
    """Every scan of an E57 file, in the scanner's frame with its pose; needs pye57."""
    pye57 = _optional("pye57", path)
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
        raw = e57.read_scan_raw(index)
        pose = np.eye(4)
        pose[:3, :3] = header.rotation_matrix
        pose[:3, 3] = header.translation
    except ScanFormatError:
        raise
    except Exception as exc:
        raise ScanFormatError(path, f"{where}: cannot be read: {exc}") from None
    if not all(k in raw for k in ("cartesianX", "cartesianY", "cartesianZ")):
        raise ScanFormatError(path, f"{where}: no cartesian coordinates (spherical only?)")
    xyz = np.stack(
        [np.asarray(raw[f"cartesian{axis}"], dtype=np.float64) for axis in "XYZ"], axis=-1
    )
    n = len(xyz)
    present = np.ones(n, dtype=bool)
    if "cartesianInvalidState" in raw:
        present = np.asarray(raw["cartesianInvalidState"]) == 0
    bad = present & ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise ScanFormatError(path, f"{where}, point {int(np.argmax(bad))}: non-finite coordinate")
    intensity = np.asarray(raw.get("intensity", np.zeros(n)), dtype=np.float64)
    time = _mtime(path)
    if "rowIndex" not in raw or "columnIndex" not in raw:
        scan = _cloud(xyz[present], intensity[present], time, "e57")
        return Scan(scan.xyz, scan.intensity, scan.valid, pose, time, scan.settings)
    row = np.asarray(raw["rowIndex"], dtype=np.int64)
    col = np.asarray(raw["columnIndex"], dtype=np.int64)
    if n and (row.min() < 0 or col.min() < 0):
        raise ScanFormatError(path, f"{where}: negative row or column index")
    shape = (int(row.max()) + 1, int(col.max()) + 1) if n else (1, 1)
    grid = np.full((*shape, 3), np.nan)
    grid_intensity = np.zeros(shape)
    valid = np.zeros(shape, dtype=bool)
    grid[row[present], col[present]] = xyz[present]
    grid_intensity[row, col] = intensity
    valid[row[present], col[present]] = True
    return Scan(grid, grid_intensity, valid, pose, time, ScanSettings(scanner="e57"))


# --------------------------------------------------------------------------- LAS


def read_las(path: Path) -> list[Scan]:
    """LAS or LAZ through laspy; intensity scaled from 16 bits to 0..1."""
    laspy = _optional("laspy", path)
    try:
        las = laspy.read(os.fspath(path))
        xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=-1)
        intensity = np.asarray(las.intensity, dtype=np.float64) / 65535.0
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
    return [_cloud(xyz, intensity, _mtime(path), "las")]


# --------------------------------------------------------------------------- registry


def _has(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def _optional(module: str, path: Path) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ScanFormatError(
            path, f"reading this format needs the optional package {module!r}: pip install {module}"
        ) from None


READERS: dict[str, Reader] = {
    ".ptx": read_ptx_scans,
    ".xyz": read_xyz,
    ".txt": read_xyz,
    ".asc": read_xyz,
    ".pts": read_pts,
    ".ply": read_ply,
    ".e57": read_e57,
    ".las": read_las,
    ".laz": read_las,
}
_OPTIONAL = {".ply": "trimesh", ".e57": "pye57", ".las": "laspy", ".laz": "laspy"}
