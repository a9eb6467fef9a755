"""Leica PTX files: read them into `Scan`s, write `Scan`s out as PTX.

A PTX file holds one or more scans, each a ten-line header and then one line per
beam, column by column (all rows of column 0 first, then column 1, ...):

    columns
    rows
    sx sy sz                 scanner registered position
    ax ay az  (three lines)  scanner registered axes X, Y, Z
    m00 m10 m20 0            the 4x4 transform, written transposed: each line is
    m01 m11 m21 0            one column of the usual matrix, so the last line
    m02 m12 m22 0            holds the translation
    tx ty tz 1
    x y z intensity [r g b]  columns * rows point lines

How a file maps onto a `Scan`:

- `xyz[row, col]` is the point on line `row` of column block `col`; the points
  are in the scanner's own frame and are kept as they are (not transformed).
- A missing return is written `0 0 0 <intensity>`: it becomes `valid=False` with
  xyz NaN, so a forgotten mask cannot put a point at the scanner origin. Its
  intensity is kept as the file gives it.
- `pose` is the header matrix transposed back: column-vector convention, scanner
  frame to project frame, translation in the last column.
- The header position and axes are in the registered (project) frame; `Scan`
  keeps the scanner position in the scanner frame, so the reader maps it back
  through the pose (zero for a Leica-registered scan) and the writer maps it
  forward. The axes lines duplicate the pose's rotation; the reader ignores them
  and the writer derives them from the pose.
- RGB columns are checked (0..255) and dropped; `Scan` has no colour, so the
  writer never emits them.
- PTX has no acquisition time: `time` is the file's modification time, in UTC.
- `settings.step_rad` is estimated from the beams (`estimate_step_rad`);
  `settings.scanner` is "ptx".

Blank lines among the points, between scans and at the end carry nothing and
are skipped, as numpy.loadtxt skips them; a file must start with its header and
a lone CR (without LF) is refused. Every other flaw raises `ScanFormatError`
naming the file and the 1-based line; a scan is returned complete or not at all.
numpy.loadtxt parses the point lines: a flawless single-scan file straight from
its path (the fast path), anything else scan by scan from the file's bytes; a
slow line-by-line pass runs only to find the line of a flaw.

The writer formats x y z with 6 decimals (1 µm) and intensity with 4, the header
with the shortest exact repr of each float, so the same scans always give the
same bytes; it writes through `crackwatch.drivers.atomic` (temp file, fsync,
rename).

Not here: other formats, compressed files, streaming of files larger than memory.
"""

from __future__ import annotations

import datetime as dt
import io
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.atomic import atomic_write
from crackwatch.drivers.errors import InputError, ScanFormatError
from crackwatch.drivers.scan import FloatArray, Scan, ScanSettings

HEADER_LINES = 10
_INT_TOKEN = re.compile(rb"[+-]?\d+")
_HEADER_FLOAT = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
# What numpy.loadtxt accepts for a point value; the diagnostic pass must agree with it.
# One numeric field of a text scan file (also used by drivers/formats.py).
NUMBER_TOKEN = re.compile(
    rb"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)", re.IGNORECASE
)
_POINT_FMT = "%.6f %.6f %.6f %.4f\n"
# Anything written with 6 decimals that is this close to the origin would read back
# as the `0 0 0` of a missing return.
_ORIGIN_GUARD_M = 1e-6
_AFFINE_ATOL = 1e-9
_CHUNK_POINTS = 1 << 16
_STEP_SAMPLES = 1024
_SEARCH_BLOCK_BYTES = 1 << 18


@dataclass(frozen=True)
class _Lines:
    """The raw bytes of a file and where each of its lines starts and ends."""

    data: bytes
    starts: npt.NDArray[np.intp]
    ends: npt.NDArray[np.intp]

    @classmethod
    def of(cls, data: bytes) -> _Lines:
        newlines = _positions(np.frombuffer(data, dtype=np.uint8), ord("\n"))
        if len(data) and data[-1:] != b"\n":  # a last line without its newline
            newlines = np.append(newlines, len(data))
        starts = np.empty_like(newlines)
        starts[:1] = 0
        starts[1:] = newlines[:-1] + 1
        return cls(data, starts, newlines)

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, index: int) -> bytes:
        return self.data[self.starts[index] : self.ends[index]].rstrip(b"\r")


def _positions(buf: npt.NDArray[np.uint8], byte: int) -> npt.NDArray[np.intp]:
    """Every index of `byte` in `buf`, ascending."""
    # Block by block: a whole-file comparison would allocate a file-sized mask,
    # and the fresh pages of that cost more than the search itself.
    block = _SEARCH_BLOCK_BYTES
    found = [np.flatnonzero(buf[i : i + block] == byte) + i for i in range(0, len(buf), block)]
    return np.concatenate(found) if found else np.zeros(0, dtype=np.intp)


@dataclass(frozen=True)
class _Header:
    columns: int
    rows: int
    position: FloatArray
    pose: FloatArray


# --------------------------------------------------------------------------- reading


def read_ptx(path: str | Path) -> Scan | list[Scan]:
    """Read a PTX file: one `Scan` for a single-scan file, a list for a multi-scan one."""
    scans = read_ptx_scans(path)
    return scans[0] if len(scans) == 1 else scans


def read_ptx_scans(path: str | Path) -> list[Scan]:
    """Read every scan of a PTX file, in file order; raise ScanFormatError on any flaw."""
    path = Path(path)
    try:
        before = os.stat(path)
        time = dt.datetime.fromtimestamp(before.st_mtime, dt.UTC)
        scans = _read_single_scan(path, time)
        if scans is None:
            scans = _read_checked(path, path.read_bytes(), time)
        after = os.stat(path)
    except OSError as exc:
        raise ScanFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None
    if (before.st_ino, before.st_size, before.st_mtime_ns) != (
        after.st_ino,
        after.st_size,
        after.st_mtime_ns,
    ):
        raise ScanFormatError(path, "the file changed while it was being read")
    return scans


def _read_single_scan(path: Path, time: dt.datetime) -> list[Scan] | None:
    """The common case at full speed: one scan whose every point line parses.

    Returns None for anything else (several scans, any flaw in the points);
    `_read_checked` then reads the file scan by scan and names the flaw's line.
    """
    with path.open("rb") as f:
        head = b"".join(f.readline() for _ in range(HEADER_LINES))
    lines = _Lines.of(head)
    if len(lines) < HEADER_LINES or not head.endswith(b"\n") or _lone_cr_line(head) is not None:
        return None
    header = _parse_header(path, lines, 0, 1)
    values = _load_points(os.fspath(path), HEADER_LINES)
    if values is None or values.shape[0] != header.columns * header.rows:
        return None
    if _bad_point_rows(values).any():
        return None
    return [_to_scan(header, values, time)]


def _read_checked(path: Path, data: bytes, time: dt.datetime) -> list[Scan]:
    """Read any PTX file, or raise ScanFormatError at the first flaw."""
    if not data or data.isspace():
        raise ScanFormatError(path, "the file is empty; expected the number of columns", line=1)
    bad_cr = _lone_cr_line(data)
    if bad_cr is not None:
        raise ScanFormatError(path, "carriage return inside a line (CR without LF)", line=bad_cr)
    lines = _Lines.of(data)
    # Point lines are the non-blank lines after a header, as numpy.loadtxt counts them.
    filled = np.flatnonzero(~_blank_lines(lines))
    scans: list[Scan] = []
    position = 0  # into `filled`: a later scan starts at the next non-blank line
    while position < len(filled):
        at = int(filled[position]) if scans else 0
        header = _parse_header(path, lines, at, len(scans) + 1)
        body_start = int(np.searchsorted(filled, at + HEADER_LINES))
        body = filled[body_start : body_start + header.columns * header.rows]
        values = _read_points(path, lines, at, header, body, len(scans) + 1)
        scans.append(_to_scan(header, values, time))
        position = body_start + len(body)
    return scans


def _lone_cr_line(data: bytes) -> int | None:
    """The 1-based line of the first CR not followed by LF, or None."""
    # numpy's text reader takes a lone CR as a line break, which would put it out of
    # step with the line numbers here, so such a file is refused rather than misread.
    if b"\r" not in data:
        return None
    buf = np.frombuffer(data, dtype=np.uint8)
    cr = _positions(buf, ord("\r"))
    lone = cr[(cr + 1 >= len(buf)) | (buf[np.minimum(cr + 1, len(buf) - 1)] != ord("\n"))]
    if lone.size == 0:
        return None
    return int(np.count_nonzero(buf[: lone[0]] == ord("\n"))) + 1


def _blank_lines(lines: _Lines) -> npt.NDArray[np.bool_]:
    """Which lines are empty or whitespace only."""
    # Only a line that is empty, or both starts and ends with whitespace, can be
    # blank; `ends - 1` of an empty first line is -1, which still reads a byte.
    buf = np.frombuffer(lines.data, dtype=np.uint8)
    blank = lines.ends == lines.starts
    maybe = np.flatnonzero(
        ~blank
        & (buf[np.minimum(lines.starts, len(buf) - 1)] <= ord(" "))
        & (buf[lines.ends - 1] <= ord(" "))
    )
    blank[maybe] = [not lines[int(i)].strip() for i in maybe]
    return blank


def _parse_header(path: Path, lines: _Lines, at: int, scan_no: int) -> _Header:
    # the count line first: stray point lines fail there, with the clearer message
    columns = _parse_count(path, lines, at, "columns", scan_no)
    available = len(lines) - at
    if available < HEADER_LINES:
        raise ScanFormatError(
            path,
            f"scan {scan_no}: incomplete header: {available} of {HEADER_LINES} header lines "
            f"before the end of the file (line {len(lines)})",
            line=at + 1,
        )
    rows = _parse_count(path, lines, at + 1, "rows", scan_no)
    position = _parse_numbers(path, lines, at + 2, 3, "scanner position")
    for k, axis in enumerate("XYZ"):
        _parse_numbers(path, lines, at + 3 + k, 3, f"scanner axis {axis}")
    written = np.array(
        [_parse_numbers(path, lines, at + 6 + k, 4, "transformation matrix") for k in range(4)]
    )
    for k in range(4):
        if abs(written[k, 3] - (1.0 if k == 3 else 0.0)) > _AFFINE_ATOL:
            raise ScanFormatError(
                path,
                "transformation matrix must be written transposed, its last column "
                f"0 0 0 1 (translation on the last line); got {written[k, 3]!r} here",
                line=at + 7 + k,
            )
    pose = written.T
    if abs(np.linalg.det(pose[:3, :3])) < _AFFINE_ATOL:
        raise ScanFormatError(path, "transformation matrix is singular", line=at + 7)
    return _Header(columns, rows, position, pose)


def _parse_count(path: Path, lines: _Lines, index: int, what: str, scan_no: int) -> int:
    text = lines[index]
    tokens = text.split()
    if len(tokens) != 1 or not _INT_TOKEN.fullmatch(tokens[0]):
        hint = " (does the previous scan hold more points than its header says?)"
        raise ScanFormatError(
            path,
            f"scan {scan_no}: expected the number of {what} (one integer), got "
            f"{show_token(text)}{hint if scan_no > 1 else ''}",
            line=index + 1,
        )
    value = int(tokens[0])
    if value <= 0:
        raise ScanFormatError(
            path, f"scan {scan_no}: number of {what} must be positive, got {value}", line=index + 1
        )
    return value


def _parse_numbers(path: Path, lines: _Lines, index: int, count: int, what: str) -> FloatArray:
    text = lines[index]
    tokens = text.split()
    if len(tokens) != count:
        raise ScanFormatError(
            path, f"{what}: expected {count} numbers, got {len(tokens)}", line=index + 1
        )
    for token in tokens:
        if not _HEADER_FLOAT.fullmatch(token):
            raise ScanFormatError(
                path, f"{what}: not a number: {show_token(token)}", line=index + 1
            )
    values = np.array([float(t) for t in tokens])
    if not np.isfinite(values).all():
        raise ScanFormatError(path, f"{what}: number out of range", line=index + 1)
    return values


def _load_points(source: str | IO[bytes], skip_lines: int = 0) -> FloatArray | None:
    """numpy.loadtxt of every point line in `source` after `skip_lines`, or None if it fails.

    It skips blank lines. From a path it reads in C, faster than from a stream;
    a file changed between two reads is caught by the stat check of the caller.
    """
    try:
        return np.loadtxt(
            source,
            dtype=np.float64,
            comments=None,
            skiprows=skip_lines,
            ndmin=2,
            encoding="latin1",
        )
    except ValueError:
        return None


def _bad_point_rows(values: FloatArray) -> npt.NDArray[np.bool_]:
    """Rows with a NaN or infinity or, with RGB, a colour outside 0..255; also wrong widths."""
    if values.shape[1] not in (4, 7):
        return np.ones(len(values), dtype=bool)
    # A NaN or infinity anywhere makes the sum non-finite; only a sum that overflows
    # needs the element-wise test, and only a flawed block the per-row one.
    with np.errstate(over="ignore"):
        total = values.sum()
    if (np.isfinite(total) or np.isfinite(values).all()) and (
        values.shape[1] == 4 or _rgb_in_range(values).all()
    ):
        return np.zeros(len(values), dtype=bool)
    bad = ~np.isfinite(values).all(axis=1)
    if values.shape[1] == 7:
        bad |= ~_rgb_in_range(values)
    return bad


def _rgb_in_range(values: FloatArray) -> npt.NDArray[np.bool_]:
    rgb = values[:, 4:7]
    return ((rgb >= 0) & (rgb <= 255)).all(axis=1)


def _read_points(
    path: Path,
    lines: _Lines,
    at: int,
    header: _Header,
    body: npt.NDArray[np.intp],
    scan_no: int,
) -> FloatArray:
    """The (n, 4 or 7) point values of the scan whose header is at line index `at`;
    `body` holds the indices of its point lines (the non-blank lines after the header)."""
    count = header.columns * header.rows
    if len(body) < count:
        raise ScanFormatError(
            path,
            f"scan {scan_no}: header declares {header.columns} columns x {header.rows} rows = "
            f"{count} points, but the file ends after {len(body)} point lines "
            f"(line {len(lines)})",
            line=at + 1,
        )
    # the bytes of exactly this scan's point lines, blank lines between them included
    block = lines.data[lines.starts[body[0]] : lines.ends[body[-1]]]
    values = _load_points(io.BytesIO(block))
    if values is None or len(values) != count:
        raise _diagnose(path, lines, body)
    bad = _bad_point_rows(values)
    if bad.any():
        raise _diagnose(path, lines, body[int(np.argmax(bad)) :][:1])
    return values


def _diagnose(path: Path, lines: _Lines, body: npt.NDArray[np.intp]) -> ScanFormatError:
    """The error for the first bad line among `body`: the slow, error-only path."""
    reference_width: int | None = None
    reference_line = int(body[0]) + 1
    for index in body:
        tokens = lines[int(index)].split()
        line = int(index) + 1
        if len(tokens) not in (4, 7):
            return ScanFormatError(
                path,
                f"expected 4 or 7 values per point (x y z intensity [r g b]), got {len(tokens)}",
                line=line,
            )
        if reference_width is None:
            reference_width, reference_line = len(tokens), line
        elif len(tokens) != reference_width:
            return ScanFormatError(
                path,
                f"mixed column counts in one scan: {len(tokens)} values here, "
                f"{reference_width} on line {reference_line}",
                line=line,
            )
        for token in tokens:
            if not NUMBER_TOKEN.fullmatch(token):
                return ScanFormatError(path, f"not a number: {show_token(token)}", line=line)
        values = np.array([float(t) for t in tokens])
        if not np.isfinite(values).all():
            return ScanFormatError(path, "non-finite value (NaN or infinity)", line=line)
        if len(tokens) == 7 and ((values[4:] < 0) | (values[4:] > 255)).any():
            return ScanFormatError(path, "r g b must lie in 0..255", line=line)
    return ScanFormatError(
        path, f"cannot read the point lines from line {reference_line}", line=reference_line
    )


def show_token(text: bytes, width: int = 60) -> str:
    """A file's bytes quoted for an error message, cut to `width` characters."""
    shown = text.decode("latin1")
    return repr(shown if len(shown) <= width else shown[: width - 3] + "...")


def _to_scan(header: _Header, values: FloatArray, time: dt.datetime) -> Scan:
    shape = (header.columns, header.rows)
    # views into the parsed block, transposed from the file's column-major order:
    # no copy, and the block is freshly allocated, so nothing else sees the writes
    xyz = values[:, :3].reshape(*shape, 3).transpose(1, 0, 2)
    intensity = values[:, 3].reshape(shape).T
    valid = (xyz[..., 0] != 0.0) | (xyz[..., 1] != 0.0) | (xyz[..., 2] != 0.0)
    xyz[~valid] = np.nan
    scanner_position = np.linalg.solve(header.pose, np.append(header.position, 1.0))[:3]
    settings = ScanSettings(step_rad=estimate_step_rad(xyz, valid, scanner_position), scanner="ptx")
    return Scan(
        xyz=xyz,
        intensity=intensity,
        valid=valid,
        pose=header.pose,
        time=time,
        settings=settings,
        scanner_position=scanner_position,
    )


def estimate_step_rad(
    xyz: FloatArray, valid: npt.NDArray[np.bool_], viewpoint: FloatArray
) -> float | None:
    """The median angle between neighbouring valid beams seen from `viewpoint`, or None.

    Neighbours within a column are used where there are any: a column is one
    vertical sweep, so they are exactly one step apart, while neighbours along a
    row are only step * cos(elevation) apart. Rows serve for one-row scans. At
    most `_STEP_SAMPLES` evenly spread pairs are used: the median of a
    thousand angles is as good as that of a million, and much cheaper.
    """
    for d_row, d_col in ((1, 0), (0, 1)):
        row, col = _valid_pairs(valid, d_row, d_col)
        if row.size == 0:
            continue
        ahead = _unit(xyz[row + d_row, col + d_col] - viewpoint)
        behind = _unit(xyz[row, col] - viewpoint)
        usable = np.isfinite(ahead).all(axis=1) & np.isfinite(behind).all(axis=1)
        if usable.any():
            chord = np.linalg.norm(ahead[usable] - behind[usable], axis=1)
            return float(np.median(2.0 * np.arcsin(np.minimum(chord / 2.0, 1.0))))
    return None


def _valid_pairs(
    valid: npt.NDArray[np.bool_], d_row: int, d_col: int
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """(row, col) of up to `_STEP_SAMPLES` cells whose neighbour at +(d_row, d_col) is
    valid too, like the cell itself."""
    width = valid.shape[1] - d_col
    pair_count = (valid.shape[0] - d_row) * width

    def both_valid(pair: npt.NDArray[np.intp]) -> tuple[npt.NDArray[np.intp], ...]:
        row, col = np.divmod(pair, width)
        keep = valid[row, col] & valid[row + d_row, col + d_col]
        return row[keep], col[keep]

    if pair_count <= 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    # a spread-out sample first, so a big scan never pays for all its pairs
    row, col = both_valid(_spread(pair_count, 2 * _STEP_SAMPLES))
    if row.size == 0 and pair_count > 2 * _STEP_SAMPLES:  # a sparse scan: look at all
        row, col = both_valid(np.arange(pair_count))
    keep = _spread(row.size, _STEP_SAMPLES)
    return row[keep], col[keep]


def _spread(size: int, most: int) -> npt.NDArray[np.intp]:
    """Up to `most` indices into range(size), evenly spread, in order, without repeats."""
    if size <= most:
        return np.arange(size)
    return np.linspace(0, size - 1, most).astype(np.intp)


def _unit(vectors: FloatArray) -> FloatArray:
    """Unit vectors; NaN rows for zero vectors (a beam cannot start at its own point)."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        length = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
        return vectors / length[:, None]


# --------------------------------------------------------------------------- writing


def write_ptx(path: str | Path, scan: Scan | Sequence[Scan]) -> None:
    """Write one scan, or several as a multi-scan file, to `path` atomically.

    Raises InputError, before anything is written, for a scan PTX cannot hold.
    """
    batch = [scan] if isinstance(scan, Scan) else list(scan)
    if not batch:
        raise InputError(f"{path}: no scans to write")
    for number, one in enumerate(batch, start=1):
        _check_writable(Path(path), one, number)
    with atomic_write(path, binary=True) as f:
        for one in batch:
            f.write(_header_bytes(one))
            for chunk in _body_chunks(one):
                f.write(chunk)


def _check_writable(path: Path, scan: Scan, number: int) -> None:
    where = f"{path}: scan {number}"
    rows, columns = scan.shape
    if rows == 0 or columns == 0:
        raise InputError(f"{where}: empty grid {rows} x {columns}")
    pose = scan.pose
    if not np.isfinite(pose).all() or not np.allclose(pose[3], [0, 0, 0, 1], atol=_AFFINE_ATOL):
        raise InputError(f"{where}: pose must be a finite affine transform (last row 0 0 0 1)")
    if abs(np.linalg.det(pose[:3, :3])) < _AFFINE_ATOL:
        raise InputError(f"{where}: pose is singular")
    if scan.scanner_position.shape != (3,) or not np.isfinite(scan.scanner_position).all():
        raise InputError(f"{where}: scanner_position must be 3 finite numbers")
    points = scan.xyz[scan.valid]
    if not np.isfinite(points).all() or not np.isfinite(scan.intensity[scan.valid]).all():
        raise InputError(f"{where}: valid beams must have finite xyz and intensity")
    if (np.abs(points).max(axis=1) < _ORIGIN_GUARD_M).any():
        raise InputError(
            f"{where}: a valid point lies at the scanner origin, which PTX reserves for "
            "missing returns (0 0 0)"
        )


def _header_bytes(scan: Scan) -> bytes:
    rows, columns = scan.shape
    pose = scan.pose
    registered_position = pose[:3, :3] @ scan.scanner_position + pose[:3, 3]
    lines = [str(columns), str(rows), _numbers(registered_position)]
    lines += [_numbers(pose[:3, k]) for k in range(3)]
    lines += [_numbers(pose[:, k]) for k in range(4)]
    return ("\n".join(lines) + "\n").encode("ascii")


def _numbers(values: FloatArray) -> str:
    # repr is the shortest text that reads back to the same float: exact and stable.
    return " ".join(repr(float(v)) for v in values)


def _body_chunks(scan: Scan) -> Iterator[bytes]:
    """The point lines in file order (column by column), a block of points at a time."""
    valid = scan.valid.T.reshape(-1)
    table = np.zeros((valid.size, 4))
    table[valid, :3] = scan.xyz.transpose(1, 0, 2).reshape(-1, 3)[valid]
    intensity = scan.intensity.T.reshape(-1)
    table[:, 3] = np.where(np.isfinite(intensity), intensity, 0.0)
    for start in range(0, valid.size, _CHUNK_POINTS):
        yield _format_points(table[start : start + _CHUNK_POINTS])


def _format_points(block: FloatArray) -> bytes:
    return ((_POINT_FMT * len(block)) % tuple(block.ravel().tolist())).encode("ascii")
