"""Break measurement on simulated scans with known truth, and its bad inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from crackwatch.daemon.measure.analysis import detect_panel, measure_breaks
from crackwatch.daemon.measure.reference import fit_reference_plane
from crackwatch.daemon.measure.segment import connected_regions, detection_threshold_m
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.errors import GeometryError
from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove


def _match(breaks, truth):
    """Each true groove's nearest measured break (by mean centreline distance)."""
    out = []
    for g in truth.grooves:
        mid = (np.asarray(g.start_m) + np.asarray(g.end_m)) / 2
        out.append(min(breaks, key=lambda b: np.linalg.norm(b.centerline_m.mean(0) - mid)))
    return out


def test_reference_plane_recovers_a_tilted_plane_and_its_noise():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-0.2, 0.2, size=(5000, 2))
    normal = np.array([0.1, -0.99, 0.05])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    pts = np.array([0, 1.0, 0]) + uv[:, :1] * e1 + uv[:, 1:] * e2
    pts += normal * rng.normal(0, 0.0005, size=(5000, 1))
    # 30 % far outliers (a background) must not move the plane.
    pts[:1500] += normal * 1.5
    plane = fit_reference_plane(pts)
    assert abs(abs(plane.normal @ normal) - 1) < 1e-5
    assert plane.noise_sigma_m == pytest.approx(0.0005, rel=0.1)
    assert plane.normal @ (plane.origin - 0) > 0, "normal points away from the scanner"


def test_detection_threshold_grows_with_noise_and_count():
    assert detection_threshold_m(0.001, 100_000) > detection_threshold_m(0.001, 1000)
    assert detection_threshold_m(0.002, 1000) == pytest.approx(
        2 * detection_threshold_m(0.001, 1000)
    )
    assert detection_threshold_m(0.001, 10) == pytest.approx(0.003)


def test_connected_regions_follow_edges_and_drop_small_groups():
    candidate = np.array([1, 1, 1, 0, 1, 1, 0, 1, 1, 1, 1], dtype=bool)
    edges = np.array([[0, 1], [1, 2], [2, 3], [4, 5], [7, 8], [8, 9], [9, 10], [3, 4]])
    regions = connected_regions(candidate, edges)
    assert [sorted(r.tolist()) for r in regions] == [[7, 8, 9, 10], [0, 1, 2]]


def test_seeded_regions_keep_only_groups_with_a_strong_point():
    """Hysteresis: weak points form the groups, and a group without any strong point
    (noise that passed only the weak test) is no break."""
    candidate = np.array([1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1], dtype=bool)
    seed = np.zeros(11, dtype=bool)
    seed[[1, 9]] = True
    edges = np.array([[0, 1], [1, 2], [4, 5], [5, 6], [8, 9], [9, 10]])
    regions = connected_regions(candidate, edges, seed=seed)
    assert [sorted(r.tolist()) for r in regions] == [[0, 1, 2], [8, 9, 10]]


def test_growth_threshold_is_below_the_detection_and_keeps_noise_clusters_small():
    """On a face of pure Gaussian noise on an 8-neighbour grid, the growth threshold
    lets each beam have GROWTH_RATE deeper neighbours on average, at most 3 sigma."""
    from crackwatch.daemon.measure.segment import GROWTH_RATE, growth_threshold_m

    sigma = 0.0003
    growth = growth_threshold_m(sigma, 8.0)
    assert 1.5 * sigma < growth < detection_threshold_m(sigma, 10_000)
    assert growth_threshold_m(sigma, 1e6) == pytest.approx(3 * sigma)
    depth = np.random.default_rng(1).normal(0.0, sigma, (400, 400))
    deeper = depth > growth
    # Each beam's eight neighbours, counted through the interior of the grid.
    neighbours = sum(
        np.roll(np.roll(deeper, di, 0), dj, 1)[1:-1, 1:-1]
        for di in (-1, 0, 1)
        for dj in (-1, 0, 1)
        if (di, dj) != (0, 0)
    )
    assert np.mean(neighbours) == pytest.approx(GROWTH_RATE, rel=0.05)


@pytest.mark.slow
def test_grooves_of_known_width_are_measured_within_tolerance(fine_scan):
    scan, truth = fine_scan
    result = analyze(scan)
    breaks = result.measurement.breaks
    assert len(breaks) == len(truth.grooves)
    spacing = result.measurement.panel.mouths.spacing_m
    for b, g in zip(_match(breaks, truth), truth.grooves, strict=True):
        # A tenth of the point spacing (0.2 mm here) on the width, 3 sigma.
        assert abs(b.width_median_m - g.width_m) < max(0.1 * spacing, 3 * b.width_sigma_m)
        assert abs(b.depth_m - g.depth_m) < 0.0005
        assert abs(b.length_m - g.length_m) < 2 * spacing
        # The centreline lies on the face, along the groove.
        start, end = np.asarray(g.start_m), np.asarray(g.end_m)
        d = end - start
        t = np.clip((b.centerline_m - start) @ d / (d @ d), 0, 1)
        offset = np.linalg.norm(b.centerline_m - (start + t[:, None] * d), axis=1)
        assert offset.max() < g.width_m / 2
        assert len(b.width_profile_m) == len(b.centerline_m)


@pytest.mark.slow
def test_a_wider_groove_measures_wider(scene):
    widths = []
    for w in (0.005, 0.009):
        g = dataclasses.replace(scene.grooves[0], width_m=w)
        s = dataclasses.replace(scene, grooves=(g,))
        scan, _ = simulate_scan(s, s.epoch, step_rad=2e-3, seed=5)
        (b,) = analyze(scan).measurement.breaks
        widths.append(b.width_median_m)
    assert widths[1] - widths[0] == pytest.approx(0.004, abs=0.0004)


def test_a_scan_without_breaks_reports_none(plain_scene):
    scan, _ = simulate_scan(plain_scene, plain_scene.epoch, step_rad=3e-3, seed=2)
    assert analyze(scan).measurement.breaks == ()


def test_coarse_card_step_still_finds_the_main_break(scene):
    scan, truth = simulate_scan(scene, scene.epoch, step_rad=7e-3, seed=4)
    result = analyze(scan)
    spacing = result.measurement.panel.mouths.spacing_m
    main = _match(result.measurement.breaks, truth)[0]
    assert abs(main.width_median_m - truth.grooves[0].width_m) < spacing / 4


@pytest.mark.slow
def test_background_near_the_panel_edge_is_not_a_break(scene):
    """A groove-free panel turned more, so its edges graze the wall behind."""
    panel = dataclasses.replace(scene.panel, yaw_rad=0.4)
    s = dataclasses.replace(scene, panel=panel, grooves=())
    scan, _ = simulate_scan(s, s.epoch, step_rad=2e-3, seed=6)
    panel_detection = detect_panel(scan)
    depth = panel_detection.depth_m[panel_detection.on_panel]
    assert depth.max() < 0.01, "no background point is taken for the panel"
    assert analyze(scan).measurement.breaks == ()


@pytest.mark.slow
def test_a_groove_near_the_edge_is_not_confused_with_the_edge(scene):
    g = Groove(start_m=(-0.15, 0.135), end_m=(0.15, 0.135), width_m=0.006, depth_m=0.004)
    s = dataclasses.replace(scene, grooves=(g,))
    scan, _truth = simulate_scan(s, s.epoch, step_rad=2e-3, seed=7)
    (b,) = analyze(scan).measurement.breaks
    assert b.width_median_m == pytest.approx(0.006, abs=0.0004)
    assert b.length_m == pytest.approx(0.30, abs=0.006)


def _scan_of(points: np.ndarray, shape: tuple[int, int]) -> Scan:
    xyz = points.reshape(*shape, 3)
    return Scan(xyz=xyz, intensity=np.ones(shape), valid=np.isfinite(xyz[..., 0]))


def test_a_scan_with_all_points_missing_is_a_clear_error():
    scan = _scan_of(np.full((20, 3), np.nan), (4, 5))
    with pytest.raises(GeometryError, match="no valid points"):
        analyze(scan)


def test_an_exactly_planar_scan_is_a_clear_error():
    a, b = np.meshgrid(np.linspace(-0.1, 0.1, 20), np.linspace(-0.1, 0.1, 20))
    pts = np.column_stack([a.ravel(), np.ones(a.size), b.ravel()])
    with pytest.raises(GeometryError):
        analyze(_scan_of(pts, (20, 20)))


def test_mesh_that_does_not_match_the_panel_is_refused(fine_scan):
    import trimesh

    scan, _ = fine_scan
    panel = detect_panel(scan)
    with pytest.raises(GeometryError, match="vertices"):
        measure_breaks(panel, trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]]))


def test_collinear_fragments_merge_and_parallel_breaks_stay_apart():
    from crackwatch.daemon.measure.segment import merge_fragments

    spacing = 0.007
    t = np.arange(0, 0.05, spacing)
    run = np.column_stack([t, 0.3 * t])
    line_a = np.vstack([run, run + np.array([0.07, 0.021])])  # two runs, a 20 mm gap
    line_b = line_a + np.array([0.0, 0.08])  # a parallel break 80 mm away
    uv = np.vstack([line_a, line_b])
    n = len(run)
    regions = [np.arange(i * n, (i + 1) * n) for i in range(4)]
    merged = merge_fragments(regions, uv, spacing)
    assert sorted(sorted(m.tolist()) for m in merged) == [
        list(range(0, 2 * n)),
        list(range(2 * n, 4 * n)),
    ]
    far = [regions[0], regions[1] + 0]
    uv_far = uv.copy()
    uv_far[n : 2 * n] += np.array([0.1, 0.03])  # the same line, but 100 mm further along: no merge
    assert len(merge_fragments(far, uv_far, spacing)) == 2


def test_fragments_merge_by_their_strong_points_not_the_noise_they_grew():
    """Two pieces of one break in line at the card's 7 mm spacing, the second with a
    cluster of weak (grown) beams at the side of its near end: read from its strong
    beams it still points at the first, and they merge; read from all its beams it
    would turn aside and stay apart."""
    from crackwatch.daemon.measure.segment import merge_fragments

    spacing = 0.007
    first = np.column_stack([np.arange(0, 0.05, spacing), np.zeros(8)])
    second = np.column_stack([np.arange(0.084, 0.12, spacing), np.zeros(6)])
    grown = np.array(
        [[0.084, 0.007], [0.084, 0.014], [0.091, 0.014], [0.084, 0.021], [0.091, 0.021]]
    )
    uv = np.vstack([first, second, grown])
    strong = np.r_[np.ones(14, dtype=bool), np.zeros(5, dtype=bool)]
    regions = [np.arange(8), np.arange(8, 19)]
    assert len(merge_fragments(regions, uv, spacing)) == 2
    (merged,) = merge_fragments(regions, uv, spacing, strong)
    assert sorted(merged.tolist()) == list(range(19))


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free) reads this 6 mm rectangle 6.50 mm wide (outside 0.5 mm "
    "and its 3 sigma): docs/limitations.md",
)
def test_a_break_running_off_the_panel_edge_is_not_confused_with_the_edge(scene):
    """The groove opens the panel's side: it ends at the edge, and the edge (where
    the beams fall past the panel) is no break."""
    g = Groove(start_m=(0.05, 0.02), end_m=(0.25, 0.06), width_m=0.006, depth_m=0.004)
    s = dataclasses.replace(scene, grooves=(g,))
    scan, truth = simulate_scan(s, s.epoch, step_rad=2e-3, seed=11)
    result = analyze(scan)
    spacing = result.measurement.panel.mouths.spacing_m
    (b,) = result.measurement.breaks
    (t,) = truth.grooves
    assert b.width_median_m == pytest.approx(0.006, abs=max(0.0005, 3 * b.width_sigma_m))
    # On the face the groove is cut by the edge (x = 0.2 m): its length there,
    # less the outline's one-spacing margin.
    assert b.length_m == pytest.approx(t.length_m, abs=3 * spacing)
    assert b.length_m < g.length_m - 0.03


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["rect", "v", "rounded"])
@pytest.mark.parametrize("sigma_mm", [0.0, 0.4, 1.1, 2.5])
def test_section_model_is_the_section_blurred_by_the_footprint(shape, sigma_mm):
    """Oracle: the section sampled densely, each sample weighted by the cosine of its
    slope (taken numerically), and the footprint's power-weighted mean summed directly."""
    from crackwatch.daemon.measure.section import model_brightness, model_depth, section

    width, depth, centre, sigma = 6e-3, 4e-3, 0.3e-3, sigma_mm * 1e-3
    # Off the edges and the V's apex, where an unblurred beam's power is undefined.
    v = np.linspace(-9e-3, 9e-3, 61) + 0.07e-3
    edges = np.linspace(centre - width / 2, centre + width / 2, 200_001)
    y = (edges[1:] + edges[:-1]) / 2
    profile = depth * section(shape, (y - centre) / (width / 2))
    slope = np.diff(depth * section(shape, (edges - centre) / (width / 2))) / np.diff(edges)
    weight = np.ones_like(y) if shape == "rect" else 1 / np.hypot(1, slope)
    if sigma == 0:
        expected = np.interp(
            v, edges, depth * section(shape, (edges - centre) / (width / 2)), left=0, right=0
        )
        expected_power = np.interp(v, y, weight, left=1.0, right=1.0)
    else:
        kernel = np.exp(-0.5 * ((v[:, None] - y[None, :]) / sigma) ** 2)
        kernel /= sigma * np.sqrt(2 * np.pi)
        # Outside the mouth the face returns weight 1 at depth 0.
        # The midpoint rule over cells that tile the mouth exactly.
        kernel *= edges[1] - edges[0]
        expected_power = 1 - kernel @ (1 - weight)
        expected = kernel @ (weight * profile) / expected_power
    np.testing.assert_allclose(
        model_brightness(v, shape, width, depth, centre, sigma),
        expected_power,
        atol=1e-3 if shape == "rounded" else 1e-9,
        rtol=0,
    )
    got = model_depth(v, shape, width, depth, centre, sigma)
    # The rectangle and the V are closed forms (the dense sum's own error is far below
    # 1e-9 m); the rounded section's 32-node quadrature (its edges are square-root
    # steep) is good to a few micrometres.
    tolerance = 2e-5 if shape == "rounded" else 1e-9
    np.testing.assert_allclose(got, expected, atol=tolerance, rtol=0)


def test_a_section_narrower_than_the_footprint_takes_the_known_blur():
    """Under a 0.94 mm blur a 2.4 mm rectangle shows its area and its spread only: with
    the blur pinned to the known one its width and depth come back; left free, the fit
    could trade the section's spread for blur along that ridge."""
    from crackwatch.daemon.measure.section import ScanBlur, fit_section, model_depth, resolved

    width, depth, sigma = 2.4e-3, 3e-3, 0.94e-3
    rng = np.random.default_rng(3)
    v = rng.uniform(-6e-3, 6e-3, 800)
    d = model_depth(v, "rect", width, depth, 0.0, sigma) + rng.normal(0, 0.1e-3, v.size)
    spacing = 1e-3
    assert not resolved(width, sigma, spacing)
    fit = fit_section(v, d, 2e-3, 2e-3, sigma, spacing, ScanBlur(1.0, 1.0))
    assert fit.shape == "rect"
    assert fit.sigma_m == pytest.approx(sigma, rel=1e-5)
    assert fit.depth_m == pytest.approx(depth, abs=0.2e-3)
    assert fit.width_m == pytest.approx(width, abs=0.2e-3)
    # A blur pinned too wide reads the same beams as a narrower, deeper section.
    wide = fit_section(v, d, 2e-3, 2e-3, sigma, spacing, ScanBlur(1.2, 1.2))
    assert wide.width_m < fit.width_m and wide.depth_m > fit.depth_m


@pytest.mark.slow
def test_a_groove_narrower_than_the_footprint_is_measured_with_the_scans_blur(scene):
    """A 3 mm groove under the HDS 7000's 3.8 mm footprint, beside an 8 mm one that shows
    the blur: the wide one measures the blur (its ratio to the nominal near 1) and the
    narrow one is fitted with it, so its depth is not read as a narrower, deeper slot
    (a free blur read it 4.9-5.0 mm deep and 2.5 mm wide)."""
    from crackwatch.sim.backend import BEAMS

    wide = Groove(start_m=(-0.15, 0.06), end_m=(0.15, 0.08), width_m=0.008, depth_m=0.005)
    narrow = Groove(start_m=(-0.15, -0.06), end_m=(0.15, -0.04), width_m=0.003, depth_m=0.004)
    s = dataclasses.replace(scene, grooves=(wide, narrow))
    scan, truth = simulate_scan(s, s.epoch, step_rad=2e-3, seed=1, beam=BEAMS["hds7000"])
    breaks = analyze(scan).measurement.breaks
    assert len(breaks) == 2
    got_wide, got_narrow = _match(breaks, truth)
    assert got_wide.blur_ratio == pytest.approx(1.0, abs=0.15)
    assert got_narrow.blur_ratio is None
    assert got_wide.to_json("B1")["section_resolved"] is True
    assert got_narrow.to_json("B2")["section_resolved"] is False
    assert abs(got_narrow.depth_m - 0.004) < 0.0006
    assert abs(got_narrow.width_median_m - 0.003) < 0.0005


def _noisy_beams(
    section: tuple[str, float, float, float], seed: int, span: float, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n beams at random offsets within +-span across a modelled section (shape, width,
    depth, blur sigma): their depths with 0.3 mm of range noise and their brightness with
    15 % (grain) noise."""
    from crackwatch.daemon.measure.section import model_brightness, model_depth

    shape, width, depth, sigma = section
    rng = np.random.default_rng(seed)
    v = rng.uniform(-span, span, n)
    d = model_depth(v, shape, width, depth, 0.0, sigma) + rng.normal(0, 0.3e-3, v.size)
    b = model_brightness(v, shape, width, depth, 0.0, sigma) * rng.normal(1, 0.15, v.size)
    return v, d, b


@pytest.mark.slow
def test_the_walls_brightness_tells_a_v_from_a_rectangle():
    """A 5 mm V under a 0.94 mm blur, 20 noisy draws. Its tilted walls return less than
    the face, which pulls the straddling beams' depths up: in depth alone it looks like
    a narrower rectangle, and the fit mostly takes one (more than 1.5 mm off). The
    beams' brightness (15% grain noise) shows the dimmer walls: the V, to 0.2 mm. With
    the blur capped at the scan's widest, no fit widens it past that."""
    from crackwatch.daemon.measure.section import (
        Brightness,
        ScanBlur,
        fit_section,
    )

    width, depth, sigma = 5e-3, 4e-3, 0.94e-3
    depth_only_err, bright_err, bright_v = [], [], 0
    for seed in range(20):
        v, d, b = _noisy_beams(("v", width, depth, sigma), seed, 7e-3, 1500)
        depth_only = fit_section(v, d, 0.7 * width, 2.5e-3, sigma, 1e-3)
        bright = fit_section(
            v, d, 0.7 * width, 2.5e-3, sigma, 1e-3, ScanBlur(1.0, 1.0), Brightness(b, 0.15, 200)
        )
        capped = fit_section(v, d, 0.7 * width, 2.5e-3, sigma, 1e-3, ScanBlur(1.0, 1.0))
        for fit in (bright, capped):
            assert fit.sigma_m <= sigma * (1 + 1e-6) + 1e-6
        depth_only_err.append(abs(depth_only.width_m - width))
        bright_err.append(abs(bright.width_m - width))
        bright_v += bright.shape == "v"
    assert bright_v >= 18
    assert np.median(bright_err) < 0.2e-3 < 1.5e-3 < np.median(depth_only_err)


def test_brightness_keeps_a_rectangle_a_rectangle():
    """The same draws of a 5 mm x 4 mm rectangle: its floor returns as much as the face,
    and the brightness keeps the rectangle (an unweighted model reads it right too)."""
    from crackwatch.daemon.measure.section import (
        Brightness,
        fit_section,
    )

    width, depth, sigma = 5e-3, 4e-3, 0.94e-3
    errors, rect = [], 0
    for seed in range(20):
        v, d, b = _noisy_beams(("rect", width, depth, sigma), seed, 7e-3, 1500)
        fit = fit_section(v, d, 0.7 * width, 2.5e-3, sigma, 1e-3, None, Brightness(b, 0.15, 200))
        errors.append(abs(fit.width_m - width))
        rect += fit.shape == "rect"
    assert rect >= 18
    assert np.median(errors) < 0.2e-3


@pytest.mark.slow
def test_brightness_shows_a_v_too_narrow_to_resolve():
    """A V 2.5 mm wide and deep under a 0.94 mm blur (too narrow to resolve: under three
    blur sigmas), 20 noisy draws, with the scan's blur known: in depth alone it is taken
    as a rectangle and read about 2.3 mm too narrow; its dimmer walls make it a V, read
    to 0.2 mm of width and 0.5 mm of depth. A rectangle as narrow stays a rectangle."""
    from crackwatch.daemon.measure.section import (
        Brightness,
        ScanBlur,
        fit_section,
    )

    sigma = 0.94e-3
    for shape, width, depth in (("v", 2.5e-3, 2.5e-3), ("rect", 2.4e-3, 2.5e-3)):
        width_err, depth_err, right, blind_err = [], [], 0, []
        for seed in range(20):
            v, d, b = _noisy_beams((shape, width, depth, sigma), seed, 5e-3, 600)
            blind = fit_section(v, d, 1.5e-3, 1.5e-3, sigma, 1e-3, ScanBlur(1.0, 1.0))
            fit = fit_section(
                v, d, 1.5e-3, 1.5e-3, sigma, 1e-3, ScanBlur(1.0, 1.0), Brightness(b, 0.15, 200)
            )
            assert blind.shape == "rect"
            blind_err.append(blind.width_m - width)
            width_err.append(abs(fit.width_m - width))
            depth_err.append(abs(fit.depth_m - depth))
            right += fit.shape == shape
        assert right >= 18
        assert np.median(width_err) < 0.2e-3
        assert np.median(depth_err) < 0.5e-3
        if shape == "v":
            assert np.median(blind_err) < -1.5e-3


@pytest.mark.parametrize("shape", ["v", "rounded"])
def test_smeared_model_is_the_mixed_footprint_then_the_offsets_smeared(shape):
    """Oracle: each beam mixes (power-weighted) over a footprint 0.5 mm wide, summed
    directly over a dense section; then the beams' offsets are spread by a 0.8 mm
    Gaussian, which averages their depths and powers, summed directly again."""
    from crackwatch.daemon.measure.section import model_brightness, model_depth, section

    width, depth, centre, mixing, smear = 6e-3, 4e-3, 0.3e-3, 0.5e-3, 0.8e-3
    edges = np.linspace(centre - width / 2, centre + width / 2, 12_001)
    y = (edges[1:] + edges[:-1]) / 2
    profile = depth * section(shape, (y - centre) / (width / 2))
    slope = np.diff(depth * section(shape, (edges - centre) / (width / 2))) / np.diff(edges)
    weight = 1 / np.hypot(1, slope)
    u = np.linspace(-15e-3, 15e-3, 1201)
    kernel = np.exp(-0.5 * ((u[:, None] - y[None, :]) / mixing) ** 2) * (edges[1] - edges[0])
    kernel /= mixing * np.sqrt(2 * np.pi)
    power = 1 - kernel @ (1 - weight)
    seen = kernel @ (weight * profile) / power
    v = np.linspace(-9e-3, 9e-3, 37)
    spread = np.exp(-0.5 * ((v[:, None] - u[None, :]) / smear) ** 2)
    spread /= spread.sum(axis=1, keepdims=True)
    sigma = np.hypot(mixing, smear)
    got = model_depth(v, shape, width, depth, centre, sigma, mixing)
    np.testing.assert_allclose(got, spread @ seen, atol=2e-5, rtol=0)
    got_power = model_brightness(v, shape, width, depth, centre, sigma, mixing)
    np.testing.assert_allclose(got_power, spread @ power, atol=2e-3, rtol=0)
    # A rectangle's floor returns as the face does: the split changes nothing.
    np.testing.assert_allclose(
        model_depth(v, "rect", width, depth, centre, sigma, mixing),
        model_depth(v, "rect", width, depth, centre, sigma),
    )


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free) labels the rectangle 'rounded' (hds7000) and reads the "
    "8 mm V 0.98 mm off (ideal beam): docs/limitations.md",
)
@pytest.mark.parametrize("beam", ["hds7000", "ideal"])
def test_a_v_beside_a_rectangle_reads_its_width_and_depth(scene, beam):
    """An 8 mm x 6 mm V beside a 7 mm x 4 mm rectangle, 1.5 mrad. With the HDS 7000's
    footprint the V's tilted walls dim the beams that straddle them; with the ideal beam
    nothing mixes. Both read the V within 0.6 mm of width and depth, as a V."""
    from crackwatch.sim.backend import BEAMS

    v_groove = Groove(
        start_m=(-0.15, 0.06), end_m=(0.15, 0.08), width_m=0.008, depth_m=0.006, shape="v"
    )
    rect = Groove(start_m=(-0.15, -0.06), end_m=(0.15, -0.04), width_m=0.007, depth_m=0.004)
    s = dataclasses.replace(scene, grooves=(v_groove, rect))
    scan, truth = simulate_scan(s, s.epoch, step_rad=1.5e-3, seed=3, beam=BEAMS[beam])
    breaks = analyze(scan).measurement.breaks
    assert len(breaks) == 2
    got_v, got_rect = _match(breaks, truth)
    assert got_v.shape == "v"
    assert got_rect.shape == "rect"
    assert abs(got_v.width_median_m - 0.008) < 0.0006
    assert abs(got_v.depth_m - 0.006) < 0.0006
    assert abs(got_rect.width_median_m - 0.007) < 0.0006
    assert abs(got_rect.depth_m - 0.004) < 0.0006


def test_brightness_says_nothing_without_intensities_or_when_clipped():
    """A constant intensity (a file that carries none), a face of one value, a face
    clipped at the top value, or too few face beams give no brightness; a textured face
    gives its level and scatter."""
    from crackwatch.daemon.measure.profile import relative_brightness

    rng = np.random.default_rng(0)
    assert relative_brightness(np.full(50, 0.5), np.full(200, 0.5)) is None
    assert relative_brightness(np.linspace(0.2, 0.6, 50), np.full(200, 0.5)) is None
    clipped = np.minimum(rng.normal(0.95, 0.1, 200), 1.0)
    assert relative_brightness(np.full(50, 0.6), clipped) is None
    face = rng.normal(0.8, 0.08, 200)
    assert relative_brightness(np.full(50, 0.4), face[:10]) is None
    # Few face beams, stored to four decimals as PTX does: the one or two at the
    # face's maximum are no clipping.
    stored = np.round(face[:60], 4)
    stored[np.argsort(stored)[-2]] = stored.max()
    assert relative_brightness(np.full(50, 0.4), stored) is not None
    got = relative_brightness(np.full(50, 0.4), face)
    assert got is not None
    np.testing.assert_allclose(got.relative, 0.4 / face.mean())
    assert got.face_sigma == pytest.approx(0.1, abs=0.02)
    assert got.n_face == 200


def test_a_rectangles_far_wall_dims_no_more_than_its_mouth():
    """At oblique incidence a rectangle's far wall shows over D tan of its mouth, but
    never over more than all of it: a narrow, deep slot cannot pass for a V's dimming
    by its depth alone."""
    from crackwatch.daemon.measure.section import SectionFit, model_dimming_m

    for width, depth, tan in ((1e-3, 20e-3, 0.3), (4e-3, 2e-3, 0.3), (2e-3, 50e-3, 0.9)):
        slot = SectionFit("rect", width, depth, 0.0, 0.3e-3, 0.0, np.inf)
        dimming = model_dimming_m(slot, 0.0, 5e-3, tan)
        assert 0.0 < dimming <= width * (1.0 - tan) + 1e-9
    wide = SectionFit("rect", 4e-3, 2e-3, 0.0, 0.3e-3, 0.0, np.inf)
    assert model_dimming_m(wide, 0.0, 5e-3, 0.3) == pytest.approx(2e-3 * 0.3 * 0.7, rel=1e-3)


def test_brightness_picks_the_shape_where_the_grid_hides_a_narrow_section():
    """A 4 mm x 4 mm V seen by a nearly ideal beam (0.14 mm blur, the scan's measured
    one) at 1 mm spacing: judged by its count width (2 mm) too narrow to resolve, and its
    blur too small to pin against the grid, its fit keeps a free blur; the brightness
    still makes it a V, 0.3 mm of width (depth alone: a rectangle about 2 mm narrow)."""
    from crackwatch.daemon.measure.section import (
        Brightness,
        ScanBlur,
        fit_section,
    )

    width, depth, sigma = 4e-3, 4e-3, 0.14e-3
    blur = ScanBlur(0.15, 0.2, 0.15)
    errors, blind_errors, v_count = [], [], 0
    for seed in range(10):
        v, d, b = _noisy_beams(("v", width, depth, sigma), seed, 6e-3, 600)
        blind = fit_section(v, d, 2e-3, 2e-3, 0.94e-3, 1e-3, blur)
        fit = fit_section(v, d, 2e-3, 2e-3, 0.94e-3, 1e-3, blur, Brightness(b, 0.15, 200))
        blind_errors.append(blind.width_m - width)
        errors.append(abs(fit.width_m - width))
        v_count += fit.shape == "v"
    assert v_count >= 9
    assert np.median(errors) < 0.3e-3
    assert np.median(blind_errors) < -1.5e-3


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_an_ideal_beams_smear_is_not_read_as_the_footprints_mixing(seed):
    """Paper Scan 2 with the ideal beam, 1 mrad: its V break narrows (6 -> 2.5 mm) and
    deepens along its length, and collapsed onto one section it shows a blur of about
    0.9 mm that no footprint made (its rectangles show 0.1-0.2 mm). Read as mixing, the
    power weighting made that V about 1.4 mm too deep; read as a smear, within 0.3 mm.
    The collapse scales each station's offsets by its width and its depths by its
    depth (seed 2: scaled by the count of deep beams alone, which is a shrinking share
    of a V's width as it gets shallower, it read 2.4 mm narrow and 3.8 mm deep)."""
    from crackwatch.sim.backend import BEAMS
    from crackwatch.sim.scene import builtin_scene

    scene = builtin_scene("paper-scan2")
    scan, truth = simulate_scan(scene, scene.epoch, step_rad=1e-3, seed=seed, beam=BEAMS["ideal"])
    got = _match(analyze(scan).measurement.breaks, truth)[0]
    true_depth = float(np.median(truth.grooves[0].depth_profile_m))
    true_width = float(np.median(truth.grooves[0].width_profile_m))
    assert got.shape == "v"
    assert abs(got.depth_m - true_depth) < 0.0003
    assert abs(got.width_median_m - true_width) < 0.0004


@pytest.mark.slow
def test_the_share_of_a_section_its_beams_show():
    """Oracle: a 3 mm x 3 mm V under a 0.9 mm footprint, its beams' power-weighted depths
    summed directly over a dense section and integrated across: the walls' weaker
    returns hide part of its area (the width integral is divided by that share). A
    rectangle's beams show all of it, and so does an unblurred beam."""
    from crackwatch.daemon.measure.section import section, seen_fraction

    width, depth, sigma = 3e-3, 3e-3, 0.9e-3
    edges = np.linspace(-width / 2, width / 2, 20_001)
    y = (edges[1:] + edges[:-1]) / 2
    profile = depth * section("v", y / (width / 2))
    weight = np.full_like(y, 1 / np.hypot(1, 2 * depth / width))
    v = np.linspace(-8e-3, 8e-3, 1601)
    kernel = np.exp(-0.5 * ((v[:, None] - y[None, :]) / sigma) ** 2) * (edges[1] - edges[0])
    kernel /= sigma * np.sqrt(2 * np.pi)
    seen = kernel @ (weight * profile) / (1 - kernel @ (1 - weight))
    expected = np.trapezoid(seen, v) / (0.5 * width * depth)
    assert expected < 0.9
    assert seen_fraction("v", width, depth, 0.0, sigma) == pytest.approx(expected, abs=0.005)
    assert seen_fraction("rect", width, depth, 0.0, sigma) == pytest.approx(1.0, abs=1e-4)
    assert seen_fraction("v", width, depth, 0.0, 0.0) == pytest.approx(1.0, abs=1e-3)


def test_floor_share_is_what_the_floor_beams_read_of_the_depth():
    """Unblurred and evenly sampled, a rectangle's floor beams read its whole depth; a V's
    are those at least 0.45 D deep (half the 0.9 quantile), uniform in depth up to D:
    their median 0.725 D; a rounded section's, the median of sqrt(1 - x^2) over the x
    where it is at least half its own 0.9 quantile (taken numerically)."""
    from crackwatch.daemon.measure.section import ScanBlur, floor_share

    assert floor_share("rect", 0.9) == pytest.approx(1.0)
    assert floor_share("v", 0.9) == pytest.approx(0.725, abs=1e-3)
    x = np.linspace(0, 1, 1_000_001)
    f = np.sqrt(1 - x**2)
    assert floor_share("rounded", 0.9) == pytest.approx(
        float(np.median(f[f >= 0.5 * np.quantile(f, 0.9)])), abs=2e-3
    )
    # The blur pinned on narrow sections is the footprint's where rectangles showed it.
    assert ScanBlur(1.1, 1.2, 0.9).pin_ratio == 0.9
    assert ScanBlur(1.1, 1.2).pin_ratio == 1.1
