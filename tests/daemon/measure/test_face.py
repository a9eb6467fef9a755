"""The monitored face of a whole scan (measure/face.py): the beams' local noise against a slow
patch-by-patch oracle, the largest plane of a room, and the libE57 pump room with and without
a region."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from locations import DATA
from scipy.spatial import cKDTree
from scipy.stats import chi2

from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.measure.face import LOCAL_POINTS, fit_face, local_noise_m
from crackwatch.daemon.measure.reference import fit_reference_plane
from crackwatch.daemon.pipeline import analyze
from crackwatch.daemon.region import parse_region
from crackwatch.drivers.formats import read_scan

PUMP_ROOM = DATA / "pye57" / "pumpAVisualReferenceImage.e57"
# A patch of the pump room's floor with nothing standing on it (the file's frame, metres).
FLOOR_PATCH = "0.2,-2.8,-2.2,1.2,-2.0,-1.6"


def grid_plane(
    normal: tuple[float, float, float], offset_m: float, side_m: float, spacing_m: float
) -> np.ndarray:
    """Points on a square of the plane n . p = offset, at `spacing_m`, centred under the normal."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    e1 = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    ticks = np.arange(-side_m / 2, side_m / 2, spacing_m)
    u, v = (a.reshape(-1, 1) for a in np.meshgrid(ticks, ticks))
    return n * offset_m + u * e1 + v * e2


def slow_local_noise_m(points: np.ndarray, pick: np.ndarray) -> float:
    """Patch by patch: an SVD of each sampled beam's neighbourhood, its smallest singular value."""
    tree = cKDTree(points)
    residuals = []
    for i in pick:
        _, near = tree.query(points[i], k=LOCAL_POINTS)
        patch = points[near] - points[near].mean(axis=0)
        residuals.append(np.linalg.svd(patch, compute_uv=False)[-1] ** 2)
    return float(np.sqrt(np.median(residuals) / chi2.median(LOCAL_POINTS - 3)))


def test_local_noise_matches_the_slow_oracle_and_the_noise_put_in() -> None:
    rng = np.random.default_rng(1)
    plane = grid_plane((0.1, 1.0, 0.0), 1.0, 0.3, 0.002)
    points = plane + rng.normal(0.0, 0.4e-3, plane.shape[0])[:, None] * np.array([0.1, 1.0, 0.0])
    noise = local_noise_m(points, cKDTree(points), seed=0)
    pick = np.random.default_rng(0).choice(len(points), size=min(len(points), 2000), replace=False)
    assert noise == pytest.approx(slow_local_noise_m(points, pick), rel=1e-9)
    assert noise == pytest.approx(0.4e-3, rel=0.15)


def test_a_panel_that_holds_the_scan_is_the_reference_fit_unchanged() -> None:
    rng = np.random.default_rng(2)
    panel = grid_plane((0.0, 1.0, 0.0), 1.0, 0.4, 0.002)
    wall = grid_plane((0.0, 1.0, 0.0), 2.0, 0.5, 0.008)
    points = np.vstack([panel, wall]) + rng.normal(0.0, 0.3e-3, (len(panel) + len(wall), 3))
    face = fit_face(points, np.zeros(3))
    reference = fit_reference_plane(points, np.zeros(3))
    assert not face.largest_plane
    np.testing.assert_array_equal(face.plane.normal, reference.normal)
    assert face.plane.noise_sigma_m == reference.noise_sigma_m
    assert "dominant plane" in face.statement()


def test_a_room_without_a_dominant_surface_gives_its_largest_plane() -> None:
    rng = np.random.default_rng(3)
    floor = grid_plane((0.0, 0.0, -1.0), 1.5, 1.2, 0.01)  # 30 % of the beams
    walls = [
        grid_plane((1.0, 0.0, 0.0), 2.0, 1.0, 0.009),
        grid_plane((0.0, 1.0, 0.0), 2.5, 1.0, 0.01),
        grid_plane((0.6, 0.8, 0.0), 1.8, 0.9, 0.01),
    ]
    clutter = rng.uniform(-1.0, 1.0, (2000, 3))
    points = np.vstack([floor, *walls, clutter])
    points += rng.normal(0.0, 0.5e-3, points.shape)
    assert len(floor) / len(points) < 0.4
    face = fit_face(points, np.zeros(3))
    assert face.largest_plane
    assert abs(face.plane.normal @ np.array([0.0, 0.0, -1.0])) > 0.999
    assert face.plane.noise_sigma_m == pytest.approx(0.5e-3, rel=0.2)
    assert face.share == pytest.approx(len(floor) / len(points), abs=0.03)
    assert "largest plane" in face.statement()


@pytest.fixture(scope="module")
def pump_room() -> object:
    (scan,) = read_scan(PUMP_ROOM)
    return scan


@pytest.mark.slow
def test_the_pump_room_without_a_region_is_measured_on_its_floor_and_says_so(
    pump_room: object, tmp_path: Path
) -> None:
    result = analyze(pump_room).to_json(str(PUMP_ROOM))  # type: ignore[arg-type]
    statement = result["region"]["surface"]
    assert statement.startswith("the largest plane of the scan") and "--region" in statement
    # The floor, z up in the file: not the whole room (a "face" of 264 mm noise before).
    assert abs(result["reference"]["normal"][2]) > 0.999
    assert result["reference"]["noise_sigma_mm"] < 3.0
    # Nothing a metre deep: what is left are the floor's own shallow dips, if any.
    assert all(b["depth_mm"] < 20.0 for b in result["breaks"])


def test_the_pump_rooms_floor_patch_as_a_region_has_no_breaks(pump_room: object) -> None:
    view = ScanView(region=parse_region(FLOOR_PATCH), source=str(PUMP_ROOM))
    result = analyze(pump_room, view=view).to_json(str(PUMP_ROOM))  # type: ignore[arg-type]
    assert result["breaks"] == []
    assert result["reference"]["panel_points"] > 5000
    assert result["reference"]["noise_sigma_mm"] < 2.0
