"""Tests of the HDS 7000 simulator: scenes, exact ray casting, the virtual instrument."""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from locations import ROOT

from crackwatch.drivers.errors import InputError, ScannerError
from crackwatch.drivers.scanner import make_scanner
from crackwatch.sim.instrument import ScanOptions, beam_grid, simulate_scan
from crackwatch.sim.raycast import Surface, cast, cast_detailed
from crackwatch.sim.scene import Groove, Panel, Scene, default_scene, load_scene
from crackwatch.sim.truth import write_truth

AT = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)
EPOCH = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
DEFAULT_TOML = (ROOT / "sim" / "scenes" / "default.toml").read_text()


def quiet(scene: Scene) -> Scene:
    return replace(scene, range_noise_m=0.0)


def face_axes(panel: Panel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Face centre, e_a, e_b, n written out from the panel's definition (not via PanelFrame)."""
    c, s = math.cos(panel.yaw_rad), math.sin(panel.yaw_rad)
    centre = np.array([panel.center_x_m, panel.distance_m, panel.center_z_m])
    return centre, np.array([c, s, 0.0]), np.array([0.0, 0.0, 1.0]), np.array([s, -c, 0.0])


def panel_coords(panel: Panel, xyz: np.ndarray) -> np.ndarray:
    centre, e_a, e_b, n = face_axes(panel)
    rel = xyz - centre
    return np.stack([rel @ e_a, rel @ e_b, -(rel @ n)], -1)


def panel_point(panel: Panel, a: float, b: float, depth: float) -> np.ndarray:
    centre, e_a, e_b, n = face_axes(panel)
    return centre + a * e_a + b * e_b - depth * n


def groove_uv(g: Groove, ab: np.ndarray) -> np.ndarray:
    """(u along, v across) of face coordinates relative to the groove's centreline."""
    start = np.array(g.start_m)
    t = (np.array(g.end_m) - start) / g.length_m
    rel = ab - start
    return np.stack([rel @ t, rel @ np.array([-t[1], t[0]])], -1)


def groove_scene(**groove: object) -> Scene:
    base = {"start_m": (-0.1, 0.0), "end_m": (0.1, 0.0), "width_m": 0.007, "depth_m": 0.005}
    base.update(groove)
    return Scene(
        panel=Panel(0.4, 0.3, 0.03, 1.0),
        grooves=(Groove(**base),),  # type: ignore[arg-type]
        background_distance_m=2.5,
        epoch=EPOCH,
    )


# --- geometry of single rays -------------------------------------------------------------


def test_beam_at_groove_floor_returns_floor_depth_exactly() -> None:
    scene = default_scene()
    g = scene.grooves[0]
    mid = (np.array(g.start_m) + np.array(g.end_m)) / 2
    floor = panel_point(scene.panel, mid[0], mid[1], g.depth_m)
    face = panel_point(scene.panel, mid[0], mid[1], 0.0)
    range_m, surface = cast(floor[None], scene, AT)
    assert surface[0] == Surface.GROOVE_FLOOR
    assert range_m[0] == pytest.approx(np.linalg.norm(floor), abs=1e-12)
    # The floor is found behind the face by the full depth along the normal.
    depth = panel_coords(scene.panel, range_m[0] * floor / np.linalg.norm(floor))[2]
    assert depth == pytest.approx(g.depth_m, abs=1e-12)
    assert range_m[0] > np.linalg.norm(face)


def test_beam_at_groove_wall_face_side_and_background() -> None:
    scene = default_scene()
    panel, g = scene.panel, scene.grooves[0]
    width = g.width_at(AT)
    mid = (np.array(g.start_m) + np.array(g.end_m)) / 2
    # The wall the rays run toward is the one they can see.
    d_centre = panel_point(panel, mid[0], mid[1], g.depth_m) / np.linalg.norm(
        panel_point(panel, mid[0], mid[1], g.depth_m)
    )
    _, e_a, e_b, _ = face_axes(panel)
    t = (np.array(g.end_m) - np.array(g.start_m)) / g.length_m
    across = -t[1] * e_a + t[0] * e_b
    side = math.copysign(1.0, float(d_centre @ across))
    wall_ab = mid + side * (width / 2) * np.array([-t[1], t[0]])
    wall = panel_point(panel, wall_ab[0], wall_ab[1], g.depth_m / 2)
    face = panel_point(panel, 0.15, 0.12, 0.0)
    sky = np.array([0.0, 1.0, 1.0])  # 45 degrees up, over the panel
    range_m, surface = cast(np.stack([wall, face, sky]), scene, AT)
    assert surface.tolist() == [Surface.GROOVE_WALL, Surface.FACE, Surface.BACKGROUND]
    assert range_m[0] == pytest.approx(np.linalg.norm(wall), abs=1e-12)
    assert range_m[1] == pytest.approx(np.linalg.norm(face), abs=1e-12)
    assert range_m[2] == pytest.approx(2.5 * math.sqrt(2), abs=1e-12)

    shifted = replace(scene, panel=replace(panel, center_x_m=0.5))
    left_side = panel_point(shifted.panel, -0.2, 0.0, 0.015)
    range_m, surface = cast(left_side[None], shifted, AT)
    assert surface[0] == Surface.PANEL_SIDE
    assert range_m[0] == pytest.approx(np.linalg.norm(left_side), abs=1e-12)

    no_wall = replace(scene, background_distance_m=None)
    range_m, surface = cast(sky[None], no_wall, AT)
    assert surface[0] == Surface.NONE and np.isnan(range_m[0])


def test_cast_rejects_bad_directions() -> None:
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        cast(np.zeros((4, 2)), default_scene(), AT)
    with pytest.raises(InputError, match="non-zero"):
        cast(np.zeros((1, 3)), default_scene(), AT)


# --- scans -------------------------------------------------------------------------------


def test_every_point_lies_on_the_surface_its_code_names() -> None:
    base = quiet(default_scene())
    scenes = [base, replace(base, panel=replace(base.panel, center_x_m=0.45, center_z_m=0.3))]
    seen: set[int] = set()
    for scene in scenes:
        panel = scene.panel
        scan, _ = simulate_scan(scene, AT, step_rad=2e-3)
        surface = cast_detailed(_scan_directions(scan), scene, AT).surface.reshape(scan.shape)
        assert np.all(scan.valid == (surface != Surface.NONE))
        abd = panel_coords(panel, scan.xyz)
        tol = 1e-9
        inside_box = (
            (np.abs(abd[..., 0]) <= panel.width_m / 2 + tol)
            & (np.abs(abd[..., 1]) <= panel.height_m / 2 + tol)
            & (abd[..., 2] >= -tol)
            & (abd[..., 2] <= panel.thickness_m + tol)
        )
        in_mouth = np.zeros(scan.shape, bool)
        on_floor = np.zeros(scan.shape, bool)
        on_wall = np.zeros(scan.shape, bool)
        for g in scene.grooves:
            w = g.width_at(AT)
            uv = groove_uv(g, abd[..., :2])
            in_rect = (
                (uv[..., 0] >= -tol)
                & (uv[..., 0] <= g.length_m + tol)
                & (np.abs(uv[..., 1]) <= w / 2 + tol)
            )
            in_depth = (abd[..., 2] >= -tol) & (abd[..., 2] <= g.depth_m + tol)
            in_mouth |= in_rect & (np.abs(abd[..., 2]) < tol)
            on_floor |= in_rect & (np.abs(abd[..., 2] - g.depth_m) < tol)
            on_wall_k = (
                (np.abs(np.abs(uv[..., 1]) - w / 2) < tol)
                | (np.abs(uv[..., 0]) < tol)
                | (np.abs(uv[..., 0] - g.length_m) < tol)
            )
            on_wall |= in_rect & in_depth & on_wall_k
        checks = {
            Surface.FACE: (np.abs(abd[..., 2]) < tol) & inside_box & ~in_mouth,
            Surface.GROOVE_FLOOR: on_floor,
            Surface.GROOVE_WALL: on_wall,
            Surface.PANEL_SIDE: inside_box
            & (
                (np.abs(np.abs(abd[..., 0]) - panel.width_m / 2) < tol)
                | (np.abs(np.abs(abd[..., 1]) - panel.height_m / 2) < tol)
            ),
            Surface.BACKGROUND: np.abs(scan.xyz[..., 1] - scene.background_distance_m) < tol,
        }
        for code, ok in checks.items():
            mask = surface == code
            assert np.all(ok[mask]), f"{code.name}: {np.count_nonzero(~ok[mask])} points off"
            if mask.any():
                seen.add(int(code))
    assert seen == {int(c) for c in checks}


def _scan_directions(scan: object) -> np.ndarray:
    settings = scan.settings  # type: ignore[attr-defined]
    az0, az1 = settings.azimuth_window_rad
    el0, el1 = settings.elevation_window_rad
    az, el = beam_grid((az0, az1, el0, el1), settings.step_rad)
    el_g, az_g = np.meshgrid(el, az, indexing="ij")
    return np.stack(
        [np.cos(el_g) * np.sin(az_g), np.cos(el_g) * np.cos(az_g), np.sin(el_g)], -1
    ).reshape(-1, 3)


@pytest.mark.parametrize("yaw_rad", [0.0, 0.1])
def test_neighbour_spacing_on_the_face_is_step_times_range(yaw_rad: float) -> None:
    step = 7e-3
    scene = quiet(default_scene())
    scene = replace(scene, panel=replace(scene.panel, yaw_rad=yaw_rad))
    scan, _ = simulate_scan(scene, AT, step_rad=step)
    surface = cast_detailed(_scan_directions(scan), scene, AT).surface.reshape(scan.shape)
    face = surface == Surface.FACE
    rng = np.linalg.norm(scan.xyz, axis=-1)
    # An azimuth step spans step * range * cos(elevation): circles of latitude shrink.
    cos_el = np.hypot(scan.xyz[..., 0], scan.xyz[..., 1]) / rng
    ratios = []
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        both = face[tuple(a)] & face[tuple(b)]
        gap = np.linalg.norm(scan.xyz[tuple(a)] - scan.xyz[tuple(b)], axis=-1)[both]
        mean_range = ((rng[tuple(a)] + rng[tuple(b)]) / 2)[both]
        scale = cos_el[tuple(a)][both] if axis == 1 else 1.0
        ratios.append(gap / (step * mean_range * scale))
    ratio = np.concatenate(ratios)
    assert ratio.size > 4000
    # Obliquity stretches spacing by 1/cos(incidence): at most ~2 % flat on, ~5 % at yaw 0.1.
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02)
    assert ratio.min() > 0.999
    assert ratio.max() < (1.03 if yaw_rad == 0.0 else 1.06)


def test_beams_in_a_groove_match_its_mouth_area_over_the_beam_spacing() -> None:
    scene = quiet(default_scene())
    panel = scene.panel
    step = 1e-3
    for k, g in enumerate(scene.grooves):
        ends = np.array([panel_point(panel, *g.start_m, 0.0), panel_point(panel, *g.end_m, 0.0)])
        az = np.arctan2(ends[:, 0], ends[:, 1])
        el = np.arctan2(ends[:, 2], np.hypot(ends[:, 0], ends[:, 1]))
        window = (az.min() - 0.02, az.max() + 0.02, el.min() - 0.02, el.max() + 0.02)
        azimuths, elevations = beam_grid(window, step)
        el_g, az_g = np.meshgrid(elevations, azimuths, indexing="ij")
        d = np.stack(
            [np.cos(el_g) * np.sin(az_g), np.cos(el_g) * np.cos(az_g), np.sin(el_g)], -1
        ).reshape(-1, 3)
        hits = cast_detailed(d, scene, AT)
        count = np.count_nonzero(hits.groove == k)
        assert np.all(np.isin(hits.surface[hits.groove == k], [2, 3]))
        mid = ends.mean(axis=0)
        r = np.linalg.norm(mid)
        cos_inc = abs(mid @ face_axes(panel)[3]) / r
        cos_el = math.cos(math.asin(mid[2] / r))
        # Beams per unit length across the groove: width / (step * range), corrected for
        # obliquity; over the length that is the mouth's solid angle / beam solid angle.
        expected = g.width_at(AT) * g.length_m * cos_inc / (r**2 * step**2 * cos_el)
        assert count == pytest.approx(expected, rel=0.05)


def test_grid_orientation_and_invalid_beams() -> None:
    scene = default_scene()
    scan, _ = simulate_scan(scene, AT, options=ScanOptions(window_rad=(-0.3, 0.3, -0.2, 0.9)))
    rows, cols = scan.shape
    assert scan.settings.step_rad == 7e-3
    assert scan.settings.scanner == "sim-hds7000"
    assert scan.time == AT
    assert scan.settings.azimuth_window_rad == pytest.approx((-0.3, -0.3 + 7e-3 * (cols - 1)))
    assert scan.settings.elevation_window_rad == pytest.approx((0.9 - 7e-3 * (rows - 1), 0.9))
    el = np.arctan2(scan.xyz[..., 2], np.hypot(scan.xyz[..., 0], scan.xyz[..., 1]))
    az = np.arctan2(scan.xyz[..., 0], scan.xyz[..., 1])
    assert el[0, cols // 2] == pytest.approx(0.9)
    assert np.all(np.diff(el[:, cols // 2]) < 0)  # row 0 is the highest
    assert np.all(np.diff(az[rows // 2]) > 0)  # column 0 is the smallest azimuth
    # The wall is an infinite plane, so every forward beam returns; without it, misses do not.
    assert scan.valid.all()
    empty = replace(scene, background_distance_m=None)
    scan, _ = simulate_scan(empty, AT, options=ScanOptions(window_rad=(-0.3, 0.3, -0.2, 0.9)))
    assert 0 < scan.valid.sum() < scan.valid.size
    assert np.isnan(scan.xyz[~scan.valid]).all()
    assert np.all(scan.intensity[~scan.valid] == 0.0)
    assert np.all((scan.intensity >= 0.0) & (scan.intensity <= 1.0))


def test_intensity_is_lower_on_the_background() -> None:
    scene = default_scene()
    scan, _ = simulate_scan(scene, AT, options=ScanOptions(window_rad=(-0.3, 0.3, -0.2, 0.2)))
    surface = cast_detailed(_scan_directions(scan), scene, AT).surface.reshape(scan.shape)
    wood = scan.intensity[surface == Surface.FACE]
    wall = scan.intensity[surface == Surface.BACKGROUND]
    assert wood.min() > wall.max()
    assert 0.7 < np.median(wood) <= 0.8


def test_same_seed_and_time_give_identical_scans_other_times_other_noise() -> None:
    scene = default_scene()
    a, _ = simulate_scan(scene, AT, seed=3)
    b, _ = simulate_scan(scene, AT, seed=3)
    assert np.array_equal(a.xyz, b.xyz, equal_nan=True)
    assert np.array_equal(a.intensity, b.intensity)
    assert np.array_equal(a.valid, b.valid)
    later, _ = simulate_scan(scene, AT + dt.timedelta(microseconds=1), seed=3)
    other_seed, _ = simulate_scan(scene, AT, seed=4)
    for other in (later, other_seed):
        assert np.array_equal(a.valid, other.valid)
        assert np.all(a.xyz[a.valid] != other.xyz[a.valid])


def test_range_noise_is_gaussian_along_the_beam_with_the_scene_sigma() -> None:
    scene = default_scene()
    noisy, _ = simulate_scan(scene, AT, step_rad=2e-3)
    exact, _ = simulate_scan(quiet(scene), AT, step_rad=2e-3)
    residual = np.linalg.norm(noisy.points, axis=1) - np.linalg.norm(exact.points, axis=1)
    assert residual.std() == pytest.approx(scene.range_noise_m, rel=0.05)
    assert abs(residual.mean()) < 3 * scene.range_noise_m / math.sqrt(residual.size)
    # Along the beam: the noisy point stays on the exact point's ray.
    cross = np.cross(noisy.points, exact.points)
    assert np.abs(cross).max() < 1e-12


# --- growth and truth --------------------------------------------------------------------


def test_width_grows_linearly_from_the_epoch() -> None:
    rate = 1e-3 / 86400  # 1 mm per day
    scene = groove_scene(width_rate_m_per_s=rate)
    g = scene.grooves[0]
    widths = [g.width_at(EPOCH + dt.timedelta(days=d)) for d in (-2, 0, 1, 3)]
    assert widths == pytest.approx([0.005, 0.007, 0.008, 0.010], abs=1e-15)
    assert groove_scene().grooves[0].width_at(EPOCH + dt.timedelta(days=30)) == 0.007
    # The packaged scene's rate is in mm per day.
    default = default_scene().grooves[0]
    assert default.width_at(EPOCH + dt.timedelta(days=10)) == pytest.approx(0.0071, abs=1e-12)


def test_wider_groove_catches_proportionally_more_beams_and_truth_follows() -> None:
    scene = quiet(groove_scene(width_rate_m_per_s=7e-3 / 86400))  # doubles in a day
    window = (-0.12, 0.12, -0.02, 0.02)
    counts, truths = [], []
    for days in (0, 1):
        at = EPOCH + dt.timedelta(days=days)
        scan, truth = simulate_scan(
            scene, at, step_rad=1e-3, options=ScanOptions(window_rad=window)
        )
        depth = panel_coords(scene.panel, scan.points)[:, 2]
        counts.append(np.count_nonzero(depth > 1e-9))
        truths.append(truth)
    assert counts[1] / counts[0] == pytest.approx(2.0, rel=0.08)
    assert truths[0].grooves[0].width_m == pytest.approx(0.007)
    assert truths[1].grooves[0].width_m == pytest.approx(0.014)


def test_a_break_may_run_off_the_panel_edge_and_opens_its_side() -> None:
    scene = quiet(groove_scene(start_m=(0.0, 0.0), end_m=(0.3, 0.0)))  # the face ends at 0.2
    panel = scene.panel
    # A ray at the side, inside the groove's cross-section, enters the notch and lands on
    # the floor (the plane 5 mm deep) just inside; beside the notch it hits the side.
    shifted = replace(scene, panel=replace(panel, center_x_m=-0.5))
    notch = panel_point(shifted.panel, 0.2, 0.0, 0.002)
    beside = panel_point(shifted.panel, 0.2, 0.01, 0.002)
    range_m, surface = cast(np.stack([notch, beside]), shifted, AT)
    assert surface.tolist() == [Surface.GROOVE_FLOOR, Surface.PANEL_SIDE]
    centre, _, _, n = face_axes(shifted.panel)
    unit = notch / np.linalg.norm(notch)
    floor_range = ((centre - 0.005 * n) @ n) / (unit @ n)
    assert range_m[0] == pytest.approx(floor_range, abs=1e-12)
    assert panel_coords(shifted.panel, floor_range * unit)[0] < 0.2
    truth = simulate_scan(scene, AT, step_rad=7e-3)[1].grooves[0]
    assert truth.length_m == pytest.approx(0.2, abs=1e-12)  # the part on the face
    assert panel_coords(panel, truth.end_m) == pytest.approx([0.2, 0.0, 0.0], abs=1e-12)
    with pytest.raises(InputError, match=r"groove\[0\].*outside"):
        groove_scene(start_m=(0.25, 0.0), end_m=(0.3, 0.0))


def test_truth_endpoints_on_the_face_and_json(tmp_path: Path) -> None:
    scene = default_scene()
    _, truth = simulate_scan(scene, AT)
    assert truth.time == AT
    g, t = scene.grooves[0], truth.grooves[0]
    assert panel_coords(scene.panel, t.start_m) == pytest.approx([*g.start_m, 0.0], abs=1e-12)
    assert panel_coords(scene.panel, t.end_m) == pytest.approx([*g.end_m, 0.0], abs=1e-12)
    assert np.linalg.norm(t.end_m - t.start_m) == pytest.approx(t.length_m, abs=1e-12)
    assert t.length_m == pytest.approx(0.2, abs=1e-5)
    assert t.width_m == pytest.approx(g.width_at(AT)) and t.depth_m == 0.005
    out = tmp_path / "truth.json"
    write_truth(out, truth)
    doc = json.loads(out.read_text())
    assert doc["time"] == AT.isoformat()
    assert doc["grooves"][1]["width_m"] == pytest.approx(0.004)
    assert doc["grooves"][0]["start_m"] == pytest.approx(t.start_m.tolist())
    assert doc["face_normal"] == pytest.approx(face_axes(scene.panel)[3].tolist())
    assert [p.name for p in tmp_path.iterdir()] == ["truth.json"]
    with pytest.raises(InputError, match="nowhere"):
        write_truth(tmp_path / "nowhere" / "truth.json", truth)


# --- scene files and validation ----------------------------------------------------------


def test_load_scene_reads_units(tmp_path: Path) -> None:
    path = tmp_path / "scene.toml"
    path.write_text(DEFAULT_TOML.replace("yaw_rad = 0.1", "yaw_deg = 10"))
    scene = load_scene(path)
    assert scene.panel.yaw_rad == pytest.approx(math.radians(10))
    assert scene.panel.width_m == pytest.approx(0.4)
    assert scene.range_noise_m == pytest.approx(3e-4)
    assert scene.grooves[1].start_m == pytest.approx((0.095, -0.115))
    assert scene.epoch == EPOCH


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("yaw_rad = 0.1", "yaw_rad = 0.1\ncolour = 3", r"panel\.colour: unknown key"),
        (
            "width_mm = 4.0",
            'width_mm = "4"',
            r"groove\[1\]\.width_mm: expected a number or an array of numbers, got str",
        ),
        ("distance_m = 1.0", "", r"missing key panel\.distance_m or panel\.distance_mm"),
        ("yaw_rad = 0.1", "yaw_rad = 0.1\nyaw_deg = 5", r"panel\.yaw_deg: yaw already given"),
        ("start_mm = [95.0, -115.0]", "start_mm = 95.0", r"groove\[1\]\.start_mm: expected an"),
        ("2026-12-01T00:00:00Z", "2026-12-01T00:00:00", r"epoch: .*local date-time"),
        ("range_noise_mm = 0.3", "range_noise_mm = true", r"range_noise_mm: .*got bool"),
        ('shape = "rect"', 'shape = "vee"', r"groove\[0\]: groove shape 'vee'"),
        ("depth_mm = 3.0", "depth_mm = 30.0", r"groove\[1\]: depth .* thickness"),
        ("[panel]", "[panel\n", "not valid TOML"),
    ],
)
def test_scene_file_errors_name_file_and_key(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    assert old in DEFAULT_TOML
    path = tmp_path / "bad.toml"
    path.write_text(DEFAULT_TOML.replace(old, new, 1))
    with pytest.raises(InputError, match=message) as err:
        load_scene(path)
    assert str(err.value).startswith(str(path))


def test_missing_scene_file_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        load_scene(tmp_path / "nope.toml")


def test_scene_validation() -> None:
    groove_scene()  # the baseline is valid
    with pytest.raises(InputError, match=r"groove\[0\]: runs outside the panel face"):
        groove_scene(start_m=(0.21, 0.0), end_m=(0.25, 0.0))
    with pytest.raises(InputError, match=r"groove\[0\]: depth .* less than the panel thickness"):
        groove_scene(depth_m=0.03)
    with pytest.raises(InputError, match="width_m must be positive"):
        groove_scene(width_m=0.0)
    with pytest.raises(InputError, match="shape 'vee'"):
        groove_scene(shape="vee")
    base = groove_scene()
    crossing = Groove((0.0, -0.05), (0.0, 0.05), 0.004, 0.003)
    with pytest.raises(InputError, match=r"groove\[0\] and groove\[1\] overlap"):
        replace(base, grooves=(*base.grooves, crossing))
    apart = Groove((0.0, 0.01), (0.0, 0.1), 0.004, 0.003)  # mouths 6.5 mm apart
    assert len(replace(base, grooves=(*base.grooves, apart)).grooves) == 2
    with pytest.raises(InputError, match="background_distance_m"):
        replace(base, background_distance_m=1.0)
    with pytest.raises(InputError, match="timezone-aware"):
        replace(base, epoch=dt.datetime(2026, 1, 1))


# --- the backend -------------------------------------------------------------------------


def test_sim_backend_scans_at_the_clock(tmp_path: Path) -> None:
    times = iter([AT, AT + dt.timedelta(hours=1)])
    scanner = make_scanner("sim", step_mrad=7.0, seed=1, clock=lambda: next(times))
    with pytest.raises(ScannerError, match="connect"):
        scanner.scan()
    with scanner as s:
        assert s.identify() == "crackwatch simulated Leica HDS 7000"
        first, second = s.scan(), s.scan()
        assert s.last_truth is not None and s.last_truth.time == second.time
    assert first.time == AT and second.time == AT + dt.timedelta(hours=1)
    expected, _ = simulate_scan(default_scene(), AT, seed=1)
    assert np.array_equal(first.xyz, expected.xyz, equal_nan=True)

    path = tmp_path / "scene.toml"
    path.write_text(DEFAULT_TOML.replace("distance_m = 1.0", "distance_m = 1.5"))
    with make_scanner("sim", scene=path, clock=lambda: AT) as s:
        s.configure(step_mrad=3.5)
        scan = s.scan()
    assert scan.settings.step_rad == pytest.approx(3.5e-3)
    assert np.nanmin(scan.xyz[..., 1]) > 1.45
    with pytest.raises(InputError, match="unknown setting"):
        make_scanner("sim").configure(quality="high")
    with pytest.raises(InputError, match="step_mrad"):
        make_scanner("sim", step_mrad=0)
