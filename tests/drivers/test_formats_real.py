"""The readers on real files written by other programs (tests/data/*, each folder with its
source and licence): counts and values as the files hold them."""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from locations import DATA

from crackwatch.daemon.measure.footprint import beam_mouths
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import GeometryError, ScanFormatError
from crackwatch.drivers.formats import read_scan
from crackwatch.drivers.scan import Scan


@pytest.mark.parametrize(
    ("name", "count", "first", "last", "intensity"),
    [
        # 3 columns; the header says 8 and PDAL reads 8 of the file's 9 lines
        ("bunny_8.pts", 8, [-0.037829, 0.12794, 0.004474], [0.033213, 0.112692, 0.027686], None),
        (
            "site_56_8.pts",
            8,
            [6691.797611, 17.347517, 1203.033447],
            [6728.512429, 35.903329, -14.709473],
            (-255, -1207),
        ),
        (
            "test.pts",
            19,
            [3.980972, -2.006119, -0.010086],
            [-19.501053, -24.533554, -1.533951],
            (-1035, None),
        ),
        (
            "autzen.pts",
            10,
            [636110.300003, 849345.050003, 512.139999],
            [636125.879990, 848971.060013, 428.050003],
            (-1613, -698),
        ),
    ],
)
def test_pdal_pts_of_3_4_and_7_columns(
    name: str, count: int, first: list[float], last: list[float], intensity: tuple | None
) -> None:
    (scan,) = read_scan(DATA / "pdal" / name)
    assert scan.shape == (1, count) and scan.valid.all()
    np.testing.assert_array_equal(scan.points[0], first)
    np.testing.assert_array_equal(scan.points[-1], last)
    if intensity is None:
        np.testing.assert_array_equal(scan.intensity, 0.0)
    else:
        assert scan.intensity[0, 0] == intensity[0]
        if intensity[1] is not None:
            assert scan.intensity[0, -1] == intensity[1]
    assert not scan.position_known


def test_pts_with_more_lines_than_declared_warns_with_file_and_line(
    caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level(logging.WARNING):
        read_scan(DATA / "pdal" / "bunny_8.pts")
    assert "bunny_8.pts:1: header declares 8 points, the file holds 9" in caplog.text


def test_pdal_ptx_georeferenced_and_transformed() -> None:
    (scan,) = read_scan(DATA / "pdal" / "1.2-with-color.ptx")
    assert scan.shape == (71, 15) and scan.valid.sum() == 1065
    np.testing.assert_array_equal(scan.points[0], [637012.24, 849028.31, 431.66])
    assert scan.intensity[0, 0] == 0.034912
    first, second = read_scan(DATA / "pdal" / "multiple-and-transform.ptx")
    assert first.shape == (2, 2) and second.shape == (1, 4)
    np.testing.assert_array_equal(first.pose[:3, 3], [600000.0, 800000.0, 400.0])
    np.testing.assert_array_equal(first.pose[2, 2], 2.0)
    np.testing.assert_array_equal(first.xyz[0, 0], [37012.24, 49028.31, 15.83])
    (scan,) = read_scan(DATA / "pdal" / "complex-transform.ptx")
    assert scan.shape == (6, 2) and scan.valid.sum() == 4
    np.testing.assert_allclose(scan.pose[:3, 3], [-3.028748, -3.819741, -1.384333])


def test_pump_room_e57_is_a_grid_with_its_step() -> None:
    (scan,) = read_scan(DATA / "pye57" / "pumpAVisualReferenceImage.e57")
    assert scan.shape == (1074, 345)
    assert scan.valid.sum() == 155201
    # the file's first point: row 267 of column 0
    np.testing.assert_allclose(scan.xyz[267, 0], [1.702286, -3.193588, -1.841843], atol=1e-9)
    assert scan.valid[267, 0] and scan.intensity[267, 0] == pytest.approx(0.45655692, abs=1e-7)
    assert scan.position_known and scan.settings.scanner == "e57"
    # the step from the beams: the median angle between column neighbours, checked here
    # against a slow pass over every vertical pair of the grid
    up = scan.valid[1:] & scan.valid[:-1]
    a = scan.xyz[1:][up] / np.linalg.norm(scan.xyz[1:][up], axis=1, keepdims=True)
    b = scan.xyz[:-1][up] / np.linalg.norm(scan.xyz[:-1][up], axis=1, keepdims=True)
    every = float(np.median(np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))))
    assert scan.settings.step_rad == pytest.approx(every, rel=0.02)
    assert 1e-4 < scan.settings.step_rad < 1e-2


def test_e57_with_cloudcompare_normals_reads_its_points() -> None:
    (scan,) = read_scan(DATA / "pye57" / "testWithNormals.e57")
    np.testing.assert_array_equal(scan.points, [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    assert not scan.position_known  # no pose, no grid


def test_e57_pose_and_multi_scan_files() -> None:
    (scan,) = read_scan(DATA / "pye57" / "translationWithoutRotation.e57")
    np.testing.assert_array_equal(scan.pose[:3, 3], [4.0, 5.0, 6.0])
    np.testing.assert_array_equal(scan.pose[:3, :3], np.eye(3))
    assert len(scan.points) == 4 and scan.position_known
    np.testing.assert_array_equal(scan.points[-1], [1.0, 1.0, 0.0])
    a, b = read_scan(DATA / "pdal" / "A_B.e57")
    assert len(a.points) == 2 and len(b.points) == 4
    np.testing.assert_allclose(a.points[0], [-42.6395, 1.8726, 0.6667], atol=1e-4)
    one, other = read_scan(DATA / "pdal" / "A_B_different_dims.e57")
    assert one.intensity[0, 0] == pytest.approx(0.75964826, abs=1e-7)
    assert other.intensity[0, 0] == 0.0  # this scan has colour and no intensity


@pytest.mark.parametrize("name", ["simple.las", "simple.laz"])
def test_laspy_merged_cloud_splits_by_point_source_id(name: str) -> None:
    laspy = pytest.importorskip("laspy")
    if name.endswith(".laz") and not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend")
    scans = read_scan(DATA / "laspy" / name)
    assert [s.settings.scanner for s in scans] == [f"las:{i}" for i in range(7326, 7335)]
    assert sum(len(s.points) for s in scans) == 1065
    assert len(scans[0].points) == 44
    np.testing.assert_allclose(scans[0].points[0], [637012.24, 849028.31, 431.66], atol=1e-9)
    assert scans[0].intensity[0, 0] == pytest.approx(143 / 65535)
    assert not any(s.position_known for s in scans)


def test_spherical_only_e57_is_read_as_cartesian(tmp_path: Path) -> None:
    """No real spherical-only file with a licence was found; this one is written through
    libE57Format's own node API (pye57 writes cartesian only)."""
    pye57 = pytest.importorskip("pye57")
    libe57 = pye57.libe57
    path = tmp_path / "spherical.e57"
    fields = ("sphericalRange", "sphericalAzimuth", "sphericalElevation", "sphericalInvalidState")
    values = [
        np.array([2.0, 3.0, 4.0]),
        np.array([0.0, np.pi / 2, np.pi]),
        np.array([0.0, 0.0, np.pi / 6]),
        np.array([0, 0, 2]),
    ]
    e57 = pye57.E57(str(path), mode="w")
    image = e57.image_file
    scan_node = libe57.StructureNode(image)
    scan_node.set("guid", libe57.StringNode(image, "{spherical-test}"))
    proto = libe57.StructureNode(image)
    for field in fields[:3]:
        proto.set(field, libe57.FloatNode(image, 0.0, libe57.E57_DOUBLE, -10.0, 10.0))
    proto.set(fields[3], libe57.IntegerNode(image, 0, 0, 2))
    points = libe57.CompressedVectorNode(image, proto, libe57.VectorNode(image, True))
    scan_node.set("points", points)
    e57.data3d.append(scan_node)
    arrays, buffers = e57.make_buffers(list(fields), 3)
    for field, value in zip(fields, values, strict=True):
        arrays[field][:] = value
    writer = points.writer(buffers)
    writer.write(3)
    writer.close()
    e57.close()
    (scan,) = read_scan(path)
    np.testing.assert_allclose(scan.points, [[2.0, 0.0, 0.0], [0.0, 3.0, 0.0]], atol=1e-12)


def test_footprint_error_says_what_a_beam_area_needs() -> None:
    # a 3 x 4 grid whose odd columns returned nothing: every beam has its column
    # neighbours, none has its row neighbours
    rows, cols = 3, 4
    valid = np.zeros((rows, cols), dtype=bool)
    valid[:, ::2] = True
    el, az = np.meshgrid(np.arange(rows) * 0.01, np.arange(cols) * 0.01, indexing="ij")
    xyz = np.stack([np.sin(az), np.ones_like(az), np.sin(el)], axis=-1) * 5.0
    xyz[~valid] = np.nan
    scan = Scan(xyz, np.zeros((rows, cols)), valid)
    plane = ReferencePlane(np.array([0.0, 1.0, 0.0]), np.array([0.0, 5.0, 0.0]), 1e-3, 6)
    with pytest.raises(
        GeometryError, match="neighbours on both sides in its column and in its row"
    ):
        beam_mouths(scan, plane)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_get_the_mode_of_an_ordinary_file(tmp_path: Path, umask: int) -> None:
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "result.json", "{}\n")
        with open(tmp_path / "ordinary.json", "w") as f:
            f.write("{}\n")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "result.json").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "ordinary.json").stat().st_mode) == 0o666 & ~umask


def test_e57_with_two_points_in_one_cell_is_refused(tmp_path: Path) -> None:
    pye57 = pytest.importorskip("pye57")
    path = tmp_path / "twice.e57"
    data = {
        "cartesianX": np.array([1.0, 2.0, 3.0]),
        "cartesianY": np.ones(3),
        "cartesianZ": np.ones(3),
        "rowIndex": np.array([0, 1, 1], dtype=np.int32),
        "columnIndex": np.array([0, 0, 0], dtype=np.int32),
    }
    e57 = pye57.E57(str(path), mode="w")
    e57.write_scan_raw(data)
    e57.close()
    with pytest.raises(ScanFormatError, match="scan 1: two points share one row and column"):
        read_scan(path)
