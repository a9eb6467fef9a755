"""A break's width level (levels.py): its reference-scan width pooled over its scans.

- the pooled sums against a slow, obvious oracle (numpy's weighted mean and the Birge
  standard error of the x_i);
- recorded through the store: every scan of a break reads the level plus its change,
  so a series whose single-scan widths wander along the fit's flat valley reads widths
  that scatter as its changes do, and each record still carries the scan's own width;
- migration 0016 computes the levels that recording keeps.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest
from scipy import stats
from scipy.special import erf
from sqlalchemy import select

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.crosssection import collapse
from crackwatch.daemon.store import (
    KeptScan,
    break_history,
    downgrade,
    history,
    open_store,
    record_measurements,
    record_scan,
    upgrade,
)
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.levels import LevelSums
from crackwatch.daemon.store.models import BreakLevel

T0 = dt.datetime(2026, 12, 1, 6, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)
# A break 4 mm wide growing 0.1 mm a day; each scan's own width off the truth by
# these (mm), as a fit wandering along a flat misfit valley is, with a sigma to match.
TRUE_MM = 4.0
GROWTH_MM = 0.1
WANDER_MM = (0.6, -0.5, 0.3, -0.7, 0.5, -0.2)
SCAN_SIGMA_MM = 0.5


def oracle(x: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """The level and its sigma as levels.py defines them, from the arrays directly."""
    w = 1.0 / v
    level = float(np.average(x, weights=w))
    own = math.sqrt(len(x) / w.sum())
    if len(x) < 2:
        return level, own
    se = math.sqrt(float(np.sum(w * (x - level) ** 2)) / ((len(x) - 1) * w.sum()))
    widened = se * float(stats.t.ppf(0.975, len(x) - 1)) / float(stats.norm.ppf(0.975))
    return level, max(own, widened)


def test_level_sums_are_the_weighted_mean_and_its_larger_sigma() -> None:
    rng = np.random.default_rng(7)
    for n in (1, 2, 5, 40):
        width = 0.004 + 1e-3 * rng.standard_normal(n)
        change = 2e-4 * rng.standard_normal(n)
        sigma = 1e-4 + 1e-3 * rng.random(n)
        change_sigma = 5e-5 * rng.random(n)
        total = None
        for k in range(n):
            one = LevelSums.of_scan(width[k], sigma[k], change[k], change_sigma[k])
            assert one is not None
            total = one if total is None else total + one
        assert total is not None and total.n == n
        level, sd = oracle(width - change, sigma**2 + change_sigma**2)
        assert total.level_m() == pytest.approx(level, rel=1e-12)
        assert total.sigma_m() == pytest.approx(sd, rel=1e-9)
    # Scattered far beyond their sigmas, the scans' scatter sets the sigma.
    wide = [LevelSums.of_scan(w, 1e-5, 0.0, 0.0) for w in (0.003, 0.005, 0.004, 0.006)]
    assert sum(wide[1:], wide[0]).sigma_m() > 5e-4  # type: ignore[arg-type]
    assert LevelSums.of_scan(0.004, 0.0, 0.0, 0.0) is None
    assert LevelSums.of_scan(math.nan, 1e-4, 0.0, 0.0) is None


def crack(day: int) -> MeasuredBreak:
    """Day `day`'s break: its section the true one, its own width wandering."""
    x = np.linspace(0.0, 0.2, 21)
    true_m = (TRUE_MM + GROWTH_MM * day) * 1e-3
    offsets = np.linspace(-0.005, 0.005, 201)
    # Walls blurred as a footprint blurs them, so that their moves show between bins.
    depth = 0.0015 * (1.0 + erf((true_m / 2 - np.abs(offsets)) / 3e-4))
    return MeasuredBreak(
        centerline_m=np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]),
        width_profile_m=np.full(21, true_m + WANDER_MM[day] * 1e-3),
        width_sigma_m=SCAN_SIGMA_MM * 1e-3,
        length_m=0.2,
        depth_m=0.003,
        n_points=300,
        cross_section=collapse(offsets, depth, 2e-4, 5e-3),
    )


def fill(store: Store, days: int = len(WANDER_MM)) -> None:
    for day in range(days):
        scan = record_scan(
            store, KeptScan("wall", T0 + day * DAY, f"s/{day}", f"{day:064}", 1, None)
        )
        record_measurements(store, scan, [crack(day)])


def scatter_about_line(days: np.ndarray, values: np.ndarray) -> float:
    residual = values - np.polyval(np.polyfit(days, values, 1), days)
    return float(np.sqrt(np.sum(residual**2) / (len(values) - 2)))


def test_a_series_reads_the_level_plus_each_change(store: Store) -> None:
    fill(store)
    rows = history(store, target="wall")
    assert len(rows) == len(WANDER_MM)
    days = np.array([(r.time - T0) / DAY for r in rows])
    own = np.array([r.scan_width_mm for r in rows])
    change = np.array([r.change_mm for r in rows])
    width = np.array([r.width_mm for r in rows])
    # Each record keeps the width its scan alone gave.
    assert own == pytest.approx(TRUE_MM + GROWTH_MM * days + np.array(WANDER_MM), abs=1e-9)
    # The changes, measured on the sections, follow the truth.
    assert change == pytest.approx(GROWTH_MM * days, abs=0.02)
    # The level from the records, as levels.py defines it.
    sigma = np.array([r.scan_width_sigma_mm for r in rows])
    change_sigma = np.array([r.change_sigma_mm for r in rows])
    level, level_sigma = oracle(own - change, sigma**2 + change_sigma**2)
    assert width == pytest.approx(level + change, abs=1e-9)
    assert [r.width_sigma_mm for r in rows] == pytest.approx([level_sigma] * len(rows))
    # The single scans' widths scatter as they wander; the level's as the changes do.
    assert scatter_about_line(days, own) > 0.5
    assert scatter_about_line(days, width) < 0.02
    # The truth within two sigmas, and the level no more certain than one scan.
    assert abs(width - (TRUE_MM + GROWTH_MM * days)).max() < 2 * level_sigma
    assert level_sigma >= SCAN_SIGMA_MM
    # The series arrays and their trend read the same widths.
    series = break_history(store, "wall", "B1")
    assert series.width_mm == pytest.approx(width, abs=1e-9)
    assert series.reference_width_mm == pytest.approx([level] * len(rows), abs=1e-9)
    assert series.trend().rate_mm_per_day == pytest.approx(GROWTH_MM, abs=0.01)


def levels_of(store: Store) -> list[tuple]:
    with store.session() as session:
        return [
            tuple(r)
            for r in session.execute(
                select(
                    BreakLevel.break_id,
                    BreakLevel.method,
                    BreakLevel.n,
                    BreakLevel.level_m,
                    BreakLevel.level_sigma_m,
                ).order_by(BreakLevel.break_id, BreakLevel.method)
            )
        ]


def test_migration_0016_computes_the_levels_recording_keeps(database) -> None:
    store = open_store(database)
    try:
        upgrade(store)
        fill(store)
        kept = levels_of(store)
        before = [r.to_json() for r in history(store)]
        assert [k[2] for k in kept] == [len(WANDER_MM)]
        assert downgrade(store, "0015") == "0015"
        upgrade(store)
        again = levels_of(store)
        assert [a[:3] for a in again] == [k[:3] for k in kept]
        assert np.array([a[3:] for a in again]) == pytest.approx(
            np.array([k[3:] for k in kept]), rel=1e-12
        )
        assert [r.to_json() for r in history(store)] == before
    finally:
        store.close()
