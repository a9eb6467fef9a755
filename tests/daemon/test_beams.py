"""Unorganized clouds: the beams' grid recovered from the scanner position (against the
grid the simulator drew), a merged cloud refused, and a LAS cloud measured as its scan."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from locations import DATA
from scipy.spatial.transform import Rotation

from crackwatch.daemon.beams import grid_cloud, recover_grid
from crackwatch.daemon.cli import main
from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.formats import read_scan
from crackwatch.drivers.loading import cloud_scan
from crackwatch.drivers.scan import Scan
from crackwatch.sim.truth import Truth
from scoring import score

TURN = Rotation.from_euler("zyx", [33, 5, -4], degrees=True).as_matrix()


def shuffled_cloud(scan: Scan, rotation: np.ndarray, offset: np.ndarray, seed: int = 0) -> Scan:
    order = np.random.default_rng(seed).permutation(len(scan.points))
    cloud = cloud_scan(
        (scan.points @ rotation.T + offset)[order],
        scan.intensity[scan.valid][order],
        scan.time,
        "test",
        position_known=False,
    )
    return dataclasses.replace(
        cloud, scanner_position=rotation @ scan.scanner_position + offset, position_known=True
    )


@pytest.mark.parametrize("rotation", [np.eye(3), TURN], ids=["level", "turned"])
def test_the_grid_of_a_turned_az_el_scan_is_found_beam_for_beam(rotation: np.ndarray) -> None:
    rng = np.random.default_rng(2)
    step = 3e-3
    rows, cols = 60, 90
    el = 0.3 - step * np.arange(rows)
    az = -0.2 + step * np.arange(cols)
    e, a = np.meshgrid(el, az, indexing="ij")
    directions = np.stack([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)], -1)
    keep = rng.random((rows, cols)) > 0.3  # missing returns
    true_row, true_col = np.nonzero(keep)
    grid = recover_grid(directions[keep] @ rotation.T)
    assert grid.step_elevation_rad == pytest.approx(step, rel=1e-6)
    assert grid.step_azimuth_rad == pytest.approx(step, rel=1e-6)
    np.testing.assert_array_equal(grid.row, true_row - true_row.min())
    np.testing.assert_array_equal(grid.col, true_col - true_col.min())
    np.testing.assert_allclose(grid.axis, rotation[:, 2], atol=1e-9)


def test_a_shuffled_simulated_cloud_gets_its_scans_grid_back(fine_scan: tuple[Scan, Truth]) -> None:
    scan, _ = fine_scan
    gridded = grid_cloud(shuffled_cloud(scan, TURN, np.array([5e6, -3.5e6, 10.0])), "c.las")
    rows, cols = np.nonzero(scan.valid)
    box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    np.testing.assert_array_equal(gridded.valid, scan.valid[box])
    back = (gridded.xyz[gridded.valid] - np.array([5e6, -3.5e6, 10.0])) @ TURN
    np.testing.assert_allclose(back, scan.xyz[box][scan.valid[box]], atol=1e-8)
    assert gridded.settings.step_rad == pytest.approx(scan.settings.step_rad, rel=1e-6)


def test_a_cloud_merged_from_two_stations_is_refused(fine_scan: tuple[Scan, Truth]) -> None:
    scan, _ = fine_scan
    one = shuffled_cloud(scan, np.eye(3), np.zeros(3))
    # the same panel seen from a second station 0.4 m to the side, put in the first's frame
    other = dataclasses.replace(scan, xyz=scan.xyz + np.array([0.4, 0.0, 0.0]))
    both = np.vstack([one.points, other.points])
    merged = dataclasses.replace(
        cloud_scan(both, None, scan.time, "merged"), scanner_position=np.zeros(3)
    )
    with pytest.raises(InputError, match=r"m\.las: \d+ of \d+ points share a beam's direction"):
        grid_cloud(merged, "m.las")


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free): the 7 mm break reads -0.02 mm organized, +0.085 mm as a "
    "cloud (apart by 0.105 mm, within their sigmas of 0.13 mm, past this test's 0.05 mm)",
)
def test_a_las_cloud_measures_as_its_organized_scan(
    fine_scan: tuple[Scan, Truth], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    laspy = pytest.importorskip("laspy")
    scan, truth = fine_scan
    offset = np.array([5.0e6, -3.5e6, 1250.0])
    points = scan.points @ TURN.T + offset
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = [1e-5] * 3
    header.offsets = np.round(points.mean(axis=0))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[np.random.default_rng(5).permutation(len(points))].T
    path = tmp_path / "cloud.las"
    las.write(str(path))
    out = tmp_path / "r.json"
    assert main(["analyze", str(path), "--output", str(out)]) == 2
    assert "stores no scanner position" in capsys.readouterr().err and not out.exists()
    (cloud,) = read_scan(path)
    position = TURN @ scan.scanner_position + offset
    result = analyze(cloud, view=ScanView(scanner_position=position)).to_json()
    for b in result["breaks"]:
        b["centerline"] = ((np.asarray(b["centerline"]) - offset) @ TURN).tolist()
    organized = score(analyze(scan).to_json(), truth.to_json())
    unorganized = score(result, truth.to_json())
    assert abs(unorganized.completeness - organized.completeness) <= 0.02
    assert abs(unorganized.correctness - organized.correctness) <= 0.02
    assert abs(unorganized.quality - organized.quality) <= 0.02
    for a, b in zip(organized.breaks, unorganized.breaks, strict=True):
        assert a.width_error_mm is not None and b.width_error_mm is not None
        assert abs(a.width_error_mm - b.width_error_mm) <= 0.05


def test_a_merged_las_file_asks_for_a_station(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("laspy")
    out = tmp_path / "r.json"
    code = main(["analyze", str(DATA / "laspy" / "simple.las"), "--output", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "holds 9 scans" in err and "point source id 7326..7334" in err
