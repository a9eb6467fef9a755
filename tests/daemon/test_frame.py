"""The local frame: a scan moved far from the origin and turned measures the same, its
centrelines come back in the file's frame; scanner positions a cloud cannot have."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from locations import DATA
from scipy.spatial.transform import Rotation

from crackwatch.daemon.cli import main
from crackwatch.daemon.frame import LONGEST_RANGE_M, ScanView, check_range, local_frame
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan
from crackwatch.sim.truth import Truth


def moved(scan: Scan, rotation: np.ndarray, offset: np.ndarray) -> Scan:
    return dataclasses.replace(
        scan,
        xyz=scan.xyz @ rotation.T + offset,
        scanner_position=rotation @ scan.scanner_position + offset,
    )


@pytest.mark.slow
def test_a_georeferenced_turned_scan_measures_the_same(fine_scan: tuple[Scan, Truth]) -> None:
    scan, _ = fine_scan
    rotation = Rotation.from_euler("zyx", [33, 5, -4], degrees=True).as_matrix()
    offset = np.array([5.0e6, -3.5e6, 123.0])
    near = analyze(scan)
    far = analyze(moved(scan, rotation, offset))
    np.testing.assert_array_equal(far.frame.offset_m, [4999999.0, -3499999.0, 123.0])
    assert len(near.measurement.breaks) == len(far.measurement.breaks) == 2
    for a, b in zip(near.measurement.breaks, far.measurement.breaks, strict=True):
        assert b.width_median_m == pytest.approx(a.width_median_m, abs=1e-9)
        # in the file's frame: the near scan's centreline moved the same way
        np.testing.assert_allclose((b.centerline_m - offset) @ rotation, a.centerline_m, atol=1e-8)
    doc = far.to_json()
    assert doc["region"]["given"] is None and "whole scan" in doc["region"]["surface"]
    assert doc["frame"]["offset_m"] == [4999999.0, -3499999.0, 123.0]
    assert abs(doc["breaks"][0]["centerline"][0][0] - 5.0e6) < 100
    mesh = far.mesh_in_file_frame()
    assert abs(mesh.vertices[:, 0].mean() - 5.0e6) < 100
    assert np.abs(far.shape.mesh.vertices).max() < 100  # reconstructed in the local frame


def test_local_frame_is_a_round_translation_of_the_points() -> None:
    xyz = np.array([[[637012.24, 849028.31, 431.66], [637013.0, 849029.0, 432.5]]])
    scan = Scan(xyz, np.zeros((1, 2)), np.ones((1, 2), dtype=bool), scanner_position=xyz[0, 0])
    local, frame = local_frame(scan)
    np.testing.assert_array_equal(frame.offset_m, [637013.0, 849029.0, 432.0])
    np.testing.assert_allclose(local.points + frame.offset_m, scan.points, rtol=0, atol=1e-9)
    np.testing.assert_allclose(local.scanner_position + frame.offset_m, xyz[0, 0], atol=1e-9)


def test_points_beyond_any_scanners_reach_are_refused_with_the_distance() -> None:
    xyz = np.array([[[LONGEST_RANGE_M * 1.5, 0.0, 0.0], [LONGEST_RANGE_M * 1.5, 1.0, 0.0]]])
    scan = Scan(xyz, np.zeros((1, 2)), np.ones((1, 2), dtype=bool))
    with pytest.raises(InputError, match=r"f\.ptx: the points lie a median 15 km from the scanner"):
        check_range(scan, "f.ptx")
    check_range(
        dataclasses.replace(scan, scanner_position=np.array([0.0, 0.0, 0.0]) + xyz[0, 0]), "f"
    )


def test_pdal_georeferenced_ptx_is_refused_not_measured_from_the_origin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = DATA / "pdal" / "1.2-with-color.ptx"
    out = tmp_path / "r.json"
    code = main(["analyze", str(source), "--output", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert f"{source}: the points lie a median 1,0" in err
    assert "--scanner-position" in err and len(err.strip().splitlines()) == 1


def test_a_cloud_without_a_position_is_refused_until_one_is_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = DATA / "pdal" / "test.pts"
    out = tmp_path / "r.json"
    code = main(["analyze", str(source), "--output", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert f"{source}: the file stores no scanner position; give it with --scanner-position" in err
    with pytest.raises(SystemExit):
        main(["analyze", str(source), "--output", str(out), "--scanner-position", "1,2"])
    assert "expected X,Y,Z" in capsys.readouterr().err


def test_analyze_takes_the_scanner_position_for_a_cloud(fine_scan: tuple[Scan, Truth]) -> None:
    scan, _ = fine_scan
    view = ScanView(scanner_position=np.array([np.nan, 0.0, 0.0]), source="c.xyz")
    with pytest.raises(InputError, match=r"c\.xyz: the scanner position must be 3 finite numbers"):
        analyze(scan, view=view)
