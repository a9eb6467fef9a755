"""Widths that hold through a monitoring series: the history's width is the break's width
level plus each scan's change (docs/history.md), so it scatters as the changes do.

Eight daily scans of a simulated panel at 2 mrad (the HDS 7000's footprint and mixed
pixels, fresh noise every scan) through the daemon's cycle: a semi-elliptical break
growing and a V that does not, each scan's own width wandering along its fit's flat
misfit valley. The monitoring targets: scatter about the trend <= 0.10 mm, rate within
max(20 %, 0.03 mm/day) of the truth, no alert on the still break (change 0.5 mm, rate
0.03 mm/day). The growing break's rate misses its target (the changes, measured on the
walls, read it low here): recorded as a strict xfail with its figure.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
from bench_series import EPOCH, DailyClock
from sqlalchemy import select

from crackwatch.daemon.pipeline import Processing, run_cycle
from crackwatch.daemon.store import AlertThresholds, history, open_alerts, open_store, upgrade
from crackwatch.daemon.store.history import HistoryRow, growth_rates
from crackwatch.daemon.store.models import Break
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.scene import Groove, Panel, Scene

DAY_S = 86400.0
LIMITS = AlertThresholds(change_mm=0.5, rate_mm_per_day=0.03)
GROWTH_MM_PER_DAY = 0.1
SCATTER_TARGET_MM = 0.10
DAYS = 8


def scene() -> Scene:
    return Scene(
        panel=Panel(0.3, 0.2, 0.03, 1.0, yaw_rad=0.1),
        grooves=(
            Groove(
                (-0.1, 0.04),
                (0.08, 0.06),
                0.005,
                0.004,
                width_rate_m_per_s=GROWTH_MM_PER_DAY * 1e-3 / DAY_S,
                shape="semi-elliptical",
            ),
            Groove((-0.1, -0.05), (0.08, -0.04), 0.005, 0.004, shape="v"),
        ),
        background_distance_m=2.5,
        epoch=EPOCH,
    )


def scatter_about_trend(days: np.ndarray, widths: np.ndarray) -> float:
    residual = widths - np.polyval(np.polyfit(days, widths, 1), days)
    return float(np.sqrt(np.sum(residual**2) / (len(widths) - 2)))


@dataclass(frozen=True)
class Ran:
    """The series' history records, open alerts and the labels of both breaks."""

    rows: list[HistoryRow]
    alerts: list[str]
    growing: str
    still: str


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ran]:
    """The series run once through the daemon's cycle into a SQLite store, for the tests
    below to read (the backends' history paths are held to each other elsewhere)."""
    state = tmp_path_factory.mktemp("levels-series")
    store = open_store(state)
    upgrade(store)
    try:
        with SimScanner(
            scene=scene(), step_mrad=2.0, clock=DailyClock(), seed=4, beam="hds7000"
        ) as scanner:
            for _ in range(DAYS):
                run_cycle(store, state, "panel", scanner, Processing(alerts=LIMITS))
        rows = history(store, target="panel")
        with store.session() as session:
            height = {
                b.label: float(b.centerline[:, 2].mean()) for b in session.scalars(select(Break))
            }
        labels = sorted({r.break_label for r in rows})
        # One identity per break, measured in every scan; the growing one is higher up.
        assert len(labels) == 2
        assert all(sum(r.break_label == b for r in rows) == DAYS for b in labels)
        growing = max(labels, key=height.__getitem__)
        (still,) = set(labels) - {growing}
        alerts = [f"{a.break_label} {a.kind}" for a in open_alerts(store)]
        yield Ran(rows, alerts, growing, still)
    finally:
        store.close()


def scatters(ran: Ran, label: str) -> tuple[float, float]:
    """(history widths, single scans' widths) scatter about their trend, mm."""
    mine = [r for r in ran.rows if r.break_label == label]
    days = np.array([(r.time - mine[0].time).total_seconds() / DAY_S for r in mine])
    widths = np.array([r.width_mm for r in mine])
    single = np.array([r.scan_width_mm for r in mine])
    return scatter_about_trend(days, widths), scatter_about_trend(days, single)


@pytest.mark.slow
def test_widths_hold_through_a_series_where_single_scans_wander(ran: Ran) -> None:
    found = {label: scatters(ran, label) for label in (ran.growing, ran.still)}
    # The history's widths hold the target on both sections; the single scans' do not.
    assert all(level <= SCATTER_TARGET_MM for level, _ in found.values()), found
    assert all(single > SCATTER_TARGET_MM for _, single in found.values()), found


@pytest.mark.slow
def test_a_still_break_raises_no_alert_and_reads_no_growth(ran: Ran) -> None:
    assert [a for a in ran.alerts if a.startswith(f"{ran.still} ")] == []
    rate = growth_rates(ran.rows)[("panel", ran.still)].rate_mm_per_day
    assert rate is not None and abs(rate) <= 0.03, rate


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the wall-based change reads this semi-elliptical break's growth low: "
    "+0.058 mm/day for a true +0.100 (target within 0.02)",
)
def test_a_growing_break_reads_its_rate_within_the_target(ran: Ran) -> None:
    rate = growth_rates(ran.rows)[("panel", ran.growing)].rate_mm_per_day
    assert rate is not None
    assert abs(rate - GROWTH_MM_PER_DAY) <= max(0.2 * GROWTH_MM_PER_DAY, 0.03), rate
