"""A scanner that moves between scans, and the surroundings a scan registers on: every
moved point lies on the scene's surfaces, the truth moves with the scanner, the moves
have the sizes asked for, and bad values are refused."""

from __future__ import annotations

import datetime as dt
import itertools
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from crackwatch.daemon.cli import main
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.ptx import read_ptx
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.instrument import ScanOptions, simulate_scan
from crackwatch.sim.moves import ScannerMove, with_room
from crackwatch.sim.raycast import Surface, cast_detailed
from crackwatch.sim.scene import default_scene
from crackwatch.sim.series import Series, simulate_series
from crackwatch.sim.surroundings import Plane, first_plane_hit, room

AT = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
POSE_RAD = (0.003, -0.002, 0.004)
POSITION_M = (0.01, -0.005, 0.008)


def quiet_room():
    return with_room(replace(default_scene(), range_noise_m=0.0))


def to_scene(points: np.ndarray, pose_rad, position_m) -> np.ndarray:
    """Scanner-frame points (n, 3) of a scanner at the pose into the scene's frame."""
    return points @ Rotation.from_rotvec(pose_rad).as_matrix().T + np.asarray(position_m)


def test_a_moved_scan_lies_on_the_scene_where_the_scanner_stood() -> None:
    scene = quiet_room()
    options = ScanOptions(pose_rad=POSE_RAD, position_m=POSITION_M)
    scan, truth = simulate_scan(scene, AT, step_rad=4e-3, options=options)
    world = to_scene(scan.xyz[scan.valid], POSE_RAD, POSITION_M)
    rays = world - np.asarray(POSITION_M)
    hits = cast_detailed(rays, scene, AT, origin_m=np.asarray(POSITION_M))
    assert np.all(hits.surface != Surface.NONE)
    np.testing.assert_allclose(hits.range_m, np.linalg.norm(rays, axis=1), atol=1e-9)
    # Face points on the face plane; the rest on the wall behind, the floor or the side wall.
    face = hits.surface == Surface.FACE
    depth = scene.frame.from_scanner(world[face])[:, 2]
    assert np.abs(depth).max() < 1e-9
    planes = (Plane((0.0, 1.0, 0.0), scene.background_distance_m), *scene.surroundings)
    background = world[hits.surface == Surface.BACKGROUND]
    gaps = np.abs(
        background @ np.array([p.normal for p in planes]).T - [p.offset_m for p in planes]
    )
    on = gaps.min(axis=1) < 1e-9
    assert on.all()
    # The floor and the side wall are in view, each with many points.
    seen = np.bincount(gaps.argmin(axis=1), minlength=len(planes))
    assert (seen[1:] > 100).all(), seen
    # The truth is in the moved scanner's frame.
    start = np.asarray(truth.grooves[0].start_m)
    nominal = simulate_scan(scene, AT, step_rad=4e-3)[1].grooves[0].start_m
    np.testing.assert_allclose(to_scene(start[None], POSE_RAD, POSITION_M)[0], nominal, atol=1e-12)


def test_still_scans_are_unchanged_by_the_origin_argument() -> None:
    scene = default_scene()
    plain = simulate_scan(scene, AT, step_rad=5e-3)[0]
    at_origin = simulate_scan(scene, AT, step_rad=5e-3, options=ScanOptions(position_m=(0, 0, 0)))
    np.testing.assert_array_equal(plain.xyz, at_origin[0].xyz)


def test_first_plane_hit_against_a_loop_over_planes() -> None:
    rng = np.random.default_rng(3)
    planes = room(default_scene().panel.corners_m())
    planes = (Plane((0.0, 1.0, 0.0), 2.5), *planes)
    directions = rng.standard_normal((300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origins = rng.normal(0.0, 0.01, (300, 3))
    t, which = first_plane_hit(origins, directions, planes)
    for i in range(300):
        best, best_k = np.inf, -1
        for k, p in enumerate(planes):
            towards = float(np.dot(directions[i], p.normal))
            if towards > 0:
                ti = (p.offset_m - float(np.dot(origins[i], p.normal))) / towards
                if ti < best:
                    best, best_k = ti, k
        assert which[i] == best_k
        assert t[i] == pytest.approx(best, rel=1e-12) if best_k >= 0 else np.isinf(t[i])


def test_moves_have_the_sizes_asked_for_and_follow_the_seed() -> None:
    jump = ScannerMove(jump_after=4, jump_mrad=5.0, jump_mm=10.0)
    for i in range(4):
        assert jump.pose(i, seed=1) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for i in (4, 7):
        rotvec, origin = jump.pose(i, seed=1)
        assert np.linalg.norm(rotvec) == pytest.approx(5e-3)
        assert np.linalg.norm(origin) == pytest.approx(10e-3)
    assert jump.pose(4, seed=1) != jump.pose(4, seed=2)
    drift = ScannerMove(drift_mrad=0.5, drift_mm=1.0)
    poses = [drift.pose(i, seed=0) for i in range(5)]
    for (r0, o0), (r1, o1) in itertools.pairwise(poses):
        turn = Rotation.from_rotvec(r1) * Rotation.from_rotvec(r0).inv()
        assert turn.magnitude() == pytest.approx(0.5e-3)
        assert np.linalg.norm(np.subtract(o1, o0)) == pytest.approx(1e-3)
    series = Series(6, move=jump)
    taken = list(simulate_series(quiet_room(), series, variation=None, seed=1))
    assert len(taken) == 6
    start = [np.asarray(t.grooves[0].start_m) for _, t in taken]
    assert np.allclose(start[0], start[3]) and not np.allclose(start[3], start[4])


def test_the_sim_scanner_moves_between_its_scans() -> None:
    with SimScanner(scene=quiet_room(), step_mrad=7.0) as scanner:
        scanner.configure(move=ScannerMove(jump_after=1, jump_mrad=2.0, jump_mm=5.0))
        first, second = scanner.scan().points, scanner.scan().points
    assert first.shape != second.shape or not np.allclose(first, second)
    with pytest.raises(InputError, match="move must be a ScannerMove"):
        SimScanner().configure(move=(1, 2))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: ScannerMove(jump_after=2, jump_mrad=30.0), r"jump_mrad must be in \[0, 20\]"),
        (lambda: ScannerMove(jump_mm=3.0), "need jump_after"),
        (lambda: ScannerMove(jump_after=0), "jump_after must be 1 or more"),
        (lambda: ScannerMove(drift_mm=-1.0), "drift_mm must be in"),
        (lambda: ScanOptions(position_m=(0.5, 0.0, 0.0)), "position_m must be within"),
        (lambda: ScanOptions(position_m=(0.0, np.nan, 0.0)), "position_m must be three finite"),
        (lambda: Plane((0.0, 0.0, 0.0), 1.0), "not all 0"),
        (
            lambda: replace(default_scene(), surroundings=(Plane((0.0, 0.0, -1.0), 0.0),)),
            r"surroundings\[0\].*cuts or stands in front of the scanner or the panel",
        ),
    ],
)
def test_bad_moves_and_surroundings_are_refused(make: object, message: str) -> None:
    with pytest.raises(InputError, match=message):
        make()  # type: ignore[operator]


def test_cli_series_with_a_moving_scanner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "moved"
    args = ["sim", "scan", "--series", "3", "--step-mrad", "7", "--surroundings"]
    move = ["--move-after", "2", "--move-mrad", "5", "--move-mm", "10", "--out", str(out)]
    assert main([*args, *move]) == 0
    truths = [json.loads((out / f"truth_{i:03d}.json").read_text()) for i in range(3)]
    starts = [np.asarray(t["grooves"][0]["start_m"]) for t in truths]
    assert np.allclose(starts[0], starts[1])
    assert 5e-3 < np.linalg.norm(starts[2] - starts[0]) < 20e-3
    wide = read_ptx(out / "scan_000.ptx")
    narrow = simulate_scan(default_scene(), default_scene().epoch, step_rad=7e-3)[0]
    assert wide.shape[0] > narrow.shape[0] and wide.shape[1] > narrow.shape[1]
    capsys.readouterr()
    bad = tmp_path / "bad.ptx"
    assert main(["sim", "scan", "--move-mm", "5", "--out", str(bad)]) == 2
    assert "need --series" in capsys.readouterr().err
    assert main(["sim", "scan", "--series", "2", "--move-mm", "5", "--out", str(bad)]) == 2
    assert "need jump_after" in capsys.readouterr().err
    assert not bad.exists()
