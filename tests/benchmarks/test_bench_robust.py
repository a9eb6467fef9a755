"""bench_robust's judging (errors over their targets) and its command line."""

from __future__ import annotations

import math
import sys

import pytest
from locations import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_robust import parse_args
from robust_cells import BreakResult, Cell, judge, worst_cell, worst_ratio
from robust_series import SeriesBreak, SeriesCell


def _break(err: float | None, sigma: float = 0.1, width: float = 5.0, depth: float = 0.0):
    return BreakResult(0, 0, width, err, None if err is None else depth, sigma, "rect")


def _cell(step: float, range_m: float, *breaks: BreakResult) -> Cell:
    return judge(Cell("g", "c", step, range_m, 3.8, breaks, len(breaks), 0.0))


def test_fine_steps_are_judged_by_the_worst_break_and_coarse_by_the_mean() -> None:
    fine = _cell(2.0, 1.0, _break(0.05), _break(-0.2), _break(0.1))
    assert fine.ratios["width"] == pytest.approx(0.2 / 0.25)
    coarse = _cell(7.0, 1.0, _break(0.05), _break(-1.0), _break(0.3))
    assert coarse.ratios["width"] == pytest.approx((0.05 + 1.0 + 0.3) / 3 / (0.25 * 7.0))
    assert "depth" not in coarse.ratios


def test_depth_counts_only_breaks_as_wide_as_the_footprint_and_coverage_counts_misses() -> None:
    cell = _cell(1.0, 1.0, _break(0.0, width=3.0, depth=2.0), _break(0.3, depth=0.4))
    assert cell.ratios["depth"] == pytest.approx(0.4 / 0.5)
    # 0.3 mm error with sigma 0.1 lies outside 2 sigma: half the breaks, 5x the 10 % allowed.
    assert cell.ratios["coverage"] == pytest.approx(0.5 / 0.1)
    missed = _cell(2.0, 1.0, _break(0.0), _break(None))
    assert math.isinf(missed.ratios["width"]) and worst_ratio(missed) == math.inf


def test_cells_beyond_the_width_targets_do_not_set_the_worst_cell() -> None:
    far = _cell(2.0, 2.0, _break(3.0))
    near = _cell(2.0, 1.0, _break(0.3))
    assert not far.targeted and worst_cell([far, near]) is near


def test_series_ratios() -> None:
    steady = SeriesBreak(0, 0.0, ("B1",), (5.0,) * 8, 0.01, 0.05, alerts=1)
    growing = SeriesBreak(1, 0.1, ("B2", "B3"), (5.0,) * 8, 0.13, 0.2, alerts=0)
    ratios = SeriesCell("series", "s", (steady, growing), 0, 0.0).ratios()
    assert ratios["scatter"] == pytest.approx(2.0)
    assert ratios["rate"] == pytest.approx(max(0.01 / 0.03, 0.03 / 0.03))
    assert ratios["alerts"] == 2.0  # one alert on a break that does not grow: 1 + 1
    assert ratios["identity"] == 2.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "one of the arguments --quick --full is required"),
        (["--quick", "--seeds", "a"], "must be comma-separated integers"),
        (["--quick", "--seeds", "-1"], "seeds must be integers >= 0"),
        (["--quick", "--generator", "tlsgen"], "needs --tlsgen PATH"),
        (["--quick", "--generator", "tlsgen", "--tlsgen", "/nonexistent.py"], "no such file"),
        (["--quick", "--tlsgen", "x.py"], "goes with --generator tlsgen"),
    ],
)
def test_bad_arguments_are_argparse_errors(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_a_series_runs_through_the_pipeline_and_store() -> None:
    """Three coarse daily scans through run_cycle and a temporary SQLite store: each true
    break keeps one label, and the trends come back from the store."""
    from bench_robust import bench_scene
    from robust_series import run_series

    from crackwatch.sim.series import Series, simulate_series
    from crackwatch.sim.variations import Variation

    growth = (0.0, 0.0, 0.5)
    scans = simulate_series(bench_scene(), Series(3, growth), variation=Variation(step_mrad=7.0))
    cell = run_series(
        "series", "t", ((s, [g.centerline_m for g in t.grooves]) for s, t in scans), growth
    )
    assert [b.truth_index for b in cell.breaks] == [0, 1, 2]
    assert all(len(b.widths_mm) == 3 for b in cell.breaks if len(b.labels) == 1)
    assert cell.breaks[2].rate_mm_per_day is not None
