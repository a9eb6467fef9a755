"""Breaks that meet: a branch and its parent, an X crossing, kept apart at the junction.

Simulated scans (HDS 7000 beam) of small panels at the card's 7 mrad step (a point
every 7 mm, the breaks one or two beams wide) and at 1 mrad; fast geometry checks
of the skeleton on synthetic strips.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crackwatch.daemon.measure.centerline import distance_to, trace_paths
from crackwatch.daemon.measure.junction import bridged_widths
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Groove, Scene
from scoring import BUFFER_M, densify

SPACING = 0.001
PARENT_HEADING = math.atan2(0.03, 0.22)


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


def _parent() -> Groove:
    """A rounded (half-ellipse) break 7 mm wide across a small panel, 8 degrees up."""
    return Groove(
        start_m=(-0.11, -0.015), end_m=(0.11, 0.015), width_m=0.007, depth_m=0.005, shape="rounded"
    )


def _on_parent(a: float) -> np.ndarray:
    return np.array([a, -0.015 + (a + 0.11) * 0.03 / 0.22])


def _panel_scene(scene: Scene, grooves: tuple[Groove, ...]) -> Scene:
    panel = dataclasses.replace(scene.panel, width_m=0.24, height_m=0.18)
    return dataclasses.replace(scene, panel=panel, grooves=grooves)


def _covered(line, *others) -> float:
    """Share of a centreline within the scorer's buffer of any of the `others`."""
    ref = densify(line)[0]
    near = cKDTree(np.vstack([densify(o)[0] for o in others]))
    return float(np.mean(near.query(ref)[0] <= BUFFER_M))


def _best(truth_line, breaks):
    return max(breaks, key=lambda b: _covered(truth_line, b.centerline_m))


# Method 3 (the shape-free width) reads these 5 mm rectangular branches at 1 mrad 5.28
# mm (35 degrees) and 5.73 mm (60 degrees), past the 0.25 mm this test holds them to.
BRANCH_MISS = pytest.mark.xfail(
    strict=True, reason="method 3: the 5 mm branch reads 5.28 mm (35 deg), 5.73 mm (60 deg)"
)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("angle_deg", "step_mrad"),
    [
        (20.0, 7.0),
        (20.0, 1.0),
        (35.0, 7.0),
        pytest.param(35.0, 1.0, marks=BRANCH_MISS),
        (60.0, 7.0),
        pytest.param(60.0, 1.0, marks=BRANCH_MISS),
    ],
)
def test_a_branch_and_its_parent_are_two_breaks_apart_at_the_junction(scene, angle_deg, step_mrad):
    """A 5 mm rectangular branch leaving a 7 mm rounded parent: two breaks, the parent's
    centreline on the parent all along (not running off along the branch), the branch's
    from its junction to its tip (>= 95 % of it at 1 mrad, where its width is within
    0.25 mm; at 7 mrad see below), its node within 1.5 spacings / sin(angle) of the
    true junction."""
    heading = PARENT_HEADING + math.radians(angle_deg)
    start = _on_parent(-0.04)
    end = start + 0.085 * np.array([math.cos(heading), math.sin(heading)])
    branch = Groove(start_m=tuple(start), end_m=tuple(end), width_m=0.005, depth_m=0.004, parent=0)
    s = _panel_scene(scene, (_parent(), branch))
    scan, truth = simulate_scan(
        s, s.epoch, step_rad=step_mrad * 1e-3, seed=3, beam=BEAMS["hds7000"]
    )
    result = analyze(scan)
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
        assert got.width_median_m == pytest.approx(true_branch.width_m, abs=2.5e-4)
    else:
        # At 7 mrad the branch's root is a handful of beams that its parent's
        # blur and grid mix with the parent's: its node is placed from the line
        # of its first beams, which may stop short of the junction or overshoot
        # along its parent (seeds 0-5: its own coverage 0.77-1.00).
        assert _covered(got.centerline_m, true_parent.centerline_m, true_branch.centerline_m) >= 0.8
        assert _covered(true_branch.centerline_m, got.centerline_m) >= 0.75
        assert got.width_median_m == pytest.approx(true_branch.width_m, abs=spacing)


@pytest.mark.slow
@pytest.mark.parametrize(
    "step_mrad",
    [
        7.0,
        pytest.param(
            1.0,
            marks=pytest.mark.xfail(
                strict=True, reason="method 3: the 5 mm crossing break reads 6.25 mm at 1 mrad"
            ),
        ),
    ],
)
def test_an_x_crossing_is_two_breaks_each_running_through(scene, step_mrad):
    """A 5 mm rectangle crossing a 7 mm rounded break at 60 degrees is two breaks, not
    four arms: each true break is covered by one extracted break over >= 95 % of it,
    and each extracted break lies on one true break."""
    heading = PARENT_HEADING + math.radians(60.0)
    along = 0.075 * np.array([math.cos(heading), math.sin(heading)])
    centre = _on_parent(0.0)
    crossing = Groove(
        start_m=tuple(centre - along),
        end_m=tuple(centre + along),
        width_m=0.005,
        depth_m=0.004,
        crosses=0,
    )
    s = _panel_scene(scene, (_parent(), crossing))
    scan, truth = simulate_scan(
        s, s.epoch, step_rad=step_mrad * 1e-3, seed=4, beam=BEAMS["hds7000"]
    )
    result = analyze(scan)
    breaks = result.measurement.breaks
    assert len(breaks) == 2
    got = [_best(g.centerline_m, breaks) for g in truth.grooves]
    assert got[0] is not got[1]
    for g, b in zip(truth.grooves, got, strict=True):
        assert _covered(g.centerline_m, b.centerline_m) >= 0.95
        assert _covered(b.centerline_m, g.centerline_m) >= 0.95
    spacing = result.measurement.panel.mouths.spacing_m
    tolerance = 2.5e-4 if step_mrad <= 1.0 else spacing
    assert got[1].width_median_m == pytest.approx(truth.grooves[1].width_m, abs=tolerance)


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
