"""Scan files of every supported format behind one reader: `read_scan(path) -> list[Scan]`.

The suffix picks the reader:

- `.ptx`: Leica PTX (crackwatch.drivers.ptx), organized, one or more scans;
- `.xyz`, `.txt`, `.asc`: plain text, `x y z [intensity] [r g b]` per line (3, 4, 6 or 7
  numbers; `#` starts a comment);
- `.pts`: Leica PTS, a point count line and then `x y z [intensity] [r g b]` lines (3, 4,
  6 or 7 numbers); fewer lines than the count is an error, more are ignored (as PDAL
  does) with a warning;
- `.ply`: PLY (ASCII or binary) through trimesh; an `intensity` (or `scalar_intensity`)
  vertex property is kept;
- `.e57`: ASTM E57 through pye57 (crackwatch.drivers.e57), every scan of the file,
  cartesian or spherical, organized where the file has row and column indices (the
  angular step then estimated as for PTX); fields crackwatch does not use are skipped;
  optional, needs `pip install pye57`;
- `.las`, `.laz`: ASPRS LAS through laspy (LAZ also needs lazrs), one scan per point
  source id (crackwatch.drivers.las); optional.

Optional libraries are looked up when a file needs them, so importing this module never
fails. Unorganized clouds (XYZ, PTS, PLY, LAS, E57 without indices) become a one-row
grid, with `position_known` False except for an E57 scan with a pose; intensity is kept
on the file's own scale (0 where the file has none); the time is the file's modification
time. Every flaw raises `ScanFormatError` naming the file and, for a text format, the
1-based line (for a binary one, the scan or point); a file is read whole or not at all.

Not here: writing (PTX only, in ptx.py), streaming of files larger than memory.
"""

from __future__ import annotations

import io
import logging
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.e57 import read_e57
from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.las import read_las
from crackwatch.drivers.loading import cloud_scan, file_time, has_module, optional_module
from crackwatch.drivers.ptx import NUMBER_TOKEN, read_ptx_scans, show_token
from crackwatch.drivers.scan import Scan

Reader = Callable[[Path], list[Scan]]
log = logging.getLogger(__name__)

# What numpy.loadtxt accepts as a float; the diagnosis must agree with the fast path.
_XYZ_WIDTHS = (3, 4, 6, 7)
_PTS_WIDTHS = _XYZ_WIDTHS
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
    return [s for s in READERS if _OPTIONAL.get(s) is None or has_module(_OPTIONAL[s])]


# --------------------------------------------------------------------------- text tables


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
            return ScanFormatError(
                path, f"expected {_counts(widths)} per point, got {len(tokens)}", line=number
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


def _counts(widths: tuple[int, ...]) -> str:
    """The accepted column counts in words, with what the columns hold for a point table."""
    listed = ", ".join(map(str, widths[:-1])) + f" or {widths[-1]}" if len(widths) > 1 else ""
    if widths == _XYZ_WIDTHS:
        return f"{listed} numbers (x y z [intensity] [r g b])"
    return f"{listed or widths[0]} numbers"


def _show(token: bytes) -> str:
    return show_token(token, width=40)


def read_xyz(path: Path) -> list[Scan]:
    """Plain XYZ text: `x y z [intensity] [r g b]`; colours are dropped."""
    data = path.read_bytes()
    values = _table(path, data, _XYZ_WIDTHS, 0)
    intensity = values[:, 3] if values.shape[1] in (4, 7) else None
    return [cloud_scan(values[:, :3], intensity, file_time(path), "xyz", position_known=False)]


def read_pts(path: Path) -> list[Scan]:
    """Leica PTS: the number of points, then `x y z [intensity] [r g b]` lines."""
    data = path.read_bytes()
    head = data.split(b"\n", 1)[0].strip()
    if not head.isdigit():
        raise ScanFormatError(
            path, f"expected the number of points (one integer), got {_show(head)}", line=1
        )
    declared = int(head)
    values = _table(path, data, _PTS_WIDTHS, 1)
    if len(values) < declared:
        raise ScanFormatError(
            path,
            f"header declares {declared} points, but the file holds {len(values)} point lines",
            line=1,
        )
    if len(values) > declared:
        # PDAL reads such a file (its own bunny_8.pts) as the header's count; so do we.
        log.warning(
            "%s:1: header declares %d points, the file holds %d point lines; the lines after "
            "the first %d are ignored",
            path,
            declared,
            len(values),
            declared,
        )
        values = values[:declared]
    intensity = values[:, 3] if values.shape[1] in (4, 7) else None
    return [cloud_scan(values[:, :3], intensity, file_time(path), "pts", position_known=False)]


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
    trimesh = optional_module("trimesh", path)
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
    intensity = _ply_intensity(loaded, len(vertices))
    return [cloud_scan(vertices, intensity, file_time(path), "ply", position_known=False)]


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


# --------------------------------------------------------------------------- registry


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
