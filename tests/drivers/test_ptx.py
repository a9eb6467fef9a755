"""Tests of the Leica PTX reader and writer (crackwatch.drivers.ptx)."""

from __future__ import annotations

import datetime as dt
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crackwatch.drivers.ptx as ptx
from crackwatch.drivers.errors import InputError, ScanFormatError
from crackwatch.drivers.ptx import estimate_step_rad, read_ptx, read_ptx_scans, write_ptx
from crackwatch.drivers.scan import Scan

XYZ_TOL_M = 5e-7 + 1e-12  # half of the written 1 µm
INTENSITY_TOL = 5e-5 + 1e-12

# A file as another program writes it: CRLF line ends, RGB columns, the matrix
# transposed (translation on the last line), a missing return `0 0 0 0.5 0 0 0`.
# The scanner stands at (10, 20, 30), turned 90 degrees about z.
FOREIGN_PTX = (
    "2\r\n"
    "3\r\n"
    "10.0 20.0 30.0\r\n"
    "0 1 0\r\n"
    "-1 0 0\r\n"
    "0 0 1\r\n"
    "0 1 0 0\r\n"
    "-1 0 0 0\r\n"
    "0 0 1 0\r\n"
    "10 20 30 1\r\n"
    "1.000000 0.000000 2.000000 0.100000 10 20 30\r\n"
    "1.000000 0.010000 2.000000 0.200000 11 21 31\r\n"
    "0 0 0 0.500000 0 0 0\r\n"
    "1.010000 0.000000 2.000000 0.300000 12 22 32\r\n"
    "1.010000 0.010000 2.000000 0.400000 13 23 33\r\n"
    "1.010000 0.020000 2.000000 0.600000 255 0 128\r\n"
)

GOOD_LINES = [
    "2",
    "3",
    "0 0 0",
    "1 0 0",
    "0 1 0",
    "0 0 1",
    "1 0 0 0",
    "0 1 0 0",
    "0 0 1 0",
    "0 0 0 1",
    "1.0 0.0 2.0 0.1",
    "1.0 0.1 2.0 0.2",
    "1.0 0.2 2.0 0.3",
    "1.1 0.0 2.0 0.4",
    "1.1 0.1 2.0 0.5",
    "1.1 0.2 2.0 0.6",
]


def write_text(folder: Path, text: str, name: str = "scan.ptx") -> Path:
    path = folder / name
    path.write_bytes(text.encode("latin1"))
    return path


def random_pose(rng: np.random.Generator) -> npt.NDArray[np.float64]:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3] = q * np.sign(np.linalg.det(q))
    pose[:3, 3] = rng.uniform(-50, 50, 3)
    return pose


def sphere_grid_scan(
    shape: tuple[int, int],
    step_rad: float,
    *,
    viewpoint: npt.ArrayLike = (0.0, 0.0, 0.0),
    pose: npt.NDArray[np.float64] | None = None,
    missing: float = 0.1,
    seed: int = 0,
) -> Scan:
    """Beams on a regular azimuth/elevation grid of (rows, columns) from `viewpoint`,
    3.5-4.5 m away, some missing."""
    rows, columns = shape
    range_m = 4.0
    rng = np.random.default_rng(seed)
    elevation = (np.arange(rows) - rows / 2) * step_rad
    azimuth = (np.arange(columns) - columns / 2) * step_rad
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    direction = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    distance = range_m + rng.uniform(-0.5, 0.5, (rows, columns))
    xyz = np.asarray(viewpoint) + direction * distance[..., None]
    valid = rng.random((rows, columns)) >= missing
    return Scan(
        xyz=np.where(valid[..., None], xyz, np.nan),
        intensity=rng.random((rows, columns)),
        valid=valid,
        pose=np.eye(4) if pose is None else pose,
        time=dt.datetime(2026, 3, 1, 12, tzinfo=dt.UTC),
        scanner_position=np.asarray(viewpoint, dtype=np.float64),
    )


def assert_same_scan(read: Scan, written: Scan) -> None:
    assert read.shape == written.shape
    np.testing.assert_array_equal(read.valid, written.valid)
    np.testing.assert_allclose(read.xyz[read.valid], written.xyz[written.valid], atol=XYZ_TOL_M)
    assert np.isnan(read.xyz[~read.valid]).all()
    np.testing.assert_allclose(
        read.intensity[read.valid], written.intensity[written.valid], atol=INTENSITY_TOL
    )
    np.testing.assert_allclose(read.pose, written.pose, rtol=0, atol=1e-12)
    np.testing.assert_allclose(read.scanner_position, written.scanner_position, atol=1e-9)


def no_temp_files(folder: Path) -> bool:
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")] == []


# ------------------------------------------------------------------ foreign files


def test_foreign_file_with_rgb_transposed_matrix_and_missing_return(tmp_path: Path) -> None:
    scan = read_ptx(write_text(tmp_path, FOREIGN_PTX))
    assert isinstance(scan, Scan)
    assert scan.shape == (3, 2)
    # rows follow the file's order inside a column block
    np.testing.assert_array_equal(scan.xyz[0, 0], [1.0, 0.0, 2.0])
    np.testing.assert_array_equal(scan.xyz[1, 0], [1.0, 0.01, 2.0])
    np.testing.assert_array_equal(scan.xyz[0, 1], [1.01, 0.0, 2.0])
    np.testing.assert_array_equal(scan.xyz[2, 1], [1.01, 0.02, 2.0])
    np.testing.assert_array_equal(scan.intensity, [[0.1, 0.3], [0.2, 0.4], [0.5, 0.6]])
    np.testing.assert_array_equal(scan.valid, [[True, True], [True, True], [False, True]])
    assert np.isnan(scan.xyz[2, 0]).all()
    expected_pose = np.array(
        [[0.0, -1.0, 0.0, 10.0], [1.0, 0.0, 0.0, 20.0], [0.0, 0.0, 1.0, 30.0], [0, 0, 0, 1]]
    )
    np.testing.assert_array_equal(scan.pose, expected_pose)
    # the points stay in the scanner frame; the pose takes them to the project frame
    np.testing.assert_allclose(scan.pose @ [1.0, 0.0, 2.0, 1.0], [10.0, 21.0, 32.0, 1.0])
    # the header gives the registered position, which is the scanner's own origin
    np.testing.assert_allclose(scan.scanner_position, [0.0, 0.0, 0.0], atol=1e-12)
    assert scan.settings.scanner == "ptx"
    np.testing.assert_array_equal(scan.points, scan.xyz[scan.valid])
    assert scan.points.shape == (5, 3)


def test_rgb_is_dropped_on_rewrite(tmp_path: Path) -> None:
    scan = read_ptx(write_text(tmp_path, FOREIGN_PTX))
    assert isinstance(scan, Scan)
    out = tmp_path / "out.ptx"
    write_ptx(out, scan)
    body = out.read_text().splitlines()[10:]
    assert {len(line.split()) for line in body} == {4}
    assert body[2] == "0.000000 0.000000 0.000000 0.5000"
    assert_same_scan(read_scan(out), scan)


def test_time_is_file_mtime_in_utc(tmp_path: Path) -> None:
    path = write_text(tmp_path, "\n".join(GOOD_LINES) + "\n")
    stamp = dt.datetime(2025, 7, 4, 8, 30, 15, tzinfo=dt.UTC).timestamp()
    os.utime(path, (stamp, stamp))
    scan = read_scan(path)
    assert scan.time == dt.datetime(2025, 7, 4, 8, 30, 15, tzinfo=dt.UTC)
    assert scan.time.utcoffset() == dt.timedelta(0)


def test_blank_lines_between_and_after_scans_are_allowed(tmp_path: Path) -> None:
    text = "\n".join(GOOD_LINES) + "\n\n" + "\n".join(GOOD_LINES) + "\n\n  \n"
    scans = read_ptx_scans(write_text(tmp_path, text))
    assert len(scans) == 2


@pytest.mark.parametrize("scans", [1, 2])
def test_blank_lines_among_points_are_skipped(tmp_path: Path, scans: int) -> None:
    lines = list(GOOD_LINES)
    lines[12:12] = ["", "  \t "]  # like numpy.loadtxt, a blank line is no point
    read = read_ptx_scans(write_text(tmp_path, "\n".join(lines * scans) + "\n"))
    assert len(read) == scans
    for scan in read:
        np.testing.assert_array_equal(scan.xyz[2, 0], [1.0, 0.2, 2.0])
        np.testing.assert_array_equal(scan.xyz[0, 1], [1.1, 0.0, 2.0])
        np.testing.assert_array_equal(scan.intensity[:, 1], [0.4, 0.5, 0.6])


def test_huge_but_finite_values_are_accepted(tmp_path: Path) -> None:
    lines = list(GOOD_LINES)
    lines[10] = "1e308 0.0 2.0 0.1"
    lines[11] = "1e308 0.1 2.0 0.2"  # their sum overflows; each value is still finite
    scan = read_scan(write_text(tmp_path, "\n".join(lines) + "\n"))
    assert scan.xyz[0, 0, 0] == 1e308
    assert scan.valid.all()


def read_scan(path: Path) -> Scan:
    scan = read_ptx(path)
    assert isinstance(scan, Scan)
    return scan


# ------------------------------------------------------------------ round trips


def test_round_trip_single_scan(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    scan = sphere_grid_scan(
        (17, 23), 3e-3, viewpoint=(0.2, -0.1, 1.5), pose=random_pose(rng), missing=0.2
    )
    path = tmp_path / "one.ptx"
    write_ptx(path, scan)
    back = read_scan(path)
    assert_same_scan(back, scan)
    assert read_ptx_scans(path)[0].shape == (17, 23)


def test_round_trip_multi_scan(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    scans = [
        sphere_grid_scan((5, 7), 5e-3, pose=random_pose(rng), seed=1),
        sphere_grid_scan((9, 4), 2e-3, viewpoint=(1.0, 2.0, 0.5), seed=2),
        sphere_grid_scan((1, 6), 4e-3, pose=random_pose(rng), seed=3),
    ]
    path = tmp_path / "many.ptx"
    write_ptx(path, scans)
    back = read_ptx(path)
    assert isinstance(back, list)
    assert len(back) == 3
    for got, want in zip(back, scans, strict=True):
        assert_same_scan(got, want)


def test_step_is_estimated_from_the_scanner_position(tmp_path: Path) -> None:
    pose = random_pose(np.random.default_rng(7))
    scan = sphere_grid_scan((30, 40), 2e-3, viewpoint=(0.3, -0.2, 0.1), pose=pose)
    path = tmp_path / "step.ptx"
    write_ptx(path, scan)
    assert read_scan(path).settings.step_rad == pytest.approx(2e-3, abs=2e-6)
    # seen from a wrong place the estimate is off: the viewpoint really matters
    wrong = estimate_step_rad(scan.xyz, scan.valid, np.array([2.0, 0.0, 0.0]))
    assert wrong is not None
    assert abs(wrong - 2e-3) > 1e-4


def test_step_of_a_single_row_uses_row_neighbours() -> None:
    scan = sphere_grid_scan((1, 50), 1e-3, missing=0.0)
    assert estimate_step_rad(scan.xyz, scan.valid, np.zeros(3)) == pytest.approx(1e-3, rel=1e-6)


def test_step_is_none_without_valid_neighbours() -> None:
    valid = np.array([[True, False], [False, True]])
    xyz = np.where(valid[..., None], 1.0, np.nan) * np.ones((2, 2, 3))
    assert estimate_step_rad(xyz, valid, np.zeros(3)) is None


@settings(max_examples=25, deadline=None)
@given(
    rows=st.integers(1, 6),
    columns=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    missing=st.floats(0.0, 0.9),
)
def test_round_trip_property(rows: int, columns: int, seed: int, missing: float) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((rows, columns)) >= missing
    xyz = rng.uniform(-200, 200, (rows, columns, 3))
    xyz[..., 2] = np.where(np.abs(xyz[..., 2]) < 0.01, 0.01, xyz[..., 2])
    scan = Scan(
        xyz=np.where(valid[..., None], xyz, np.nan),
        intensity=rng.random((rows, columns)),
        valid=valid,
        pose=random_pose(rng),
        scanner_position=rng.uniform(-5, 5, 3),
    )
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "p.ptx"
        write_ptx(path, scan)
        assert_same_scan(read_ptx_scans(path)[0], scan)


# ------------------------------------------------------------------ writing


def test_same_scan_gives_the_same_bytes(tmp_path: Path) -> None:
    scan = sphere_grid_scan((11, 13), 3e-3, pose=random_pose(np.random.default_rng(8)))
    write_ptx(tmp_path / "a.ptx", scan)
    write_ptx(tmp_path / "b.ptx", scan)
    assert (tmp_path / "a.ptx").read_bytes() == (tmp_path / "b.ptx").read_bytes()


def test_written_layout_is_exact(tmp_path: Path) -> None:
    scan = Scan(
        xyz=np.array([[[1.2345678, 0.0, -2.0]], [[np.nan, np.nan, np.nan]]]),
        intensity=np.array([[0.5], [np.nan]]),
        valid=np.array([[True], [False]]),
        pose=np.array([[1.0, 0, 0, 10.0], [0, 1.0, 0, 0.5], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]),
        scanner_position=np.array([0.0, 0.0, 1.0]),
    )
    write_ptx(tmp_path / "s.ptx", scan)
    assert (tmp_path / "s.ptx").read_text() == (
        "1\n2\n"
        "10.0 0.5 1.0\n"
        "1.0 0.0 0.0\n0.0 1.0 0.0\n0.0 0.0 1.0\n"
        "1.0 0.0 0.0 0.0\n0.0 1.0 0.0 0.0\n0.0 0.0 1.0 0.0\n10.0 0.5 0.0 1.0\n"
        "1.234568 0.000000 -2.000000 0.5000\n"
        "0.000000 0.000000 0.000000 0.0000\n"
    )


@pytest.mark.parametrize(
    ("make_bad", "problem"),
    [
        (lambda s: _replace(s, xyz=_with(s.xyz, (0, 0), np.nan)), "finite"),
        (lambda s: _replace(s, xyz=_with(s.xyz, (1, 1), 0.0)), "origin"),
        (lambda s: _replace(s, intensity=_with(s.intensity, (0, 1), np.inf)), "finite"),
        (lambda s: _replace(s, pose=_with(s.pose, (3, 0), 0.5)), "affine"),
    ],
)
def test_bad_scan_writes_nothing(
    tmp_path: Path, make_bad: Callable[[Scan], Scan], problem: str
) -> None:
    scan = make_bad(sphere_grid_scan((3, 3), 1e-2, missing=0.0))
    path = tmp_path / "bad.ptx"
    with pytest.raises(InputError, match=problem):
        write_ptx(path, [sphere_grid_scan((2, 2), 1e-2), scan])
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_no_scans_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no scans"):
        write_ptx(tmp_path / "none.ptx", [])
    assert list(tmp_path.iterdir()) == []


def test_failure_mid_write_keeps_the_old_file_and_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "kept.ptx"
    path.write_bytes(b"old content")
    calls = []
    real_format = ptx._format_points

    def failing_format(block: npt.NDArray[np.float64]) -> bytes:
        calls.append(len(block))
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_format(block)

    monkeypatch.setattr(ptx, "_CHUNK_POINTS", 4)
    monkeypatch.setattr(ptx, "_format_points", failing_format)
    with pytest.raises(OSError, match="No space"):
        write_ptx(path, sphere_grid_scan((3, 3), 1e-2))
    assert calls == [4, 4]  # it failed after a first block had been written
    assert path.read_bytes() == b"old content"
    assert no_temp_files(tmp_path)


def test_failed_fsync_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def failing_fsync(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    path = tmp_path / "never.ptx"
    with pytest.raises(OSError, match="Input/output"):
        write_ptx(path, sphere_grid_scan((3, 3), 1e-2))
    assert list(tmp_path.iterdir()) == []


def _replace(scan: Scan, **changes: npt.NDArray[np.float64]) -> Scan:
    fields = {
        "xyz": scan.xyz,
        "intensity": scan.intensity,
        "valid": scan.valid,
        "pose": scan.pose,
        "time": scan.time,
        "scanner_position": scan.scanner_position,
    }
    return Scan(**(fields | changes))


def _with(
    array: npt.NDArray[np.float64], index: tuple[int, int], value: float
) -> npt.NDArray[np.float64]:
    copy = array.copy()
    copy[index] = value
    return copy


# ------------------------------------------------------------------ malformed files


def _lines_with(change: Callable[[list[str]], None]) -> str:
    lines = list(GOOD_LINES)
    change(lines)
    return "\n".join(lines) + "\n"


def _set(index: int, text: str) -> Callable[[list[str]], None]:
    def change(lines: list[str]) -> None:
        lines[index] = text

    return change


def _rgb_everywhere_then(index: int, text: str) -> Callable[[list[str]], None]:
    def change(lines: list[str]) -> None:
        for i in range(10, 16):
            lines[i] += " 1 2 3"
        lines[index] = text

    return change


MALFORMED = {
    "columns not an integer": (_set(0, "2.5"), 1, "number of columns"),
    "columns missing": (_set(0, ""), 1, "number of columns"),
    "zero columns": (_set(0, "0"), 1, "must be positive"),
    "negative rows": (_set(1, "-3"), 2, "must be positive"),
    "two counts on one line": (_set(1, "3 2"), 2, "number of rows"),
    "position with two numbers": (_set(2, "0 0"), 3, "expected 3 numbers"),
    "axis not a number": (_set(4, "0 one 0"), 5, "not a number"),
    "matrix with NaN": (_set(7, "0 nan 0 0"), 8, "not a number"),
    "matrix not transposed": (_set(6, "1 0 0 5"), 7, "transposed"),
    "matrix singular": (lambda ls: ls.__setitem__(slice(6, 9), ["0 0 0 0"] * 3), 7, "singular"),
    "point with 3 values": (_set(12, "1 2 3"), 13, "4 or 7 values"),
    "point with 5 values": (_set(10, "1 2 3 4 5"), 11, "4 or 7 values"),
    "non-numeric field": (_set(13, "1.0 0.1 abc 0.5"), 14, "not a number"),
    "decimal comma": (_set(11, "1,5 0.1 2.0 0.5"), 12, "not a number"),
    "NaN coordinate": (_set(14, "nan 0.1 2.0 0.5"), 15, "non-finite"),
    "infinite intensity": (_set(15, "1.0 0.1 2.0 inf"), 16, "non-finite"),
    "mixed column counts": (_set(12, "1.0 0.2 2.0 0.3 1 2 3"), 13, "mixed column counts"),
    "rgb out of range": (_rgb_everywhere_then(14, "1.1 0.1 2.0 0.5 1 256 3"), 15, "0..255"),
    "bad line after a blank one": (
        lambda ls: ls.__setitem__(slice(12, 13), ["", "1 2"]),
        14,
        "4 or 7 values",
    ),
    "lone carriage return": (_set(12, "1.0 0.2\r2.0 0.3"), 13, "carriage return"),
    "truncated body": (lambda ls: ls.__delitem__(slice(14, None)), 1, "ends after 4 point"),
    "truncated mid-line": (_set(15, "1.1 0.2"), 16, "4 or 7 values"),
    "too many rows declared": (_set(1, "4"), 1, "8 points"),
    "too few rows declared": (_set(1, "2"), 15, "more points than its header says"),
    "partial header after last scan": (lambda ls: ls.extend(["2", "3", "0 0 0"]), 17, "incomplete"),
    "garbage after last scan": (lambda ls: ls.append("end"), 17, "number of columns"),
}


@pytest.mark.parametrize("case", list(MALFORMED), ids=list(MALFORMED))
def test_malformed_file_names_the_line(tmp_path: Path, case: str) -> None:
    change, line, problem = MALFORMED[case]
    path = write_text(tmp_path, _lines_with(change))
    with pytest.raises(ScanFormatError, match=problem) as caught:
        read_ptx(path)
    assert caught.value.line == line
    assert caught.value.path == path
    assert str(caught.value).startswith(f"{path}:{line}: ")


def test_error_in_second_scan_counts_lines_from_the_file_start(tmp_path: Path) -> None:
    second = list(GOOD_LINES)
    second[13] = "1.1 0.0 2.0"
    path = write_text(tmp_path, "\n".join(GOOD_LINES + second) + "\n")
    with pytest.raises(ScanFormatError, match="4 or 7 values") as caught:
        read_ptx(path)
    assert caught.value.line == 16 + 14


def test_bad_value_after_blank_lines_in_second_scan(tmp_path: Path) -> None:
    second = list(GOOD_LINES)
    second[15] = "1.1 0.2 2.0 nan"
    second[11:11] = ["", ""]  # two blank lines shift the bad one down to line 18 of 18
    path = write_text(tmp_path, "\n".join(GOOD_LINES + second) + "\n")
    with pytest.raises(ScanFormatError, match="non-finite") as caught:
        read_ptx(path)
    assert caught.value.line == 16 + 18


def test_truncated_second_scan_points_at_its_header(tmp_path: Path) -> None:
    path = write_text(tmp_path, "\n".join(GOOD_LINES + GOOD_LINES[:13]) + "\n")
    with pytest.raises(ScanFormatError, match="scan 2") as caught:
        read_ptx(path)
    assert caught.value.line == 17


def test_empty_file(tmp_path: Path) -> None:
    with pytest.raises(ScanFormatError, match="empty") as caught:
        read_ptx(write_text(tmp_path, " \n\n"))
    assert caught.value.line == 1


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScanFormatError, match="cannot read"):
        read_ptx(tmp_path / "absent.ptx")


def test_file_changed_while_reading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_text(tmp_path, "\n".join(GOOD_LINES) + "\n")
    real_loadtxt = np.loadtxt

    def loadtxt_then_append(*args: Any, **kwargs: Any) -> npt.NDArray[np.float64]:
        values = real_loadtxt(*args, **kwargs)
        with path.open("ab") as f:
            f.write(b"more\n")
        return values

    monkeypatch.setattr(np, "loadtxt", loadtxt_then_append)
    with pytest.raises(ScanFormatError, match="changed while"):
        read_ptx(path)
