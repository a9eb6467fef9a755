"""Pieces of one break in line across a gap (measure/bridge.py), on synthetic grids.

A grid of face beams (noise only) with two pieces of a path in line: joined where the
beams along the gap are a little deeper than the face (a groove between two lines of
beams), never across plain face, nor between pieces side by side, nor across a gap
longer than the shorter piece; three pieces in any order and orientation become one
path running end to end.
"""

from __future__ import annotations

import numpy as np
import pytest

from crackwatch.daemon.measure.bridge import GapBeams, bridged, gap_median_m

SPACING = 0.007
SIGMA = 0.3e-3


def _beams(faint_from: float | None, faint_to: float | None, seed: int = 0) -> GapBeams:
    """A 7 mm grid over 0.4 x 0.2 m, noise only, the beams of row y = 0 between x =
    `faint_from` and `faint_to` 0.6 mm deeper (a groove beside them)."""
    x, y = np.meshgrid(np.arange(-0.2, 0.2, SPACING), np.arange(-0.1, 0.1, SPACING))
    uv = np.column_stack([x.ravel(), y.ravel() - y.ravel()[np.argmin(np.abs(y.ravel()))]])
    depth = np.random.default_rng(seed).normal(0.0, SIGMA, len(uv))
    if faint_from is not None and faint_to is not None:
        row = (np.abs(uv[:, 1]) < 1e-9) & (uv[:, 0] > faint_from) & (uv[:, 0] < faint_to)
        depth[row] += 2.0 * SIGMA
    return GapBeams(uv, depth, SIGMA, SPACING)


def _piece(x0: float, x1: float, y: float = 0.0) -> np.ndarray:
    x = np.linspace(x0, x1, max(2, round(abs(x1 - x0) / (SPACING / 2))))
    return np.column_stack([x, np.full(len(x), y)])


REACH = [0.006, 0.006]


@pytest.mark.parametrize("seed", range(3))
def test_pieces_in_line_across_a_faint_gap_are_one(seed: int) -> None:
    beams = _beams(-0.04, 0.04, seed)
    paths, groups = bridged([_piece(-0.15, -0.03), _piece(0.03, 0.15)], REACH, beams)
    assert groups == [[0, 1]]
    (path,) = paths
    assert np.all(np.diff(path[:, 0]) > 0)
    assert path[0, 0] == pytest.approx(-0.15) and path[-1, 0] == pytest.approx(0.15)


@pytest.mark.parametrize("seed", range(3))
def test_pieces_in_line_across_plain_face_stay_two(seed: int) -> None:
    beams = _beams(None, None, seed)
    paths, groups = bridged([_piece(-0.15, -0.03), _piece(0.03, 0.15)], REACH, beams)
    assert groups == [[0], [1]]
    assert len(paths) == 2


def test_pieces_side_by_side_stay_two() -> None:
    beams = _beams(-0.2, 0.2)
    pieces = [_piece(-0.15, -0.03), _piece(0.03, 0.15, y=0.035)]
    assert bridged(pieces, REACH, beams)[1] == [[0], [1]]


def test_a_gap_longer_than_the_shorter_piece_stays_open() -> None:
    beams = _beams(-0.2, 0.2)
    pieces = [_piece(-0.18, -0.13), _piece(-0.05, 0.15)]
    assert bridged(pieces, REACH, beams)[1] == [[0], [1]]


def test_three_pieces_in_any_order_and_orientation_run_end_to_end() -> None:
    beams = _beams(-0.2, 0.2)
    # The middle piece is the shortest, longer than either gap beside it.
    pieces = [_piece(0.13, 0.03), _piece(-0.17, -0.07), _piece(-0.0, -0.035)]
    paths, groups = bridged(pieces, [0.006] * 3, beams)
    assert groups == [[0, 1, 2]]
    (path,) = paths
    steps = np.diff(path[:, 0])
    assert np.all(steps > 0) or np.all(steps < 0)
    assert {round(path[0, 0], 3), round(path[-1, 0], 3)} == {-0.17, 0.13}


def test_gap_median_reads_the_beams_along_the_gap_only() -> None:
    beams = _beams(-0.04, 0.04)
    median, m = gap_median_m(np.array([-0.03, 0.0]), np.array([0.03, 0.0]), beams)
    assert m == 8  # the grid's beams at x = -25 ... 24 mm
    assert median > 1.2 * SIGMA
    assert gap_median_m(np.array([-0.03, 0.05]), np.array([0.03, 0.05]), beams)[0] < SIGMA
