"""The column simulator: exact beams on the face, the groove's floor and its walls, and its
truth on the face."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crackwatch.drivers.errors import InputError
from crackwatch.sim.cylinder import Column, column_scan


def polar(column: Column, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radius, arc length and axial coordinate of each point, one point at a time."""
    centre, axis, toward, tangent = column.frame()
    out = []
    for p in points:
        rel = p - centre
        z = float(rel @ axis)
        x, y = float(rel @ toward), float(rel @ tangent)
        out.append((np.hypot(x, y), column.radius_m * np.arctan2(y, x), z))
    r, s, z = np.array(out).T
    return r, s, z


@pytest.mark.parametrize(
    "column",
    [
        Column(),
        Column(radius_m=0.5, range_m=1.5, tilt_rad=0.3, groove_angle_rad=np.pi / 2),
        Column(lean_rad=0.25, groove_angle_rad=0.0, groove_s_m=0.03),
    ],
    ids=["vertical oblique", "tilted round", "leaning along"],
)
def test_noise_free_beams_land_on_the_face_the_floor_or_a_wall(column: Column) -> None:
    scan = column_scan(column, step_rad=2e-3, noise_m=0.0)
    r, s, z = polar(column, scan.points)
    depth = column.radius_m - r
    assert np.abs(z).max() <= column.height_m / 2 + 1e-9
    on_face = np.abs(depth) < 1e-9
    on_floor = np.abs(depth - column.groove_depth_m) < 1e-9
    cos, sin = np.cos(column.groove_angle_rad), np.sin(column.groove_angle_rad)
    along = (s - column.groove_s_m) * sin + z * cos
    s_centre = column.groove_s_m + along * sin
    across = (s_centre + r / column.radius_m * (s - s_centre) - column.groove_s_m) * cos - z * sin
    half = column.groove_width_m / 2
    on_wall = (np.abs(np.abs(across) - half) < 1e-7) | (
        np.abs(np.abs(along) - column.groove_length_m / 2) < 1e-7
    )
    assert (on_face | on_floor | on_wall).all()
    # The face is outside the groove's mouth, the floor inside it.
    assert (
        np.maximum(np.abs(across[on_face]) - half, np.abs(along[on_face]) - 0.06) >= -1e-9
    ).all()
    assert (np.abs(across[on_floor]) <= half).all() and on_floor.sum() > 30
    assert on_wall[~on_face & ~on_floor].all()
    # The face seen spans far round the column: more than +/-60 degrees.
    theta = s[on_face] / column.radius_m
    assert theta.min() < -1.0 and theta.max() > 1.0


def test_the_truth_lies_on_the_face_along_the_groove() -> None:
    column = Column(groove_s_m=0.02, groove_angle_rad=0.6)
    line = np.asarray(column.truth()["breaks"][0]["centerline_m"])  # type: ignore[index]
    r, s, z = polar(column, line)
    assert r == pytest.approx(column.radius_m, abs=1e-12)
    across = (s - 0.02) * np.cos(0.6) - z * np.sin(0.6)
    assert across == pytest.approx(0.0, abs=1e-12)
    assert np.linalg.norm(np.diff(np.column_stack([s, z]), axis=0), axis=1).sum() == (
        pytest.approx(column.groove_length_m)
    )


def test_a_column_out_of_its_bounds_is_refused() -> None:
    with pytest.raises(InputError, match="column radius"):
        Column(radius_m=0.01)
    with pytest.raises(InputError, match="groove depth"):
        Column(groove_depth_m=0.1)


def test_sim_scan_writes_a_column_and_its_truth(tmp_path, capsys) -> None:
    from crackwatch.daemon.cli import main
    from crackwatch.drivers.ptx import read_ptx

    ptx, truth = tmp_path / "c.ptx", tmp_path / "c.json"
    spec = "radius_m=0.2,tilt_rad=0.3,groove_angle_rad=1.5708"
    argv = ["sim", "scan", "--column", spec, "--step-mrad", "4", "--out", str(ptx)]
    assert main([*argv, "--truth", str(truth)]) == 0
    column = Column(radius_m=0.2, tilt_rad=0.3, groove_angle_rad=1.5708)
    r, _, _ = polar(column, read_ptx(ptx).points)
    assert np.median(np.abs(r - 0.2)) < 1e-3
    assert json.loads(truth.read_text()) == json.loads(json.dumps(column.truth()))
    capsys.readouterr()
    assert main(["sim", "scan", "--column", "radius=0.2", "--out", str(tmp_path / "x.ptx")]) == 2
    assert "'radius=0.2' is not KEY=VALUE" in capsys.readouterr().err
    assert main([*argv, "--series", "2"]) == 2
    assert "drop --series" in capsys.readouterr().err
    assert not (tmp_path / "x.ptx").exists()
