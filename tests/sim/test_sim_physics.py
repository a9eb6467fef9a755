"""Physics of the simulated HDS 7000: footprint, mixed pixels, noise, growth, paper scenes."""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import crackwatch.sim.instrument as instrument
from crackwatch.drivers.ptx import write_ptx
from crackwatch.drivers.scanner import make_scanner
from crackwatch.sim.instrument import HDS7000, ScanOptions, beam_grid, simulate_scan
from crackwatch.sim.optics import BeamProfile, sub_rays, transverse_basis
from crackwatch.sim.raycast import Surface, cast_detailed, cast_rays
from crackwatch.sim.scene import Groove, Panel, Scene, builtin_scene, load_scene
from crackwatch.sim.truth import mask_from_runs, write_truth

EPOCH = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
CARD = HDS7000.beam


def flat_scene(distance_m: float = 1.0, **scene: object) -> Scene:
    """A large, flat-on panel without breaks, no noise."""
    base: dict[str, object] = {"background_distance_m": distance_m + 2.0, "range_noise_m": 0.0}
    base.update(scene)
    return Scene(
        panel=Panel(0.6, 0.6, 0.03, distance_m),
        grooves=(),
        epoch=EPOCH,
        **base,  # type: ignore[arg-type]
    )


def directions_of(window: tuple[float, float, float, float], step: float) -> np.ndarray:
    az, el = beam_grid(window, step)
    el_g, az_g = np.meshgrid(el, az, indexing="ij")
    return np.stack(
        [np.cos(el_g) * np.sin(az_g), np.cos(el_g) * np.cos(az_g), np.sin(el_g)], -1
    ).reshape(-1, 3)


# --- footprint and spacing -------------------------------------------------------------


@pytest.mark.parametrize("range_m", [0.1, 1.0, 5.0, 20.0])
def test_footprint_diameter_on_a_target_matches_the_card(range_m: float) -> None:
    """Cast one beam's sub-rays on a face-on panel: the energy-weighted second moment of
    the hits about the beam's axis point is that of a Gaussian of the card's footprint."""
    scene = flat_scene(range_m)
    axis = np.array([[0.0, 1.0, 0.0]])
    origins, rays = sub_rays(axis, CARD)
    hits = cast_rays(origins, rays, scene, EPOCH)
    assert np.all(hits.surface == Surface.FACE)
    points = origins + rays * hits.range_m[:, None]
    offset = points - axis * range_m
    assert np.abs(offset[:, 1]).max() < 1e-12  # all on the target plane
    # 1/e^2 diameter D = 4 sigma; the mean squared radius of a 2D Gaussian is 2 sigma^2.
    diameter = 4.0 * math.sqrt(np.mean(np.sum(offset**2, axis=1)) / 2.0)
    expected = 3.5e-3 + 0.3e-3 * (range_m - 0.1)
    assert diameter == pytest.approx(expected, rel=1e-9)
    assert CARD.diameter_at(range_m) == pytest.approx(expected, rel=1e-12)


def test_point_spacing_is_step_times_range_with_the_footprint_model() -> None:
    step = 2e-3
    scene = flat_scene(1.5)
    scan, truth = simulate_scan(
        scene,
        EPOCH,
        step_rad=step,
        options=ScanOptions(window_rad=(-0.1, 0.1, -0.1, 0.1)),
        beam=CARD,
    )
    assert truth.mixed is not None and not truth.mixed.any()
    rng = np.linalg.norm(scan.xyz, axis=-1)
    cos_el = np.hypot(scan.xyz[..., 0], scan.xyz[..., 1]) / rng
    down = np.linalg.norm(np.diff(scan.xyz, axis=0), axis=-1) / (step * (rng[1:] + rng[:-1]) / 2)
    across = np.linalg.norm(np.diff(scan.xyz, axis=1), axis=-1) / (
        step * ((rng * cos_el)[:, 1:] + (rng * cos_el)[:, :-1]) / 2
    )
    ratio = np.concatenate([down.ravel(), across.ravel()])
    # Flat on, obliquity stretches spacing by at most 1/cos(0.14) = 1.01.
    assert np.median(ratio) == pytest.approx(1.0, abs=0.005)
    assert ratio.min() > 0.999 and ratio.max() < 1.012


# --- mixed pixels ----------------------------------------------------------------------


def groove_panel(width_m: float, angle_rad: float = 0.0, depth_m: float = 0.005) -> Scene:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    g = Groove(
        start_m=(-0.25 * c, -0.25 * s), end_m=(0.25 * c, 0.25 * s), width_m=width_m, depth_m=depth_m
    )
    return replace(flat_scene(1.0), grooves=(g,))


def test_every_mixed_range_lies_between_the_surfaces_it_straddles() -> None:
    scene = groove_panel(0.004)
    window = (-0.05, 0.05, -0.012, 0.012)
    scan, truth = simulate_scan(
        scene, EPOCH, step_rad=0.5e-3, options=ScanOptions(window_rad=window), beam=CARD
    )
    d = directions_of(window, 0.5e-3)
    # Ranges along each beam's axis to the face plane (y = 1) and the floor plane.
    face_r = 1.0 / d[:, 1]
    floor_r = 1.005 / d[:, 1]
    mixed = truth.mixed.ravel()
    r = np.linalg.norm(scan.xyz.reshape(-1, 3), axis=1)
    assert mixed.sum() > 300
    # The sub-rays' own spread across a flat plane is below a micrometre here.
    tol = 1e-6
    assert np.all((r[mixed] > face_r[mixed] - tol) & (r[mixed] < floor_r[mixed] + tol))
    # Strictly inside for most: a mixed pixel is neither surface.
    inner = (r[mixed] > face_r[mixed] + 1e-5) & (r[mixed] < floor_r[mixed] - 1e-5)
    assert inner.mean() > 0.9

    # The panel's edge against the wall behind: between the face and the wall.
    edge = flat_scene(1.0)
    edge_window = (0.25, 0.35, -0.01, 0.01)  # the right edge is at atan(0.3) = 0.29 rad
    scan, truth = simulate_scan(
        edge, EPOCH, step_rad=0.5e-3, options=ScanOptions(window_rad=edge_window), beam=CARD
    )
    d = directions_of(edge_window, 0.5e-3)
    mixed = truth.mixed.ravel()
    r = np.linalg.norm(scan.xyz.reshape(-1, 3), axis=1)
    assert mixed.sum() > 20
    assert np.all((r[mixed] > 1.0 / d[mixed, 1] - tol) & (r[mixed] < 3.0 / d[mixed, 1] + tol))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("footprint_m", "width_m"), [(2e-3, 7e-3), (4e-3, 7e-3), (8e-3, 7e-3), (4e-3, 2e-3)]
)
def test_share_of_mixed_pixels_follows_footprint_over_width(
    footprint_m: float, width_m: float
) -> None:
    """A beam is mixed when its sub-rays straddle a mouth edge. Across a groove the mixed
    band is min(2E, w + E) wide, E being the footprint pattern's extent across the groove."""
    angle = 0.1  # so that the columns sample every phase of the grid against the groove
    beam = BeamProfile(footprint_m=footprint_m, divergence_rad=0.0)
    scene = groove_panel(width_m, angle)
    step = 0.5e-3
    window = (-0.08, 0.08, -0.03, 0.03)
    _, truth = simulate_scan(
        scene, EPOCH, step_rad=step, options=ScanOptions(window_rad=window), beam=beam
    )
    across = np.array([-math.sin(angle), math.cos(angle)])
    projection = beam.pattern() @ across * footprint_m / 4.0
    extent = projection.max() - projection.min()
    band = min(2 * extent, width_m + extent)
    columns = truth.mixed.shape[1]
    expected = band / math.cos(angle) / step * columns
    assert truth.mixed.sum() == pytest.approx(expected, rel=0.04)


# --- noise and dropouts ----------------------------------------------------------------


def test_range_noise_follows_the_power_model_along_the_beam() -> None:
    sigma = 0.3e-3
    # Reflectance 0.5 +- 50 %: powers stay below 1, where the intensity is not clipped.
    scene = replace(flat_scene(1.0, grain_contrast=0.5, wood_reflectance=0.5), range_noise_m=sigma)
    window = (-0.2, 0.2, -0.2, 0.2)
    noisy, _ = simulate_scan(
        scene, EPOCH, step_rad=2e-3, options=ScanOptions(window_rad=window), seed=5, beam=CARD
    )
    exact, _ = simulate_scan(
        replace(scene, range_noise_m=0.0),
        EPOCH,
        step_rad=2e-3,
        options=ScanOptions(window_rad=window),
        seed=5,
        beam=CARD,
    )
    assert np.array_equal(noisy.valid, exact.valid)
    on_panel = exact.valid & (exact.intensity > 0.2)
    residual = (
        np.linalg.norm(noisy.xyz, axis=-1)[on_panel] - np.linalg.norm(exact.xyz, axis=-1)[on_panel]
    )
    power = exact.intensity[on_panel]
    model = sigma * np.sqrt(0.8 / power)
    z = residual / model
    assert z.size > 30000
    assert z.std() == pytest.approx(1.0, abs=0.02)
    assert abs(z.mean()) < 4 / math.sqrt(z.size)
    # Falls with intensity: the dark grain's residuals are wider by sqrt of the power ratio.
    dark, bright = power < np.quantile(power, 0.25), power > np.quantile(power, 0.75)
    ratio = residual[dark].std() / residual[bright].std()
    assert ratio == pytest.approx(
        np.sqrt(np.mean(1 / power[dark]) / np.mean(1 / power[bright])), rel=0.05
    )
    assert ratio > 1.1
    cross = np.cross(noisy.xyz[on_panel], exact.xyz[on_panel])
    assert np.abs(cross).max() < 1e-12


def test_range_noise_grows_with_range() -> None:
    stds = []
    for distance in (1.0, 3.0):
        scene = replace(flat_scene(distance), range_noise_m=0.3e-3)
        half = 0.25 / distance
        window = (-half, half, -half, half)
        noisy, _ = simulate_scan(
            scene, EPOCH, step_rad=half / 100, options=ScanOptions(window_rad=window), beam=CARD
        )
        exact, _ = simulate_scan(
            replace(scene, range_noise_m=0.0),
            EPOCH,
            step_rad=half / 100,
            options=ScanOptions(window_rad=window),
            beam=CARD,
        )
        residual = np.linalg.norm(noisy.xyz, axis=-1) - np.linalg.norm(exact.xyz, axis=-1)
        stds.append(residual[exact.valid].std())
        model = 0.3e-3 * np.sqrt(0.8 / exact.intensity[exact.valid])
        assert stds[-1] == pytest.approx(np.sqrt(np.mean(model**2)), rel=0.03)
    # Power falls with range squared, sigma with its square root: sigma ~ range.
    assert stds[1] / stds[0] == pytest.approx(3.0, rel=0.03)


def test_weak_returns_drop_out() -> None:
    # A wall of reflectance 0.05 at 3.162 m returns about the dropout power 0.005 and is
    # lost with probability exp(-(power / 0.005)^2), about 1/e. The wood is never lost.
    wall_m = math.sqrt(10.0)
    scene = Scene(
        panel=Panel(0.2, 0.2, 0.03, 1.0),
        grooves=(),
        background_distance_m=wall_m,
        epoch=EPOCH,
        background_reflectance=0.05,
    )
    window = (-0.1, 0.1, 0.12, 0.2)
    scan, _ = simulate_scan(
        scene, EPOCH, step_rad=1e-3, options=ScanOptions(window_rad=window), beam=CARD
    )
    d = directions_of(window, 1e-3)
    # Lambertian wall: power = reflectance x cos / range^2 = 0.05 d_y^3 / wall^2.
    power = 0.05 * d[:, 1] ** 3 / wall_m**2
    expected = np.mean(np.exp(-((power / CARD.dropout_power) ** 2)))
    assert 1 - scan.valid.mean() == pytest.approx(expected, abs=0.02)
    assert expected == pytest.approx(math.exp(-1.0), abs=0.1)
    on_wood, _ = simulate_scan(
        scene,
        EPOCH,
        step_rad=1e-3,
        options=ScanOptions(window_rad=(-0.08, 0.08, -0.08, 0.08)),
        beam=CARD,
    )
    assert on_wood.valid.all()


# --- determinism -------------------------------------------------------------------------


@pytest.mark.slow
def test_same_seed_and_time_give_the_same_bytes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scene = builtin_scene("paper-scan1")
    a, ta = simulate_scan(scene, EPOCH, step_rad=3e-3, seed=11, beam=CARD)
    monkeypatch.setattr(instrument, "MAX_THREADS", 1)
    monkeypatch.setattr(instrument, "CHUNK_SUB_RAYS", 4096)  # other chunks, one thread
    b, tb = simulate_scan(scene, EPOCH, step_rad=3e-3, seed=11, beam=CARD)
    assert np.array_equal(a.xyz, b.xyz, equal_nan=True)
    assert np.array_equal(a.intensity, b.intensity) and np.array_equal(ta.mixed, tb.mixed)
    for name, scan in (("a", a), ("b", b)):
        write_ptx(tmp_path / f"{name}.ptx", scan)
    assert (tmp_path / "a.ptx").read_bytes() == (tmp_path / "b.ptx").read_bytes()
    other, _ = simulate_scan(scene, EPOCH, step_rad=3e-3, seed=12, beam=CARD)
    both = a.valid & other.valid
    assert np.mean(a.xyz[both] != other.xyz[both]) > 0.99


# --- scenes: profiles, shapes, growth, roughness, the paper's ---------------------------


@pytest.mark.parametrize("shape", ["v", "rounded", "rect"])
def test_points_in_a_break_lie_on_its_cross_section(shape: str) -> None:
    g = Groove(
        start_m=(-0.15, -0.01),
        end_m=(0.15, 0.01),
        via_m=((0.0, 0.02),),
        width_m=0.008,
        depth_m=0.006,
        width_profile=(0.5, 1.0, 0.75),
        depth_profile=(0.5, 1.0, 0.5),
        shape=shape,
    )
    scene = replace(flat_scene(1.0), grooves=(g,))
    scan, truth = simulate_scan(
        scene, EPOCH, step_rad=0.5e-3, options=ScanOptions(window_rad=(-0.16, 0.16, -0.02, 0.04))
    )
    hits = cast_detailed(directions_of((-0.16, 0.16, -0.02, 0.04), 0.5e-3), scene, EPOCH)
    in_break = hits.groove == 0
    assert in_break.sum() > 2000
    abd = scene.frame.from_scanner(scan.xyz.reshape(-1, 3)[in_break])
    # The void is the union of the segments' voids: the deepest segment profile wins.
    vertices, widths, depths = g.profile_at(EPOCH)
    expected = np.zeros(abd.shape[0])
    x_best = np.full(abd.shape[0], np.inf)
    slope = np.zeros(abd.shape[0])
    for i in range(2):
        p, q = vertices[i], vertices[i + 1]
        u = np.clip((abd[:, :2] - p) @ (q - p) / ((q - p) @ (q - p)), 0, 1)
        gap = np.linalg.norm(abd[:, :2] - (p + u[:, None] * (q - p)), axis=1)
        half_w = (widths[i] + u * (widths[i + 1] - widths[i])) / 2
        full = depths[i] + u * (depths[i + 1] - depths[i])
        x = gap / half_w
        if shape == "v":
            profile = full * np.clip(1 - x, 0, None)
        elif shape == "rounded":
            profile = full * np.sqrt(np.clip(1 - x * x, 0, None))
        else:
            profile = np.where(x <= 1, full, 0.0)
        deeper = profile > expected
        expected = np.where(deeper, profile, expected)
        x_best = np.minimum(x_best, x)
        # How fast the profile changes sideways: a depth error of the hit is this times
        # its (tiny) sideways error, without bound at the rim of a rounded break.
        with np.errstate(divide="ignore", invalid="ignore"):
            steep = full / half_w * x / np.sqrt(np.clip(1 - x * x, 1e-30, None))
        slope = np.where(deeper, steep, slope)
    # The square-cut ends are vertical walls at any depth; leave them out.
    ends = g.vertices_m[[0, -1]]
    along = [(g.vertices_m[1] - ends[0]), (ends[1] - g.vertices_m[-2])]
    u_start = (abd[:, :2] - ends[0]) @ (along[0] / np.linalg.norm(along[0]))
    u_end = (abd[:, :2] - ends[1]) @ (along[1] / np.linalg.norm(along[1]))
    body = (np.abs(u_start) > 1e-9) & (np.abs(u_end) > 1e-9)
    assert body.mean() > 0.95
    wall = hits.surface[in_break] == Surface.GROOVE_WALL
    if shape == "rect":
        # Rect: the side walls at the mouth's edge, the floor at the full depth.
        assert np.abs(x_best[body & wall] - 1).max() < 1e-9
        body &= ~wall
        slope[:] = 0.0
    tolerance = 1e-9 * (1 + np.where(shape == "rounded", slope, 0.0))
    assert np.all(np.abs(abd[body, 2] - expected[body]) < tolerance[body])
    t = truth.grooves[0]
    assert t.width_profile_m.max() == pytest.approx(0.008) and t.depth_m == pytest.approx(0.006)


def test_growth_linear_accelerating_and_in_length() -> None:
    day = 86400.0
    g = Groove(
        start_m=(-0.1, 0.0),
        end_m=(0.1, 0.0),
        width_m=0.004,
        depth_m=0.003,
        width_rate_m_per_s=0.1e-3 / day,
        width_accel_m_per_s2=0.02e-3 / day**2,
        length_rate_m_per_s=1e-3 / day,
        epoch=EPOCH,
    )
    widths = [g.width_at(EPOCH + dt.timedelta(days=n)) for n in (0, 1, 2, 10)]
    # w0 + r t + a t^2 / 2 at 0, 1, 2, 10 days.
    assert widths == pytest.approx([0.004, 0.00411, 0.00424, 0.006], abs=1e-12)
    scene = replace(flat_scene(1.0), grooves=(g,))
    at = EPOCH + dt.timedelta(days=10)
    truth = simulate_scan(scene, at, step_rad=7e-3)[1].grooves[0]
    assert truth.length_m == pytest.approx(0.21, abs=1e-12)
    assert truth.width_m == pytest.approx(0.006, abs=1e-12)
    again = simulate_scan(scene, at, step_rad=7e-3)[1].grooves[0]
    assert np.array_equal(truth.centerline_m, again.centerline_m)


def test_a_rough_face_is_hit_on_its_height_field() -> None:
    scene = flat_scene(1.0, roughness_m=0.05e-3, texture_seed=3)
    scan, _ = simulate_scan(
        scene, EPOCH, step_rad=1e-3, options=ScanOptions(window_rad=(-0.2, 0.2, -0.2, 0.2))
    )
    abd = scene.frame.from_scanner(scan.points)
    height = scene.roughness.height_m(abd[:, :2])
    assert np.abs(abd[:, 2] + height).max() < 1e-11
    assert abd[:, 2].std() == pytest.approx(0.05e-3, rel=0.2)


def test_the_papers_scenes_scan_1_across_and_scan_2_along_the_scan_lines() -> None:
    directions = {}
    for name in ("paper-scan1", "paper-scan2"):
        scene = load_scene(name)
        assert len(scene.grooves) == 5 and scene.grooves[4].parent == 2
        _, truth = simulate_scan(scene, EPOCH, step_rad=7e-3)
        ends = [g.end_m - g.start_m for g in truth.grooves]
        directions[name] = [e / np.linalg.norm(e) for e in ends]
        # 1, 2 and 4 roughly parallel (within 10 degrees), 3 at more than 10 degrees.
        for k in (1, 3):
            assert abs(directions[name][0] @ directions[name][k]) > math.cos(math.radians(10))
        assert abs(directions[name][0] @ directions[name][2]) < math.cos(math.radians(10))
        assert truth.grooves[2].width_profile_m.max() == pytest.approx(0.007)
    # Scan 1: the parallel breaks run horizontally, across the vertical scan lines; Scan 2:
    # vertically, along them.
    assert abs(directions["paper-scan1"][0][2]) < 0.1
    assert abs(directions["paper-scan2"][0][2]) > 0.99
    # Break 4 runs off the right edge: its truth is clipped to the face.
    assert (
        load_scene("paper-scan1").grooves[3].length_m
        > simulate_scan(load_scene("paper-scan1"), EPOCH)[1].grooves[3].length_m
    )


def test_truth_json_carries_profiles_and_the_mixed_mask(tmp_path: Path) -> None:
    scene = builtin_scene("paper-scan1")
    scan, truth = simulate_scan(scene, EPOCH, step_rad=3e-3, beam=CARD)
    out = tmp_path / "truth.json"
    write_truth(out, truth)
    doc = json.loads(out.read_text())
    mixed = doc["mixed_pixels"]
    assert mixed["shape"] == list(scan.shape) and mixed["order"] == "row-major"
    mask = mask_from_runs(mixed["runs"], scan.shape)
    assert np.array_equal(mask, truth.mixed) and mixed["count"] == mask.sum() > 100
    assert not np.any(mask & ~scan.valid)
    g = doc["grooves"][2]
    assert len(g["centerline_m"]) == len(g["width_profile_m"]) == len(g["depth_profile_m"])
    assert g["shape"] == "rect" and doc["grooves"][4]["parent"] == 2
    steps = np.diff(np.array(g["arc_m"]))
    assert steps.max() <= 1e-3 + 1e-12 and g["length_m"] == pytest.approx(np.array(g["arc_m"])[-1])
    # Centreline samples on the face plane.
    face = scene.frame.from_scanner(np.array(g["centerline_m"]))
    assert np.abs(face[:, 2]).max() < 1e-12


def test_sim_backend_beam_and_preset_options() -> None:
    with make_scanner("sim", beam="hds7000", preset="middle", clock=lambda: EPOCH) as s:
        scan = s.scan()
        assert s.last_truth is not None and s.last_truth.mixed.any()
    assert scan.settings.step_rad == pytest.approx(3.5e-3)
    assert scan.settings.quality == "footprint-64"
    with pytest.raises(Exception, match="unknown beam"):
        make_scanner("sim", beam="laser")
    with pytest.raises(Exception, match="field of view"):
        make_scanner("sim").configure(window_rad=(-0.1, 0.1, -1.5, 0.1))
    with pytest.raises(Exception, match="unknown resolution preset"):
        make_scanner("sim", preset="max")
    _ = transverse_basis  # the basis used by the sub-ray pattern is public
