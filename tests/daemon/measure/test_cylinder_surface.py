"""A column's face gets a cylinder: its kernels against slow oracles, the fit on exact
column scans (vertical, tilted, leaning), breaks measured on the unrolled face, the
plane and the height field kept where they hold, and a ragged column refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from locations import ROOT

from crackwatch.daemon.measure.analysis import detect_panel
from crackwatch.daemon.measure.cylinder import (
    Cylinder,
    fit_cylinder,
    spreads_round_one_axis,
)
from crackwatch.daemon.measure.face import fit_face
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.errors import GeometryError
from crackwatch.sim.bowed import BowedPanel, bowed_panel_scan
from crackwatch.sim.cylinder import Column, column_scan


def a_cylinder() -> Cylinder:
    axis = np.array([0.3, 0.1, 1.0]) / math.sqrt(1.1)
    toward = np.cross(axis, [1.0, 0.0, 0.0])
    toward /= np.linalg.norm(toward)
    return Cylinder(np.array([0.1, 1.2, 0.05]), axis, toward, np.cross(axis, toward), 0.2)


def slow_uv_depth(c: Cylinder, p: np.ndarray) -> tuple[float, float, float]:
    """Arc length, axial coordinate and radial depth of one point, by plain geometry."""
    rel = [p[i] - c.centre_m[i] for i in range(3)]
    z = sum(rel[i] * c.axis[i] for i in range(3))
    foot = [rel[i] - z * c.axis[i] for i in range(3)]
    x = sum(foot[i] * c.toward[i] for i in range(3))
    y = sum(foot[i] * c.tangent[i] for i in range(3))
    return c.radius_m * math.atan2(y, x), z, c.radius_m - math.sqrt(x * x + y * y)


def slow_mouth(c: Cylinder, p: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The first crossing of the ray origin -> p with the cylinder, by bisection from the
    ray's point nearest the axis back towards the scanner."""
    ray = p - origin

    def outside(t: float) -> bool:
        return slow_uv_depth(c, origin + t * ray)[2] < 0

    ts = np.linspace(0.0, 2.0, 20001)
    inside = [t for t in ts if not outside(t)]
    hi = inside[0]
    lo = hi - 1e-4
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if outside(mid) else (lo, mid)
    return origin + hi * ray


def test_cylinder_kernels_match_their_oracles() -> None:
    c = a_cylinder()
    rng = np.random.default_rng(4)
    uv = np.column_stack([rng.uniform(-0.25, 0.25, 40), rng.uniform(-0.1, 0.1, 40)])
    face = c.point_at(uv)
    below = face - 0.003 * c.radial(uv[:, 0] / c.radius_m)
    for points, depth in ((face, 0.0), (below, 0.003)):
        oracle = np.array([slow_uv_depth(c, p) for p in points])
        assert c.uv(points) == pytest.approx(oracle[:, :2], abs=1e-12)
        assert c.depth(points) == pytest.approx(oracle[:, 2], abs=1e-12)
        assert oracle[:, 2] == pytest.approx(depth, abs=1e-12)
    assert c.uv(face) == pytest.approx(uv, abs=1e-12)
    # The unrolled frame: s grows along the first direction, z along the second, and
    # the normal points into the column, at every point.
    e1, e2, n = c.frames(face)
    step = 1e-6
    assert (c.point_at(uv + np.array([step, 0.0])) - face) / step == pytest.approx(e1, abs=1e-5)
    assert (c.point_at(uv + np.array([0.0, step])) - face) / step == pytest.approx(e2, abs=1e-5)
    assert c.depth(face + 1e-4 * n) == pytest.approx(1e-4, abs=1e-10)
    origin = c.centre_m + 1.0 * c.toward + np.array([0.02, 0.0, 0.01])
    probes = below[:8]
    expected = np.array([slow_mouth(c, p, origin) for p in probes])
    assert c.mouth(probes, origin) == pytest.approx(expected, abs=1e-8)


COLUMNS = [
    Column(),
    Column(radius_m=0.5, range_m=1.5, tilt_rad=0.3, groove_angle_rad=np.pi / 2),
    Column(radius_m=0.15, range_m=0.8, lean_rad=0.25, tilt_rad=0.2, groove_angle_rad=0.0),
]
IDS = ["R 0.15 vertical", "R 0.5 tilted", "R 0.15 leaning"]


@pytest.mark.parametrize("column", COLUMNS, ids=IDS)
def test_a_column_gets_its_cylinder_and_its_true_noise(column: Column) -> None:
    scan = column_scan(column, step_rad=2e-3)
    plane = detect_panel(scan).plane
    assert plane.describe()["surface"] == "cylinder"
    assert plane.cylinder is not None
    centre, axis, _, _ = column.frame()
    assert plane.cylinder.radius_m == pytest.approx(column.radius_m, abs=2e-4)
    assert abs(plane.cylinder.axis @ axis) == pytest.approx(1.0, abs=1e-6)
    off_axis = np.cross(plane.cylinder.centre_m - centre, axis)
    assert np.linalg.norm(off_axis) < 2e-4
    # The residual is the beams' radial noise (0.3 mm of range, less across a slanted
    # face), not the curvature a plane or its height field would leave.
    assert 0.15e-3 < plane.noise_sigma_m < 0.3e-3


MEASURED = [
    Column(),
    Column(tilt_rad=0.3, groove_angle_rad=np.pi / 2),
    Column(radius_m=0.15, range_m=0.8, lean_rad=0.25, tilt_rad=0.2, groove_angle_rad=0.0),
]


@pytest.mark.parametrize("column", MEASURED, ids=["oblique", "round", "along, leaning"])
def test_breaks_on_a_column_are_measured_on_its_unrolled_face(column: Column) -> None:
    result = analyze(column_scan(column, step_rad=2e-3, seed=1))
    breaks = result.measurement.breaks
    assert len(breaks) == 1
    b = breaks[0]
    # Widths, lengths and depths on the surface: the chord of the groove 0.12 m long
    # round the 0.15 m column is 3.2 mm shorter. A square end of an oblique groove can
    # add up to 10 mm (its centreline runs on into the end's corner).
    # At 2 mrad (2.5 beams across) the flat panel reads 5 mm grooves within 0.2-0.4 mm.
    assert float(np.median(b.width_profile_m)) == pytest.approx(0.005, abs=0.5e-3)
    assert b.depth_m == pytest.approx(0.004, abs=0.15e-3)
    assert column.groove_length_m - 1.5e-3 < b.length_m < column.groove_length_m + 0.011
    # The centreline lies on the face (it is in the file's frame, the surface in the
    # measurement's).
    on_face = result.measurement.panel.plane.depth(b.centerline_m - result.frame.offset_m)
    assert np.abs(on_face).max() < 1e-9
    reference = result.to_json()["reference"]
    assert reference["surface"] == "cylinder"
    assert reference["surface_radius_mm"] == pytest.approx(column.radius_m * 1e3, abs=0.2)
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "docs" / "result.schema.json").read_text())
    validator = jsonschema.Draft202012Validator(schema["properties"]["reference"])
    assert [e.message for e in validator.iter_errors(reference)] == []
    assert list(validator.iter_errors({**reference, "surface": "cone"}))


def test_flat_and_bowed_panels_keep_their_surfaces() -> None:
    assert detect_panel(bowed_panel_scan(BowedPanel(), step_rad=2e-3)).plane.cylinder is None
    bowed = detect_panel(bowed_panel_scan(BowedPanel(0.02, 0.0), step_rad=2e-3)).plane
    assert bowed.describe()["surface"] == "polynomial"


def ragged(column: Column, points: np.ndarray, amplitude_m: float) -> np.ndarray:
    """The column's points pushed out radially by bumps 40 mm apart."""
    centre, axis, toward, tangent = column.frame()
    rel = points - centre
    z = rel @ axis
    radial = rel - z[:, None] * axis
    r = np.linalg.norm(radial, axis=1)
    s = column.radius_m * np.arctan2(rel @ tangent, rel @ toward)
    bump = amplitude_m * np.sin(2 * np.pi * s / 0.04) * np.sin(2 * np.pi * z / 0.04)
    return points + (bump / r)[:, None] * radial


def test_a_ragged_column_is_refused_with_its_residual() -> None:
    column = Column()
    points = ragged(column, column_scan(column, step_rad=2e-3).points, 3e-3)
    assert spreads_round_one_axis(points)
    with pytest.raises(GeometryError, match="too ragged, its residual about the best cylinder"):
        fit_face(points, np.zeros(3))


def test_a_face_too_small_for_a_cylinder_is_refused() -> None:
    small = column_scan(Column(height_m=0.05, range_m=1.5), step_rad=7e-3).points
    with pytest.raises(GeometryError, match="at least 200 face points"):
        fit_cylinder(small, np.zeros(3), 1e-6)
    with pytest.raises(GeometryError):
        fit_face(small, np.zeros(3))


def test_planes_and_a_room_do_not_spread_round_one_axis() -> None:
    flat = bowed_panel_scan(BowedPanel(), step_rad=2e-3).points
    assert not spreads_round_one_axis(flat)
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-1, 1, 3000), np.full(3000, 2.0), rng.uniform(0, 2, 3000)])
    floor = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(0.5, 2, 3000), np.zeros(3000)])
    side = np.column_stack(
        [np.full(3000, -1.0), rng.uniform(0.5, 2, 3000), rng.uniform(0, 2, 3000)]
    )
    room = np.vstack([wall, floor, side]) + rng.normal(0, 3e-4, (9000, 3))
    assert not spreads_round_one_axis(room)
    assert not spreads_round_one_axis(np.vstack([wall, floor]) + rng.normal(0, 3e-4, (6000, 3)))
    assert spreads_round_one_axis(column_scan(Column(), step_rad=2e-3).points)
