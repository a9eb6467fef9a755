"""Breaks that meet: a branch and its parent, an X crossing, kept apart at the junction.

Simulated scans (HDS 7000 beam) of small panels at the card's 7 mrad step (a point
every 7 mm, the breaks one or two beams wide) and at 1 mrad; fast geometry checks
of the skeleton on synthetic strips.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
from bench_junctions import branch_groove, crossing_groove, panel_scene, parent_groove
from scipy.spatial import cKDTree

from crackwatch.daemon.measure.centerline import distance_to, trace_paths
from crackwatch.daemon.measure.junction import (
    Reaches,
    bridged_widths,
    joined_end_to_end,
    outside,
    shared_stretches,
    within,
    without_duplicates,
)
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import builtin_scene
from scoring import BUFFER_M, densify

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
    return g[np.linalg.norm(g - (start + t[:, None] * d), axis=1) <= width / 2]


def _covered(line, *others) -> float:
    """Share of a centreline within the scorer's buffer of any of the `others`."""
    ref = densify(line)[0]
    near = cKDTree(np.vstack([densify(o)[0] for o in others]))
    return float(np.mean(near.query(ref)[0] <= BUFFER_M))


def _best(truth_line, breaks):
    return max(breaks, key=lambda b: _covered(truth_line, b.centerline_m))


@functools.cache
def _branch_scan(angle_deg: float, step_mrad: float):
    """The scan of a 5 mm rectangular branch leaving a 7 mm rounded parent at
    `angle_deg`, analysed: (result, truth)."""
    s = panel_scene((parent_groove(), branch_groove(angle_deg)))
    scan, truth = simulate_scan(
        s, s.epoch, step_rad=step_mrad * 1e-3, seed=3, beam=BEAMS["hds7000"]
    )
    return analyze(scan), truth


@functools.cache
def _crossing_scan(step_mrad: float):
    """The scan of a 5 mm rectangle crossing a 7 mm rounded break at 60 degrees,
    analysed: (result, truth)."""
    s = panel_scene((parent_groove(), crossing_groove()))
    scan, truth = simulate_scan(
        s, s.epoch, step_rad=step_mrad * 1e-3, seed=4, beam=BEAMS["hds7000"]
    )
    return analyze(scan), truth


@pytest.mark.slow
@pytest.mark.parametrize(
    ("angle_deg", "step_mrad"),
    [
        pytest.param(
            20.0,
            7.0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="with the line filter's hits the parent's centreline covers 0.943 of "
                "it at 7 mrad (at least 0.95 without them); the cause is not found yet",
            ),
        ),
        (20.0, 1.0),
        (35.0, 7.0),
        (35.0, 1.0),
        (60.0, 7.0),
        (60.0, 1.0),
    ],
)
def test_a_branch_and_its_parent_are_two_breaks_apart_at_the_junction(angle_deg, step_mrad):
    """A 5 mm rectangular branch leaving a 7 mm rounded parent: two breaks, the parent's
    centreline on the parent all along (not running off along the branch), the branch's
    from its junction to its tip (>= 95 % of it at 1 mrad; at 7 mrad see below), its
    node within 1.5 spacings / sin(angle) of the true junction."""
    result, truth = _branch_scan(angle_deg, step_mrad)
    breaks = result.measurement.breaks
    assert len(breaks) == 2
    true_parent, true_branch = truth.grooves
    parent = _best(true_parent.centerline_m, breaks)
    got = _best(true_branch.centerline_m, breaks)
    assert parent is not got
    assert _covered(true_parent.centerline_m, parent.centerline_m) >= 0.95
    # The parent does not run off along the branch: its line lies on the parent's.
    assert _covered(parent.centerline_m, true_parent.centerline_m) >= 0.95
    spacing = result.measurement.panel.mouths.spacing_m
    # The branch runs from its junction node: where its line, known across to a
    # spacing and a half, meets the parent (not where its beams leave the parent).
    node = cKDTree(densify(got.centerline_m)[0]).query(true_branch.centerline_m[0])[0]
    assert node <= 1.5 * spacing / math.sin(math.radians(angle_deg))
    if step_mrad <= 1.0:
        assert _covered(got.centerline_m, true_branch.centerline_m) >= 0.95
        assert _covered(true_branch.centerline_m, got.centerline_m) >= 0.95
    else:
        # At 7 mrad the branch's root is a handful of beams that its parent's
        # blur and grid mix with the parent's: its node is placed from the line
        # of its first beams, which may stop short of the junction or overshoot
        # along its parent (seeds 0-5: its own coverage 0.77-1.00).
        assert _covered(got.centerline_m, true_parent.centerline_m, true_branch.centerline_m) >= 0.8
        assert _covered(true_branch.centerline_m, got.centerline_m) >= 0.75
        assert got.width_median_m == pytest.approx(true_branch.width_m, abs=spacing)


# The shape-free width (method 3) reads these 5 mm rectangles wide with no junction
# at all: each branch alone on the panel (same grid and seed, no parent) 5.42 / 5.14 /
# 5.70 mm at 20 / 35 / 60 degrees, the crossing break alone 5.96 mm; alone but with
# the stretch its junction shares left out, 5.35 / 5.12 / 5.74 and 6.43 mm. With its
# parent: 5.46 / 5.57 / 5.69 and 6.51 mm.
METHOD3_RECT = pytest.mark.xfail(
    strict=True, reason="method 3 reads a 5 mm rectangle alone 5.14-5.96 mm at 1 mrad"
)


@pytest.mark.slow
@METHOD3_RECT
@pytest.mark.parametrize("angle_deg", [20.0, 35.0, 60.0])
def test_a_branchs_width_at_1_mrad_is_within_a_quarter_millimetre(angle_deg):
    result, truth = _branch_scan(angle_deg, 1.0)
    got = _best(truth.grooves[1].centerline_m, result.measurement.breaks)
    assert got.width_median_m == pytest.approx(truth.grooves[1].width_m, abs=2.5e-4)


@pytest.mark.slow
@pytest.mark.parametrize("step_mrad", [7.0, 1.0])
def test_an_x_crossing_is_two_breaks_each_running_through(step_mrad):
    """A 5 mm rectangle crossing a 7 mm rounded break at 60 degrees is two breaks, not
    four arms: each true break is covered by one extracted break over >= 95 % of it,
    and each extracted break lies on one true break."""
    result, truth = _crossing_scan(step_mrad)
    breaks = result.measurement.breaks
    assert len(breaks) == 2
    got = [_best(g.centerline_m, breaks) for g in truth.grooves]
    assert got[0] is not got[1]
    for g, b in zip(truth.grooves, got, strict=True):
        assert _covered(g.centerline_m, b.centerline_m) >= 0.95
        assert _covered(b.centerline_m, g.centerline_m) >= 0.95
    if step_mrad > 1.0:
        spacing = result.measurement.panel.mouths.spacing_m
        assert got[1].width_median_m == pytest.approx(truth.grooves[1].width_m, abs=spacing)


@pytest.mark.slow
@METHOD3_RECT
def test_an_x_crossings_width_at_1_mrad_is_within_a_quarter_millimetre():
    result, truth = _crossing_scan(1.0)
    got = _best(truth.grooves[1].centerline_m, result.measurement.breaks)
    assert got.width_median_m == pytest.approx(truth.grooves[1].width_m, abs=2.5e-4)


def test_a_shallow_branchs_path_starts_at_its_junction_node():
    """A 3 mm strip leaving a 6 mm one at 20 degrees, sampled every 2 mm (its beams leave
    the parent's reach some 15 mm from the node): its path is found and starts where
    the two centrelines meet, not where its beams leave the parent."""
    spacing = 0.002
    parent = _strip((0.0, 0.0), (0.2, 0.0), 0.006, spacing)
    node = np.array([0.06, 0.0])
    tip = node + 0.1 * np.array([math.cos(math.radians(20)), math.sin(math.radians(20))])
    branch = _strip(node, tip, 0.003, spacing)
    uv = np.unique(np.vstack([parent, branch]).round(6), axis=0)
    paths = trace_paths(uv, np.full(len(uv), spacing**2), spacing)
    assert len(paths) == 2
    main, fork = paths
    assert np.all(np.abs(main[:, 1]) < spacing)
    start = fork[np.argmin(np.linalg.norm(fork - node, axis=1))]
    assert np.linalg.norm(start - node) < 3 * spacing
    assert distance_to(np.array([node, tip]), fork, spacing / 4).max() < 2 * spacing


@pytest.mark.parametrize("angle_deg", [35.0, 60.0, 90.0])
def test_an_x_of_strips_is_two_paths_each_straight_through(angle_deg):
    spacing = 0.001
    a = math.radians(angle_deg)
    first = _strip((-0.1, 0.0), (0.1, 0.0), 0.005, spacing)
    half = 0.07 * np.array([math.cos(a), math.sin(a)])
    second = _strip(-half, half, 0.004, spacing)
    uv = np.unique(np.vstack([first, second]).round(6), axis=0)
    paths = trace_paths(uv, np.full(len(uv), spacing**2), spacing)
    assert len(paths) == 2
    lines = (np.array([[-0.1, 0.0], [0.1, 0.0]]), np.array([-half, half]))
    for path, line in zip(paths, lines, strict=True):
        # Each path runs along its own strip (off its line by less than two
        # spacings, its capped ends aside) and over all of it.
        along = (line[1] - line[0]) / np.linalg.norm(line[1] - line[0])
        across = (path - line[0]) @ np.array([-along[1], along[0]])
        assert np.abs(across).max() < 2 * spacing
        assert distance_to(path, line, spacing / 4).max() < 3 * spacing


def test_stations_in_another_mouth_take_the_breaks_own_widths():
    line = np.column_stack([np.arange(14.0), np.zeros(14)])
    # A break tapering by 0.5 a station; stations 1, 2 and 6 lie in another mouth
    # (reading its beams), 0 and 13 are new stations towards its nodes.
    true = 10.0 - 0.5 * np.arange(14)
    widths = true.copy()
    widths[[1, 2, 6]] = [15.0, 14.0, 3.0]
    widths[[0, 13]] = np.nan
    inside = np.zeros(14, dtype=bool)
    inside[[1, 2, 6]] = True
    got = bridged_widths(line, widths, inside)
    # Interior: interpolated between its neighbours; past the ends: its own
    # stations' line, so the taper runs on towards the nodes, within the middle
    # half of the widths its own stations measured.
    lo, hi = np.quantile(true[[3, 4, 5, 7, 8, 9, 10, 11, 12]], [0.25, 0.75])
    np.testing.assert_allclose(got[3:13], true[3:13])
    np.testing.assert_allclose(got[[0, 1, 2, 13]], np.clip(true[[0, 1, 2, 13]], lo, hi))
    # A break wholly inside another keeps what it measured.
    np.testing.assert_allclose(bridged_widths(line[:3], widths[1:4], np.ones(3, bool)), widths[1:4])
    # One own station: its width all along.
    one = np.array([np.nan, 4.0, np.nan])
    np.testing.assert_allclose(bridged_widths(line[:3], one, np.zeros(3, bool)), [4.0, 4.0, 4.0])


def _segment_distance(p, a, b):
    """Distance of point p to segment a-b (the oracle's plain geometry)."""
    d = b - a
    t = min(1.0, max(0.0, float((p - a) @ d / (d @ d))))
    return float(np.linalg.norm(p - (a + t * d)))


def _shared_oracle(lines, beams, reaches, window_m):
    """shared_stretches beam by beam: each beam's foot on its own polyline by brute
    force over its segments, its distance to every other one, the runs merged in a loop."""
    out = []
    for k, line in enumerate(lines):
        hits = []
        for p in beams[k]:
            best = None
            arc0 = 0.0
            for a, b in itertools.pairwise(line):
                seg = b - a
                length = float(np.linalg.norm(seg))
                t = (p - a) @ seg / length
                foot = a + min(max(t, 0.0), length) * seg / length
                d = float(np.linalg.norm(p - foot))
                across = abs(float(seg[0] * (p - a)[1] - seg[1] * (p - a)[0]) / length)
                if best is None or d < best[0]:
                    best = (d, arc0 + t, across)
                arc0 += length
            _, along, across = best
            if across > reaches.band_m(k):
                continue
            for j, other in enumerate(lines):
                if j == k:
                    continue
                near = min(_segment_distance(p, a, b) for a, b in itertools.pairwise(other))
                if near <= reaches.mouth_m(j):
                    hits.append(along)
                    break
        runs: list[list[float]] = []
        for s in sorted(hits):
            if runs and s - runs[-1][1] <= window_m:
                runs[-1][1] = s
            else:
                runs.append([s, s])
        out.append(np.array(runs).reshape(-1, 2))
    return out


@pytest.mark.parametrize("angle_deg", [20.0, 35.0, 60.0, 90.0])
def test_shared_stretches_match_a_slow_oracle_and_the_geometry(angle_deg):
    """A 4 mm branch leaving a 6 mm parent at an angle, a 5 mm crossing break further
    on: the stretches of each path where its band meets another's mouth, against the
    oracle and, for the branch, against where its band leaves its parent's mouth:
    (mouth + band cos(angle)) / sin(angle) from the node."""
    spacing = 0.001
    a = math.radians(angle_deg)
    parent = np.array([[0.0, 0.0], [0.1, 0.0], [0.25, 0.0]])
    node = np.array([0.06, 0.0])
    branch = np.array([node, node + 0.08 * np.array([math.cos(a), math.sin(a)])])
    centre = np.array([0.18, 0.0])
    up = np.array([0.0, 0.05])
    cross = np.array([centre - up, centre + up])
    lines = [parent, branch, cross]
    reaches = Reaches([0.003, 0.002, 0.0025], 0.0009, spacing)
    beams = [
        _strip(parent[0], parent[-1], 0.02, spacing),
        _strip(branch[0], branch[1], 0.02, spacing),
        _strip(cross[0], cross[1], 0.02, spacing),
    ]
    window = 4 * spacing
    got = shared_stretches(lines, beams, reaches, window)
    want = _shared_oracle(lines, beams, reaches, window)
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, atol=spacing / 4)
    # The parent shares two stretches (the branch's root, the crossing), the branch
    # one from its node, the crossing one about its middle.
    assert [len(g) for g in got] == [2, 1, 1]
    end = (reaches.mouth_m(0) + reaches.band_m(1) * math.cos(a)) / math.sin(a)
    assert got[1][0, 0] <= spacing
    # The grid's beams sample the band's edge a spacing apart across: along it, a
    # spacing over sin(angle).
    assert got[1][0, 1] == pytest.approx(end, abs=spacing / math.sin(a))
    # Square across the parent, the crossing's band is in its mouth over the mouth.
    half = reaches.mouth_m(0)
    np.testing.assert_allclose(got[2][0], [0.05 - half, 0.05 + half], atol=spacing)


def test_within_and_outside_tell_places_in_stretches():
    stretches = np.array([[0.0, 1.0], [3.0, 4.0]])
    s = np.array([-0.5, 0.0, 0.5, 2.0, 3.5, 4.0, 5.0])
    np.testing.assert_array_equal(within(s, stretches), [0, 1, 1, 0, 1, 1, 0])
    np.testing.assert_array_equal(within(s, np.zeros((0, 2))), np.zeros(7, bool))
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    points = np.column_stack([s, np.full(len(s), 0.3)])
    np.testing.assert_array_equal(outside(line, stretches, points, 0.01), ~within(s, stretches))


def _line(start, end, step=0.002):
    start, end = np.asarray(start, float), np.asarray(end, float)
    n = max(2, int(np.ceil(np.linalg.norm(end - start) / step)) + 1)
    return start + np.linspace(0.0, 1.0, n)[:, None] * (end - start)


def test_paths_that_run_on_straight_end_to_end_are_joined_once():
    """The two arms of an X traced as separate paths (their beams in separate regions)
    become one path through the node; pieces of one break in line become one in order;
    a path meeting another's end at 70 degrees, and the crossed break, stay as they are."""
    spacing = 0.002
    reaches = [0.005] * 6
    crossed = _line((-0.1, 0.0), (0.1, 0.0))
    a = math.radians(60.0)
    up = _line((0.001, 0.0), (0.001 + 0.08 * math.cos(a), 0.08 * math.sin(a)))
    down = _line((-0.001, -0.001), (-0.08 * math.cos(a), -0.08 * math.sin(a)))
    first = _line((0.0, 0.1), (0.1, 0.1))
    second = _line((0.19, 0.1), (0.104, 0.1))  # the next piece, traced the other way
    kink = _line(
        (0.0, 0.1), (-0.08 * math.cos(math.radians(70)), 0.1 + 0.08 * math.sin(math.radians(70)))
    )
    paths, groups = joined_end_to_end([crossed, up, down, first, second, kink], reaches, spacing)
    assert sorted(map(sorted, groups)) == [[0], [1, 2], [3, 4], [5]]
    through = paths[next(i for i, g in enumerate(groups) if sorted(g) == [1, 2])]
    # One path from tip to tip through the node, its samples in order along it.
    ends = {tuple(np.round(through[0], 3)), tuple(np.round(through[-1], 3))}
    assert ends == {tuple(np.round(up[-1], 3)), tuple(np.round(down[-1], 3))}
    assert np.all(np.linalg.norm(np.diff(through, axis=0), axis=1) <= 0.003)
    line = paths[next(i for i, g in enumerate(groups) if sorted(g) == [3, 4])]
    assert np.all(np.diff(line[:, 0]) > 0) or np.all(np.diff(line[:, 0]) < 0)
    np.testing.assert_array_equal(paths[groups.index([0])], crossed)


@pytest.mark.slow
def test_the_arms_of_an_x_at_the_cards_step_are_one_break_through_it():
    """The `crossing` scene at 7 mrad (a 5 mm rectangle and a 6 mm V crossing a 7 mm
    rounded break), seeds 0-5: the rectangle's beams on either side of the crossing
    fall into separate paths, each ending at the node; they are one break running
    through it (>= 95 % of it covered by that one break; measured: all six). Joined
    within each region only, it was two breaks on all six (0.49-0.53 each)."""
    scene = builtin_scene("crossing")
    through = 0
    for seed in range(6):
        scan, truth = simulate_scan(
            scene, scene.epoch, step_rad=7e-3, seed=seed, beam=BEAMS["hds7000"]
        )
        breaks = analyze(scan).measurement.breaks
        rect = truth.grooves[1].centerline_m
        on = [b for b in breaks if _covered(b.centerline_m, rect) >= 0.5]
        through += len(on) == 1 and _covered(rect, on[0].centerline_m) >= 0.95
    assert through >= 5


def test_a_stretch_traced_twice_stays_with_the_path_that_runs_straight_along_it():
    """A geodesic that runs along one break and turns 60 degrees into another (traced
    again as a path of its own) loses that stretch; a path that traces the middle of
    a longer one again is dropped; a branch leaving at 20 degrees keeps its root."""
    spacing = 0.002
    reaches = [0.005] * 4
    a = math.radians(60.0)
    arm_end = np.array([-0.08 * math.cos(a), -0.08 * math.sin(a)])
    turned = np.vstack([_line((0.15, 0.0), (0.0, 0.0)), _line((0.0, 0.0), arm_end)[1:]])
    arm = _line(arm_end, (-0.004 * math.cos(a), -0.004 * math.sin(a)))
    spur = _line((0.06, 0.001), (0.12, 0.001))
    b = math.radians(20.0)
    branch = _line((0.1, 0.0), (0.1 + 0.08 * math.cos(b), 0.08 * math.sin(b)))
    paths, kept = without_duplicates([turned, arm, spur, branch], reaches, spacing)
    assert kept == [0, 1, 3]
    # The turned path now ends at the corner, the arm and the branch are whole.
    assert np.linalg.norm(paths[0][-1]) <= 2 * spacing
    assert np.all(paths[0][:, 1] == 0.0)
    np.testing.assert_array_equal(paths[1], arm)
    np.testing.assert_array_equal(paths[2], branch)
