"""Registration of a scan to its reference scan: the move recovered where the scene's
surroundings fix it, refused where a flat face alone cannot, bad input named."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from crackwatch.daemon import registration
from crackwatch.daemon.registration import Scales, prepare, register
from crackwatch.drivers.errors import GeometryError, InputError
from crackwatch.sim.moves import ScannerMove, with_room
from crackwatch.sim.scene import default_scene
from crackwatch.sim.series import Series, simulate_series
from crackwatch.sim.variations import Variation

pytestmark = pytest.mark.skipif(not registration.available(), reason="needs small_gicp")

STEP_MRAD = 3.0
NOISE_M = 0.3e-3
SPACING_M = STEP_MRAD * 1e-3 * 1.0
SCALES = Scales(SPACING_M, NOISE_M)
JUMP = ScannerMove(jump_after=1, jump_mrad=5.0, jump_mm=10.0)


def series_scans(scene, move=JUMP, scans=2):
    series = Series(scans, move=move)
    taken = simulate_series(scene, series, variation=Variation(step_mrad=STEP_MRAD))
    return [scan for scan, _ in taken], series


def true_transform(series: Series, index: int) -> np.ndarray:
    """Scan `index`'s frame onto scan 0's (the scene's): p0 = R p + origin."""
    rotvec, origin = series.scanner_pose(index, seed=0)
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    transform[:3, 3] = origin
    return transform


def errors(found: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(truth) @ found
    return Rotation.from_matrix(d[:3, :3]).magnitude(), float(np.linalg.norm(d[:3, 3]))


def test_a_jump_is_recovered_where_the_surroundings_fix_it() -> None:
    (reference, moved), series = series_scans(with_room(default_scene()))
    prepared = prepare(reference.points, SCALES)
    assert prepared.problem is None
    found = register(prepared, moved.points, SCALES)
    assert found.problem() is None
    # The transform within the noise: a tenth of a spacing in translation and its
    # angle over the scan's 1 m extent.
    rotation_error, translation_error = errors(found.transform, true_transform(series, 1))
    assert translation_error < SPACING_M / 10
    assert rotation_error < SPACING_M / 10 / 1.0
    assert found.translation_m == pytest.approx(10e-3, abs=SPACING_M / 10)
    assert found.rotation_rad == pytest.approx(5e-3, abs=SPACING_M / 10)
    assert re.fullmatch(
        r"scanner moved 10\.0 mm / [45]\.\d mrad since its reference scan", found.describe()
    )
    assert found.moved(registration.MoveTolerance())
    assert found.overlap > 0.9
    np.testing.assert_allclose(found.apply(moved.points[:3]), (
        moved.points[:3] @ true_transform(series, 1)[:3, :3].T + true_transform(series, 1)[:3, 3]
    ), atol=SPACING_M / 10)  # fmt: skip


def test_a_still_scan_registers_to_no_move() -> None:
    (reference, again), _ = series_scans(with_room(default_scene()), move=ScannerMove())
    found = register(prepare(reference.points, SCALES), again.points, SCALES)
    assert found.problem() is None
    assert not found.moved(registration.MoveTolerance())
    assert found.translation_m < SPACING_M / 10
    # A still scan's residual is the noise's: two noisy surfaces, median |gap| 0.95 sigma.
    assert 0.5 * NOISE_M < found.residual_m < 1.5 * NOISE_M


def test_a_flat_face_alone_does_not_register() -> None:
    (reference, moved), _ = series_scans(default_scene())
    prepared = prepare(reference.points, SCALES)
    assert "the reference scan does not fix the scanner's pose" in (prepared.problem or "")
    found = register(prepared, moved.points, SCALES)
    assert found.residual_m <= found.residual_limit_m, "the residual cannot see a slide"
    assert "does not fix the scanner's pose" in (found.problem() or "")
    assert not found.registered


def test_a_scan_of_something_else_does_not_register() -> None:
    (reference,), _ = series_scans(with_room(default_scene()), move=ScannerMove(), scans=1)
    plain = default_scene()
    elsewhere = replace(plain, panel=replace(plain.panel, center_x_m=0.3, distance_m=1.6))
    (other,), _ = series_scans(elsewhere, ScannerMove(), 1)
    found = register(prepare(reference.points, SCALES), other.points, SCALES)
    assert found.problem() is not None


def test_bad_input_is_named() -> None:
    (reference,), _ = series_scans(with_room(default_scene()), move=ScannerMove(), scans=1)
    prepared = prepare(reference.points, SCALES)
    with pytest.raises(GeometryError, match="the scan has 12 points outside its breaks"):
        register(prepared, reference.points[:12], SCALES)
    with pytest.raises(GeometryError, match="the scan has 0 points"):
        register(prepared, np.full((50, 3), np.nan), SCALES)
    with pytest.raises(GeometryError, match=r"an \(n, 3\) array"):
        register(prepared, reference.points[:, :2], SCALES)
    with pytest.raises(GeometryError, match="positive spacing_m"):
        Scales(0.0, NOISE_M)


def test_without_small_gicp_registration_says_what_to_install(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(registration, "small_gicp", None)
    assert not registration.available()
    with pytest.raises(InputError, match=r"crackwatch\[registration\]"):
        prepare(np.zeros((200, 3)), SCALES)


def slowfit_quality(
    cloud: np.ndarray, normals: np.ndarray, points: np.ndarray, reach_m: float
) -> tuple[float, float]:
    """The residual and overlap of points already in the reference's frame, one point at a
    time, nearest neighbours by brute force."""
    gaps, matched = [], 0
    for p in points:
        distances = np.sqrt(((cloud - p) ** 2).sum(axis=1))
        k = int(np.argmin(distances))
        if distances[k] <= reach_m:
            matched += 1
            gaps.append(abs(float(np.dot(p - cloud[k], normals[k]))))
    return (float(np.median(gaps)) if gaps else math.inf), matched / len(points)


def testfit_quality_against_a_slow_reference() -> None:
    (reference, moved), series = series_scans(with_room(default_scene()))
    prepared = prepare(reference.points, SCALES)
    fine = prepared.levels[-1]
    rng = np.random.default_rng(0)
    # The moved scan brought into the reference's centred frame, less a small slip, so
    # that some points fall out of reach.
    truth = true_transform(series, 1)
    points = moved.points[rng.choice(len(moved.points), 400, replace=False)]
    centred = points @ truth[:3, :3].T + truth[:3, 3] - prepared.centroid_m
    slip = np.eye(4)
    slip[:3, 3] = (0.0, 2 * SPACING_M, 0.0)
    fast = registration.fit_quality(fine, centred, slip, fine.reach_m)
    cloud, normals = fine.cloud.points()[:, :3], fine.cloud.normals()[:, :3]
    slow = slowfit_quality(cloud, normals, centred + slip[:3, 3], fine.reach_m)
    assert 0.0 < slow[1] < 1.0
    assert fast == pytest.approx(slow, rel=1e-9)
