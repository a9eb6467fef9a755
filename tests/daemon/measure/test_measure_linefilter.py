"""The line filter (measure/linefilter.py): faint breaks along a line of the grid.

The windows' medians against a slow loop; a line a beam's noise deep (below the per-beam
threshold) along a column, a row and a diagonal found, a grid of noise alone giving no
hit, a deep break crossed by the windows lighting up none beside it; and on simulated
scans at the card's 7 mrad step, the stretches that no beam passes the per-beam
threshold on (the 35 degree fork's, the column scene's) found with it and missed
without.
"""

from __future__ import annotations

import numpy as np
import pytest

from crackwatch.daemon.measure import linefilter
from crackwatch.daemon.measure.segment import detection_threshold_m
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.backend import BEAMS
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import builtin_scene
from scoring import score

ROWS, COLS = 60, 80
SIGMA = 0.3e-3


def slow_window_medians(grid: np.ndarray, step: tuple[int, int], beams: int) -> np.ndarray:
    out = np.full(grid.shape, np.nan)
    half = beams // 2
    for r in range(grid.shape[0]):
        for c in range(grid.shape[1]):
            values = []
            for t in range(-half, half + 1):
                rr, cc = r + t * step[0], c + t * step[1]
                if not (0 <= rr < grid.shape[0] and 0 <= cc < grid.shape[1]):
                    values = None
                    break
                values.append(grid[rr, cc])
            if values is not None and np.all(np.isfinite(values)):
                out[r, c] = np.median(values)
    return out


def _grid(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    depth = rng.normal(0.0, SIGMA, ROWS * COLS)
    index = np.arange(ROWS * COLS).reshape(ROWS, COLS)
    return depth, index, np.ones(ROWS * COLS, dtype=bool)


@pytest.mark.parametrize("step", linefilter.DIRECTIONS)
@pytest.mark.parametrize("beams", linefilter.WINDOW_BEAMS)
def test_window_medians_match_the_slow_loop(step: tuple[int, int], beams: int) -> None:
    depth, _, _ = _grid(1)
    grid = depth.reshape(ROWS, COLS).copy()
    grid[5, 7] = grid[30, 40] = np.nan  # missing beams void every window through them
    fast = linefilter.window_medians(grid, step, beams)
    slow = slow_window_medians(grid, step, beams)
    assert np.array_equal(np.isnan(fast), np.isnan(slow))
    assert np.allclose(fast[np.isfinite(fast)], slow[np.isfinite(slow)])


@pytest.mark.parametrize("seed", range(4))
def test_noise_alone_gives_no_hit(seed: int) -> None:
    depth, index, on = _grid(seed)
    assert not linefilter.line_hits(index, depth, on).any()


@pytest.mark.parametrize(
    "cells",
    [
        [(r, 40) for r in range(10, 50)],  # a column
        [(30, c) for c in range(15, 65)],  # a row
        [(10 + t, 20 + t) for t in range(40)],  # a diagonal
    ],
    ids=["column", "row", "diagonal"],
)
def test_a_faint_line_is_found_where_no_beam_passes_the_per_beam_threshold(cells) -> None:
    depth, index, on = _grid(5)
    line = np.array([index[r, c] for r, c in cells])
    # Two noise sigmas deep: a beam of it passes the per-beam threshold (about 3.9
    # sigmas for this grid) by chance only.
    depth[line] = 2.0 * SIGMA + np.random.default_rng(6).normal(0.0, SIGMA, len(line))
    depth[line] = np.minimum(depth[line], 0.9 * detection_threshold_m(SIGMA, len(depth)))
    hits = linefilter.line_hits(index, depth, on)
    assert hits[line].mean() >= 0.5
    assert hits.sum() - hits[line].sum() <= 2


def test_a_deep_break_lights_no_window_across_it() -> None:
    depth, index, on = _grid(7)
    line = index[10:50, 40]
    depth[line] = 20 * SIGMA
    hits = linefilter.line_hits(index, depth, on)
    assert hits[line].all()
    assert hits.sum() == len(line)


def test_beams_off_the_panel_enter_no_window() -> None:
    depth, index, on = _grid(8)
    line = index[10:50, 40]
    depth[line] = 2.0 * SIGMA
    on[line] = False
    assert not linefilter.line_hits(index, depth, on)[line].any()


def test_needed_only_where_the_grid_is_coarser_than_the_footprint() -> None:
    sigma = 0.95e-3  # the card's footprint at 1 m
    assert linefilter.needed(7.1e-3, sigma)
    assert not linefilter.needed(2.0e-3, sigma)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "least"),
    [("fork-mid", 0.895), ("column", 0.94)],
)
def test_seven_mrad_stretches_below_the_per_beam_threshold_are_found(
    name: str, least: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Completeness at 7 mrad with the filter (the fork: 0.902, along the columns: 0.947)
    and without it (0.884, 0.913; bench_measure.py --steps 7, through a PTX file)."""
    scene = builtin_scene(name)
    scan, truth = simulate_scan(scene, scene.epoch, step_rad=7e-3, seed=0, beam=BEAMS["hds7000"])
    with_filter = score(analyze(scan).to_json(source=name), truth.to_json())
    monkeypatch.setattr(linefilter, "needed", lambda *_: False)
    without = score(analyze(scan).to_json(source=name), truth.to_json())
    assert with_filter.completeness >= least > without.completeness
    assert with_filter.correctness >= 0.95
