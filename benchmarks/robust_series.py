"""Series cells of the robustness benchmark: daily scans through the real pipeline and store.

The scans of a series (our simulator's `simulate_series`, or tlsgen's days) are handed
one by one to `crackwatch.daemon.pipeline.run_cycle` (keep the raw scan, record it,
reconstruct, measure, record, check alerts) against a temporary SQLite store, as the
daemon does; then the history, the trends and the alerts are read back from the store.
Each true break is matched to the store's break labels whose latest centreline lies
within the buffer (5 mm mean distance) of its truth, and judged:

- scatter of its widths (the history's: the break's width level plus each change,
  docs/history.md) about their least-squares trend (residual RMS) / 0.10 mm; the
  scatter of the widths each scan alone gave (the records' scan_width_mm) is printed
  beside it, not judged;
- |rate - true rate| / max(20 % of the true rate, 0.03 mm/day);
- a break that does not grow must raise no alert (change 0.5 mm, rate 0.03 mm/day):
  0 alerts -> ratio 0, n alerts -> 1 + n;
- one identity through the series: 1 label -> 0, k labels -> k (a missed break too);
  a break no one label follows through every scan has no trend: scatter and rate "miss".

No measurement constant is set here; the thresholds are the monitoring targets' above.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select

from crackwatch.daemon.pipeline import Processing, run_cycle
from crackwatch.daemon.store import AlertThresholds, open_alerts, open_store, upgrade
from crackwatch.daemon.store.db import use_session
from crackwatch.daemon.store.history import growth_rates, history
from crackwatch.daemon.store.identity import mean_distance_to_polyline
from crackwatch.daemon.store.models import Break
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import Scanner

SCATTER_TARGET_MM = 0.10
RATE_SHARE = 0.20
RATE_FLOOR_MM_PER_DAY = 0.03
ALERTS = AlertThresholds(change_mm=0.5, rate_mm_per_day=0.03)
MATCH_M = 0.005
TARGET = "bench"


class _Replay(Scanner):
    """A scanner that gives the series' scans in order (the daemon's side is real)."""

    def __init__(self, scans: Iterator[Scan]) -> None:
        self._scans = scans

    def connect(self) -> None:
        """Nothing to connect: the scans are taken already."""

    def identify(self) -> str:
        return "bench-robust replay"

    def status(self) -> dict[str, Any]:
        return {"ready": True}

    def scan(self) -> Scan:
        return next(self._scans)


@dataclass(frozen=True)
class SeriesBreak:
    """One true break through a series."""

    truth_index: int
    true_rate_mm_per_day: float
    labels: tuple[str, ...]
    widths_mm: tuple[float, ...]
    rate_mm_per_day: float | None
    scatter_mm: float | None
    alerts: int
    change_scatter_mm: float | None = None
    scan_scatter_mm: float | None = None


@dataclass(frozen=True)
class SeriesCell:
    group: str
    name: str
    breaks: tuple[SeriesBreak, ...]
    spurious_labels: int
    seconds: float

    def ratios(self) -> dict[str, float]:
        scatter, rate, alerts, identity = [], [], [], []
        for b in self.breaks:
            identity.append(0.0 if len(b.labels) == 1 else float(max(len(b.labels), 1)))
            if b.scatter_mm is None or b.rate_mm_per_day is None:
                scatter.append(math.inf)
                rate.append(math.inf)
            else:
                scatter.append(b.scatter_mm / SCATTER_TARGET_MM)
                allowed = max(RATE_SHARE * abs(b.true_rate_mm_per_day), RATE_FLOOR_MM_PER_DAY)
                rate.append(abs(b.rate_mm_per_day - b.true_rate_mm_per_day) / allowed)
            if b.true_rate_mm_per_day == 0.0:
                alerts.append(0.0 if b.alerts == 0 else 1.0 + b.alerts)
        return {
            "scatter": max(scatter, default=math.nan),
            "rate": max(rate, default=math.nan),
            "alerts": max(alerts, default=math.nan),
            "identity": max(identity, default=math.nan),
        }


def _scatter(days: np.ndarray, widths: np.ndarray) -> float | None:
    if widths.size < 3:
        return None
    coef = np.polyfit(days, widths, 1)
    residual = widths - np.polyval(coef, days)
    return float(np.sqrt(np.sum(residual**2) / (widths.size - 2)))


def run_series(
    group: str,
    name: str,
    scans: Iterable[tuple[Scan, Sequence[np.ndarray]]],
    true_rates_mm_per_day: Sequence[float],
) -> SeriesCell:
    """Run the pipeline over `scans` (each with its true centrelines (k, 3) in its own
    frame) and judge each true break."""
    started = time.perf_counter()
    last_truth: Sequence[np.ndarray] = ()

    def feed() -> Iterator[Scan]:
        nonlocal last_truth
        for scan, truth_lines in scans:
            last_truth = truth_lines
            yield scan

    with tempfile.TemporaryDirectory(prefix="bench-robust-") as tmp:
        state = Path(tmp)
        store = open_store(state)
        upgrade(store)
        scanner = _Replay(feed())
        n = 0
        while True:
            try:
                run_cycle(store, state, TARGET, scanner, Processing(alerts=ALERTS))
            except StopIteration:
                break
            n += 1
        rows = history(store, target=TARGET)
        trends = growth_rates(rows)
        alerts = open_alerts(store, target=TARGET)
        with use_session(store, write=False) as session:
            known = session.execute(select(Break.label, Break.centerline)).all()
        store.close()
    owner: dict[str, int] = {}
    for label, line in known:
        if line is None or len(line) == 0:
            continue
        gaps = [mean_distance_to_polyline(np.asarray(line), t) for t in last_truth]
        k = int(np.argmin(gaps))
        if gaps[k] <= MATCH_M:
            owner[label] = k
    breaks = []
    for k, rate in enumerate(true_rates_mm_per_day):
        labels = tuple(sorted(label for label, i in owner.items() if i == k))
        main = max(labels, key=lambda lb: sum(r.break_label == lb for r in rows), default=None)
        mine = [r for r in rows if r.break_label == main]
        widths = np.array([r.width_mm for r in mine])
        t0 = mine[0].time if mine else None
        days = np.array([(r.time - t0).total_seconds() / 86400.0 for r in mine]) if t0 else None
        trend = trends.get((TARGET, main)) if main else None
        complete = len(mine) == n
        changes = np.array([np.nan if r.change_mm is None else r.change_mm for r in mine])
        own = np.array([r.width_mm if r.scan_width_mm is None else r.scan_width_mm for r in mine])
        breaks.append(
            SeriesBreak(
                truth_index=k,
                true_rate_mm_per_day=float(rate),
                labels=labels,
                widths_mm=tuple(float(w) for w in widths),
                rate_mm_per_day=trend.rate_mm_per_day if trend and complete else None,
                scatter_mm=_scatter(days, widths) if days is not None and complete else None,
                alerts=sum(a.break_label in labels for a in alerts),
                change_scatter_mm=_scatter(days, changes)
                if days is not None and complete and np.isfinite(changes).all()
                else None,
                scan_scatter_mm=_scatter(days, own) if days is not None and complete else None,
            )
        )
    spurious = len({lb for lb, _ in known} - set(owner))
    return SeriesCell(group, name, tuple(breaks), spurious, time.perf_counter() - started)


def series_row(cell: SeriesCell) -> str:
    ratios = cell.ratios()
    worst = max((v for v in ratios.values() if not math.isnan(v)), default=math.nan)
    per_break = "; ".join(
        f"B{b.truth_index} true {b.true_rate_mm_per_day:+.3f}/d: "
        + (
            "no label in every scan"
            if b.rate_mm_per_day is None
            else f"rate {b.rate_mm_per_day:+.3f}/d, scatter {b.scatter_mm:.3f} mm"
        )
        + (
            ""
            if b.scan_scatter_mm is None
            else f" (of the single scans' widths: {b.scan_scatter_mm:.3f} mm)"
        )
        + f", labels {len(b.labels)}, alerts {b.alerts}"
        for b in cell.breaks
    )

    def text(v: float) -> str:
        return "-" if math.isnan(v) else ("miss" if math.isinf(v) else f"{v:.2f}")

    return (
        f"| {cell.group} | {cell.name} | {text(ratios['scatter'])} | {text(ratios['rate'])} "
        f"| {text(ratios['alerts'])} | {text(ratios['identity'])} | **{text(worst)}** "
        f"| {cell.spurious_labels} | {per_break} | {cell.seconds:.0f} |"
    )


SERIES_HEADER = (
    "| group | series | scatter/target | rate/target | alerts | identity | worst/target "
    "| unmatched labels | per break | s |\n|---|---|---|---|---|---|---|---|---|---|"
)


def series_worst(cell: SeriesCell) -> float:
    values = [v for v in cell.ratios().values() if not math.isnan(v)]
    return max(values) if values else math.nan
