"""`read_scan` over every format: exact values for good files, and for each malformed
file an error naming the file and (for text formats) the line, never a half-read scan."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.formats import available_suffixes, read_scan
from crackwatch.drivers.ptx import write_ptx
from crackwatch.drivers.scan import Scan

POINTS = np.array([[1.0, 2.0, 3.0], [1.5, -2.25, 3.125], [0.0, 0.5, 4.0]])
INTENSITY = np.array([0.25, 0.5, 0.75])


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_bytes(text.encode("latin1"))
    return path


def expect_error(path: Path, line: int | None, fragment: str) -> None:
    with pytest.raises(ScanFormatError, match=fragment) as caught:
        read_scan(path)
    assert caught.value.path == path
    assert caught.value.line == line
    assert str(path) in str(caught.value)


# --------------------------------------------------------------------------- XYZ / PTS


@pytest.mark.parametrize("width", [3, 4, 6, 7])
def test_xyz_of_every_width_reads_exactly(tmp_path: Path, width: int) -> None:
    extra = {3: [], 4: [INTENSITY], 6: [np.full((3, 3), 9.0).T], 7: [INTENSITY, [[1] * 3] * 3]}
    columns = np.column_stack([POINTS, *(np.asarray(e).T for e in extra[width])])
    assert columns.shape[1] == width
    body = "# exported by a test\n\n" + "\n".join(
        " ".join(repr(float(v)) for v in row) for row in columns
    )
    (scan,) = read_scan(write(tmp_path, "cloud.xyz", body + "\n"))
    assert scan.shape == (1, 3) and scan.valid.all()
    np.testing.assert_array_equal(scan.points, POINTS)
    want = INTENSITY if width in (4, 7) else np.zeros(3)
    np.testing.assert_array_equal(scan.intensity[0], want)
    assert scan.settings.scanner == "xyz"


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("1 2 3\n1 2 x\n", 2, "not a number: 'x'"),
        ("1 2 3\n\n1 2 nan\n", 3, "non-finite"),
        (
            "1 2 3\n1 2\n",
            2,
            r"expected 3, 4, 6 or 7 numbers \(x y z \[intensity\] \[r g b\]\) per point, got 2",
        ),
        ("1 2 3 4\n1 2 3\n", 2, "mixed column counts"),
        ("1 2 3\r4 5 6\n", 1, "carriage return"),
        ("", 1, "no point lines"),
        ("# only a comment\n", 2, "no point lines"),
    ],
    ids=["non-numeric", "nan", "width", "mixed", "lone-cr", "empty", "comment-only"],
)
def test_malformed_xyz_names_file_and_line(
    tmp_path: Path, text: str, line: int, fragment: str
) -> None:
    expect_error(write(tmp_path, "bad.xyz", text), line, fragment)


def test_pts_reads_count_and_points(tmp_path: Path) -> None:
    body = "3\n" + "".join(
        f"{x} {y} {z} {i} 10 20 30\n" for (x, y, z), i in zip(POINTS, INTENSITY, strict=True)
    )
    (scan,) = read_scan(write(tmp_path, "cloud.pts", body))
    np.testing.assert_array_equal(scan.points, POINTS)
    np.testing.assert_array_equal(scan.intensity[0], INTENSITY)


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("4\n1 2 3 0\n1 2 3 0\n1 2 3 0\n", 1, "declares 4 points, but the file holds 3"),
        ("three\n1 2 3 0\n", 1, "number of points"),
        ("2\n1 2 3 0\n1 2 3 zero\n", 3, "not a number"),
        ("2\n1 2 3 0 1\n1 2 3 0 1\n", 2, r"expected 3, 4, 6 or 7 numbers .* got 5"),
        ("1\n1 2 inf 0\n", 2, "non-finite"),
    ],
    ids=["truncated", "bad-count", "non-numeric", "width", "inf"],
)
def test_malformed_pts_names_file_and_line(
    tmp_path: Path, text: str, line: int, fragment: str
) -> None:
    expect_error(write(tmp_path, "bad.pts", text), line, fragment)


# --------------------------------------------------------------------------- PLY

PLY_HEAD = (
    "ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\nproperty double y\n"
    "property double z\nproperty float intensity\nend_header\n"
)


def test_ascii_ply_with_intensity(tmp_path: Path) -> None:
    rows = "".join(
        f"{float(x)!r} {float(y)!r} {float(z)!r} {i}\n"
        for (x, y, z), i in zip(POINTS, INTENSITY, strict=True)
    )
    (scan,) = read_scan(write(tmp_path, "cloud.ply", PLY_HEAD.format(n=3) + rows))
    np.testing.assert_array_equal(scan.points, POINTS)
    np.testing.assert_allclose(scan.intensity[0], INTENSITY)


def test_binary_ply_from_trimesh(tmp_path: Path) -> None:
    path = tmp_path / "cloud.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.PointCloud(POINTS)))
    (scan,) = read_scan(path)
    np.testing.assert_allclose(scan.points, POINTS)


def test_mesh_ply_gives_its_vertices(tmp_path: Path) -> None:
    mesh = trimesh.Trimesh(POINTS, [[0, 1, 2]], process=False)
    path = tmp_path / "mesh.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="ascii"))
    (scan,) = read_scan(path)
    np.testing.assert_allclose(scan.points, POINTS)


@pytest.mark.parametrize(
    ("body", "line", "fragment"),
    [
        ("1 2 3 0.5\n1 2 3 0.5\n", 10, "declares 3 vertices, but the file ends first"),
        ("1 2 3 0.5\n1 2 x 0.5\n1 2 3 0.5\n", 10, "not a number"),
        ("1 2 3 0.5\nnan 2 3 0.5\n1 2 3 0.5\n", 10, "non-finite"),
        ("1 2 3 0.5\n1 2 3\n1 2 3 0.5\n", 10, "expected 4 numbers"),
    ],
    ids=["truncated", "non-numeric", "nan", "width"],
)
def test_malformed_ascii_ply_names_file_and_line(
    tmp_path: Path, body: str, line: int, fragment: str
) -> None:
    expect_error(write(tmp_path, "bad.ply", PLY_HEAD.format(n=3) + body), line, fragment)


def test_truncated_binary_ply_and_non_ply(tmp_path: Path) -> None:
    data = trimesh.exchange.ply.export_ply(trimesh.PointCloud(POINTS))
    truncated = tmp_path / "cut.ply"
    truncated.write_bytes(data[:-7])
    expect_error(truncated, None, "PLY cannot be read")
    expect_error(write(tmp_path, "not.ply", "hello\n"), 1, "must start with 'ply'")


def test_binary_ply_with_nan_names_the_vertex(tmp_path: Path) -> None:
    points = POINTS.copy()
    points[1, 2] = np.nan
    path = tmp_path / "nan.ply"
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.PointCloud(points)))
    expect_error(path, None, "vertex 1: non-finite")


# --------------------------------------------------------------------------- E57, LAS


def test_e57_organized_scan_with_pose(tmp_path: Path) -> None:
    pye57 = pytest.importorskip("pye57")
    path = tmp_path / "scan.e57"
    data = {
        "cartesianX": np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        "cartesianY": np.ones(6),
        "cartesianZ": np.full(6, 2.0),
        "intensity": np.linspace(0.0, 1.0, 6),
        "rowIndex": np.array([0, 1, 2, 0, 1, 2], dtype=np.int32),
        "columnIndex": np.array([0, 0, 0, 1, 1, 1], dtype=np.int32),
        "cartesianInvalidState": np.array([0, 0, 2, 0, 0, 0], dtype=np.int8),
    }
    e57 = pye57.E57(str(path), mode="w")
    e57.write_scan_raw(data, rotation=np.array([1.0, 0, 0, 0]), translation=np.array([1, 2, 3.0]))
    e57.close()
    (scan,) = read_scan(path)
    assert scan.shape == (3, 2)
    np.testing.assert_array_equal(scan.valid, [[True, True], [True, True], [False, True]])
    np.testing.assert_array_equal(scan.xyz[..., 0], [[1, 4], [2, 5], [np.nan, 6]])
    np.testing.assert_array_equal(scan.pose[:3, 3], [1, 2, 3])
    truncated = tmp_path / "cut.e57"
    truncated.write_bytes(path.read_bytes()[:2048])
    expect_error(truncated, None, "E57 cannot be opened")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz(tmp_path: Path, suffix: str) -> None:
    laspy = pytest.importorskip("laspy")
    if suffix == ".laz" and not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend (lazrs) installed")
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales = [0.001] * 3
    las = laspy.LasData(header)
    las.x, las.y, las.z = POINTS.T
    las.intensity = (INTENSITY * 65535).astype(np.uint16)
    path = tmp_path / f"cloud{suffix}"
    las.write(str(path))
    (scan,) = read_scan(path)
    np.testing.assert_allclose(scan.points, POINTS, atol=5e-4)
    np.testing.assert_allclose(scan.intensity[0], INTENSITY, atol=1e-4)
    truncated = tmp_path / f"cut{suffix}"
    truncated.write_bytes(path.read_bytes()[:-20])
    expect_error(truncated, None, "LAS cannot be read|declares")


def test_las_fields_equal_laspys_own_scaling(tmp_path: Path) -> None:
    # Records mapped from the file against laspy's scaled coordinates (the oracle):
    # point format 6 with an extra-bytes field between, a georeferenced offset, two
    # stations (one scan each, in ascending id order).
    laspy = pytest.importorskip("laspy")
    rng = np.random.default_rng(4)
    n = 500
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dim(laspy.ExtraBytesParams(name="amplitude", type=np.float32))
    header.scales = [1e-5] * 3
    header.offsets = [500000.0, 5000000.0, 100.0]
    las = laspy.LasData(header)
    las.x = 500000.0 + rng.uniform(0, 5, n)
    las.y = 5000000.0 + rng.uniform(0, 5, n)
    las.z = 100.0 + rng.uniform(0, 1, n)
    las.intensity = rng.integers(0, 65535, n)
    las.point_source_id = np.where(np.arange(n) < 200, 7, 3)
    las.amplitude = rng.uniform(0, 1, n).astype(np.float32)
    path = tmp_path / "stations.las"
    las.write(str(path))
    oracle = laspy.read(str(path))
    scans = read_scan(path)
    assert [s.settings.scanner for s in scans] == ["las:3", "las:7"]
    for scan, station in zip(scans, (3, 7), strict=True):
        mine = oracle.point_source_id == station
        np.testing.assert_array_equal(scan.points, oracle.xyz[mine])
        np.testing.assert_array_equal(scan.intensity[0], oracle.intensity[mine] / 65535.0)
    cut = tmp_path / "cut.las"
    cut.write_bytes(path.read_bytes()[: -header.point_format.size * 2 - 1])
    expect_error(cut, None, f"header declares {n} points, but {n - 3} could be read")


def test_missing_optional_library_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "pye57", None)  # import now raises ImportError
    path = write(tmp_path, "scan.e57", "not really")
    expect_error(path, None, "optional package 'pye57'")
    assert ".e57" not in available_suffixes()
    assert {".ptx", ".xyz", ".pts"} <= set(available_suffixes())


# --------------------------------------------------------------------------- dispatch


def test_ptx_through_read_scan(tmp_path: Path) -> None:
    valid = np.array([[True, False], [True, True]])
    xyz = np.where(valid[..., None], np.arange(12.0).reshape(2, 2, 3) + 1, np.nan)
    path = tmp_path / "scan.ptx"
    write_ptx(path, [Scan(xyz, np.full((2, 2), 0.5), valid)] * 2)
    scans = read_scan(path)
    assert len(scans) == 2
    np.testing.assert_array_equal(scans[1].valid, valid)
    np.testing.assert_allclose(scans[1].points, xyz[valid])


def test_unknown_suffix_and_missing_file(tmp_path: Path) -> None:
    expect_error(write(tmp_path, "scan.doc", "x"), None, "unknown scan file type '.doc'")
    expect_error(tmp_path / "gone.xyz", None, "cannot read the file")
