"""Skeleton centrelines, branch splitting, fragment merging and mixed pixels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from crackwatch.daemon.measure.analysis import detect_panel
from crackwatch.daemon.measure.centerline import (
    distance_to,
    split_at_turns,
    trace_paths,
    trimmed_at_junctions,
)
from crackwatch.daemon.measure.mixed import mixed_pixels
from crackwatch.daemon.measure.segment import merge_fragments
from crackwatch.daemon.pipeline import analyze
from crackwatch.drivers.scan import Scan
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove

SPACING = 0.001


def _strip(start, end, width, spacing=SPACING):
    """Grid points (spacing apart) within width / 2 of the segment start-end."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    lo = np.minimum(start, end) - width
    hi = np.maximum(start, end) + width
    g = np.stack(np.meshgrid(*(np.arange(a, b, spacing) for a, b in zip(lo, hi, strict=True))), -1)
    g = g.reshape(-1, 2)
    d = end - start
    t = np.clip((g - start) @ d / (d @ d), 0, 1)
    near = np.linalg.norm(g - (start + t[:, None] * d), axis=1) <= width / 2
    return g[near]


def _paths_of(uv, spacing=SPACING):
    return trace_paths(uv, np.full(len(uv), spacing**2), spacing)


def test_a_wide_straight_break_is_one_path_through_its_middle():
    uv = _strip((0.0, 0.0), (0.2, 0.05), 0.008)
    rng = np.random.default_rng(0)
    uv = uv + rng.normal(0, 0.0002, uv.shape)
    (path,) = _paths_of(uv)
    d = np.array([0.2, 0.05]) / np.hypot(0.2, 0.05)
    across = path @ np.array([-d[1], d[0]])
    assert np.abs(across).max() < 0.001, "the path runs down the middle, not along an edge"
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() == pytest.approx(0.206, abs=0.01)


def test_a_curved_break_is_followed():
    theta = np.linspace(0, 1.2, 400)
    radius = 0.15
    centre = np.column_stack([radius * np.cos(theta), radius * np.sin(theta)])
    uv = np.vstack([c + o * np.array([np.cos(t), np.sin(t)])
                    for c, t in zip(centre, theta, strict=True)
                    for o in np.arange(-0.003, 0.0031, SPACING)])  # fmt: skip
    (path,) = _paths_of(uv)
    r = np.linalg.norm(path, axis=1)
    assert np.abs(r - radius).max() < 0.0015
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() == pytest.approx(
        radius * 1.2, rel=0.04
    )


def test_a_branch_is_split_off_and_joined_to_its_parent():
    main = _strip((0.0, 0.0), (0.2, 0.0), 0.006)
    branch = _strip((0.1, 0.0), (0.16, 0.05), 0.004)
    paths = _paths_of(np.unique(np.vstack([main, branch]).round(6), axis=0))
    assert len(paths) == 2
    main_path, branch_path = paths
    assert np.abs(main_path[:, 1]).max() < 0.002
    # The branch starts in its parent's mouth and follows its own line there on.
    assert distance_to(main_path, branch_path[:1], SPACING)[0] < 0.001
    d = np.array([0.06, 0.05]) / np.hypot(0.06, 0.05)
    rel = branch_path[1:] - np.array([0.1, 0.0])
    assert np.abs(rel @ np.array([-d[1], d[0]])).max() < 0.001


def test_a_branch_is_trimmed_to_where_it_leaves_its_parents_mouth():
    """A branch's path starts on its parent's centreline; the stretch inside the
    parent's reach is the parent's. The ends of two paths cut at a corner stay, and a
    spur inside its parent goes."""
    parent = np.column_stack([np.linspace(0.0, 0.2, 201), np.zeros(201)])
    angle = np.deg2rad(20.0)
    t = np.linspace(0.0, 0.05, 51)[:, None]
    branch = np.array([0.1, 0.0]) + t * np.array([np.cos(angle), np.sin(angle)])
    spur = np.column_stack([np.linspace(0.05, 0.052, 3), np.full(3, 0.001)])
    corner = np.column_stack([np.full(101, 0.2), np.linspace(0.0, 0.1, 101)])
    reach = 0.0045
    got_parent, got_branch, got_spur, got_corner = trimmed_at_junctions(
        [parent, branch, spur, corner], [reach, 0.0025, 0.0025, 0.0025], SPACING / 4
    )
    np.testing.assert_array_equal(got_parent, parent)
    np.testing.assert_array_equal(got_corner, corner)
    assert got_spur is None
    np.testing.assert_array_equal(got_branch, branch[-len(got_branch) :])
    # Its first sample is the first beyond the parent's reach.
    assert got_branch[0, 1] > reach
    assert branch[-len(got_branch) - 1, 1] <= reach


def test_a_path_is_cut_where_it_turns_into_another_break():
    leg_a = np.column_stack([np.linspace(0, 0.1, 101), np.zeros(101)])
    leg_b = np.column_stack([np.full(100, 0.1), np.linspace(0.001, 0.1, 100)])
    pieces = split_at_turns(np.vstack([leg_a, leg_b]), 5)
    assert len(pieces) == 2
    gentle = np.column_stack([np.linspace(0, 0.2, 201), 0.1 * np.sin(np.linspace(0, 3, 201))])
    assert len(split_at_turns(gentle, 5)) == 1


def test_specks_merge_only_near_the_line_of_a_fragment():
    spacing = 0.007
    run = np.column_stack([np.arange(0, 0.05, spacing), np.zeros(8)])
    in_line = np.array([[0.08, 0.002]])
    aside = np.array([[0.07, 0.03]])
    uv = np.vstack([run, in_line, aside])
    regions = [np.arange(8), np.array([8]), np.array([9])]
    merged = merge_fragments(regions, uv, spacing)
    assert sorted(sorted(m.tolist()) for m in merged) == [list(range(9)), [9]]


def test_mixed_pixels_are_the_beams_between_two_surfaces():
    rng = np.random.default_rng(1)
    depth = np.where(np.arange(40) < 20, 0.0, 0.005)[None, :].repeat(30, 0)
    depth[:, 20] = 0.0025  # the column of beams straddling the step
    depth = depth + rng.normal(0, 0.0001, depth.shape)
    xyz = np.zeros((30, 40, 3))
    scan = Scan(xyz=xyz, intensity=np.ones((30, 40)), valid=np.ones((30, 40), dtype=bool))
    flagged = mixed_pixels(scan, depth.ravel(), 0.0005).reshape(30, 40)
    assert flagged[:, 20].all()
    assert not flagged[:, :19].any() and not flagged[:, 22:].any()


def test_mixed_pixels_of_the_simulated_beam_are_found(scene):
    scan, truth = simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=3, beam=BEAMS["hds7000"])
    panel = detect_panel(scan)
    true_mixed = truth.mixed[scan.valid]
    hit = (panel.mixed & true_mixed).sum()
    assert hit / panel.mixed.sum() > 0.6, "most flagged beams are blends"
    assert hit / true_mixed.sum() > 0.6, "most blends are flagged"


@pytest.mark.slow
def test_mixed_pixels_at_the_edges_do_not_bias_the_width(scene):
    """The footprint model blends face and floor at both edges of every break."""
    scan, truth = simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=8, beam=BEAMS["hds7000"])
    assert truth.mixed.sum() > 100
    result = analyze(scan)
    spacing = result.measurement.panel.mouths.spacing_m
    for g in truth.grooves:
        mid = (g.start_m + g.end_m) / 2
        b = min(
            result.measurement.breaks, key=lambda b: np.linalg.norm(b.centerline_m.mean(0) - mid)
        )
        assert abs(b.width_median_m - g.width_m) < max(0.1 * spacing, 3 * b.width_sigma_m)


@pytest.mark.slow
def test_a_branched_break_is_measured_as_two_breaks(scene):
    # Both oblique to the scan's rows and columns, so the beams sample every
    # phase across them.
    main = Groove(start_m=(-0.12, -0.04), end_m=(0.12, 0.0), width_m=0.007, depth_m=0.005)
    branch = Groove(
        start_m=(0.0, -0.02), end_m=(0.08, 0.07), width_m=0.005, depth_m=0.004, parent=0
    )
    s = dataclasses.replace(scene, grooves=(main, branch))
    scan, truth = simulate_scan(s, s.epoch, step_rad=2e-3, seed=9)
    breaks = analyze(scan).measurement.breaks
    assert len(breaks) == 2
    for g in truth.grooves:
        mid = (g.start_m + g.end_m) / 2
        b = min(breaks, key=lambda b: np.linalg.norm(b.centerline_m.mean(0) - mid))
        assert abs(b.width_median_m - g.width_m) < max(0.0005, 3 * b.width_sigma_m)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free) labels the narrow V fork 'rect': a label of the fitted "
    "fill on the depth-only fallback, which no longer reads the beams' brightness",
)
@pytest.mark.parametrize(("angle_deg", "seed"), [(25.0, 1), (20.0, 2)])
def test_a_narrow_fork_is_measured_as_its_own_v(scene, angle_deg, seed):
    """A V branch leaving a 7 mm rectangle at 20-25 degrees, 4 -> 1.6 mm wide and deep,
    at 1 mrad through the HDS 7000's 3.8 mm footprint. It reads a third of its depth
    or less, so it passes the detection threshold only in places, and for its first
    centimetre it lies in its parent's blur. It is found as a break of its own (not
    fragments, not its parent), a V, its width within 0.5 mm of the truth's median over
    the stretch it covers (its tip, 2 mm and less, reads too shallow to detect), its
    depth within the 1 mm target of the branch's (before: a rectangle 1.9-2.7 mm too
    deep, its parent's beams counted in)."""
    panel = dataclasses.replace(scene.panel, width_m=0.24, height_m=0.14)
    parent = Groove(start_m=(-0.10, -0.03), end_m=(0.10, 0.0), width_m=0.007, depth_m=0.006)
    heading = np.arctan2(0.03, 0.2) + np.deg2rad(angle_deg)
    start = np.array([0.0, -0.015])
    along = np.array([np.cos(heading), np.sin(heading)])
    branch = Groove(
        start_m=tuple(start),
        end_m=tuple(start + 0.045 * along),
        via_m=(tuple(start + 0.025 * along),),
        width_m=0.004,
        depth_m=0.004,
        shape="v",
        width_profile=(1.0, 0.75, 0.4),
        depth_profile=(1.0, 0.75, 0.4),
        parent=0,
    )
    s = dataclasses.replace(scene, panel=panel, grooves=(parent, branch))
    scan, truth = simulate_scan(s, s.epoch, step_rad=1e-3, seed=seed, beam=BEAMS["hds7000"])
    breaks = analyze(scan).measurement.breaks
    assert len(breaks) == 2
    fork = cKDTree(truth.grooves[1].centerline_m)
    got = min(breaks, key=lambda b: np.mean(fork.query(b.centerline_m)[0]))
    assert np.mean(fork.query(got.centerline_m)[0]) < 1e-3
    assert got.shape == "v"
    true = truth.grooves[1]
    covered = cKDTree(got.centerline_m).query(true.centerline_m)[0] < 2e-3
    assert covered.mean() > 0.4
    assert got.width_median_m == pytest.approx(np.median(true.width_profile_m[covered]), abs=5e-4)
    assert got.depth_m == pytest.approx(np.median(true.depth_profile_m), abs=1e-3)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free): the V reads 3.21 mm for 3.61 mm (the depth-only "
    "fallback takes it as a rectangle), the rectangle is labelled 'rounded'",
)
@pytest.mark.parametrize("shape", ["v", "rect"])
def test_a_lone_break_near_the_resolution_limit_reads_its_shape(scene, shape):
    """One break, 6 -> 2.7 mm wide and 4.5 -> 2 mm deep, at 1 mrad with the HDS 7000:
    its median count width is just under three footprint sigmas, and no other break
    measures the scan's blur. The instrument's nominal footprint stands in for it, so
    the walls' dimming still tells a V from a rectangle (before: the V read as a
    rectangle, 1.7 mm narrow and 1.1 mm shallow); each within 0.3 mm."""
    panel = dataclasses.replace(scene.panel, width_m=0.26, height_m=0.12)
    g = Groove(
        start_m=(-0.11, -0.02),
        end_m=(0.11, 0.03),
        via_m=((0.0, 0.01),),
        width_m=0.006,
        depth_m=0.0045,
        shape=shape,
        width_profile=(1.0, 0.8, 0.45),
        depth_profile=(1.0, 0.8, 0.45),
    )
    s = dataclasses.replace(scene, panel=panel, grooves=(g,))
    scan, truth = simulate_scan(s, s.epoch, step_rad=1e-3, seed=1, beam=BEAMS["hds7000"])
    (got,) = analyze(scan).measurement.breaks
    assert got.shape == shape
    assert got.width_median_m == pytest.approx(
        np.median(truth.grooves[0].width_profile_m), abs=3e-4
    )
    assert got.depth_m == pytest.approx(np.median(truth.grooves[0].depth_profile_m), abs=3e-4)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="method 3 (shape-free) labels this 8 mm V 'rounded' (a label of the fitted "
    "fill: a sharp edge over V walls fits it alike); docs/limitations.md",
)
def test_a_v_section_is_measured_as_a_v(scene):
    """Blurred by the footprint, a smaller rounded section mimics a V only with the
    widest blur allowed; the V, fitting without, is chosen and its width is right."""
    g = Groove(start_m=(-0.12, -0.03), end_m=(0.1, 0.06), width_m=0.008, depth_m=0.006, shape="v")
    s = dataclasses.replace(scene, grooves=(g,))
    scan, _ = simulate_scan(s, s.epoch, step_rad=1.5e-3, seed=12, beam=BEAMS["hds7000"])
    (b,) = analyze(scan).measurement.breaks
    assert b.shape == "v"
    assert b.width_median_m == pytest.approx(0.008, abs=0.0006)
    assert b.depth_m == pytest.approx(0.006, abs=0.0006)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(min_value=3, max_value=60),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.sampled_from([0.0, 1e-4, 0.01]),
)
def test_any_cloud_gives_finite_paths_near_its_points(n, seed, spread):
    """Collinear, coincident or scattered beams: paths are finite, stay within the
    beams' extent and end at beams."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 0.1, n)
    uv = np.column_stack([t, 0.3 * t]) + rng.normal(0, spread, (n, 2))
    uv[: n // 4] = uv[0]  # some coincident mouths
    paths = trace_paths(uv, np.full(n, 1e-6), 0.002)
    assert paths
    for p in paths:
        assert np.isfinite(p).all()
        # Between beams the path bridges gaps; it never leaves their extent (by more
        # than a spacing, or the scatter its smoothing averages over).
        margin = 0.002 + 2 * spread
        assert (p >= uv.min(axis=0) - margin).all() and (p <= uv.max(axis=0) + margin).all()
        assert cKDTree(uv).query(p[[0, -1]])[0].max() < 0.004 + 3 * spread
