"""Reading the store: the width history of breaks, and their growth rates.

`history` returns one row per measurement (the records that `crackwatch
history` prints as a table, CSV or JSON), from a single joined SELECT.
`growth_rates` fits a straight line of width against time per break.

This module does not write to the store, format tables or plot.
"""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import Break, Measurement, ScanRecord, Target, as_utc

_SECONDS_PER_DAY = 86400.0


@dataclass(frozen=True)
class HistoryRow:
    """One measurement of one break, in the units of the public history record (mm)."""

    target: str
    break_label: str
    time: dt.datetime
    scan_id: int
    width_mm: float
    width_sigma_mm: float
    length_mm: float
    depth_mm: float

    def to_json(self) -> dict[str, Any]:
        """The record of `history --format json` (DESIGN.md); micrometre resolution."""
        return {
            "target": self.target,
            "break": self.break_label,
            "time": self.time.astimezone(dt.UTC).isoformat(),
            "scan": self.scan_id,
            "width_mm": round(self.width_mm, 3),
            "width_sigma_mm": round(self.width_sigma_mm, 3),
            "length_mm": round(self.length_mm, 3),
            "depth_mm": round(self.depth_mm, 3),
        }


@dataclass(frozen=True)
class Trend:
    """A break's least-squares width trend.

    `rate_mm_per_day` is None for a single measurement (or several at one
    time); its standard error
    needs a residual, so it is None below three measurements.
    `change_mm` is the last width minus the first.
    """

    rate_mm_per_day: float | None
    rate_se_mm_per_day: float | None
    n: int
    change_mm: float


def history(
    store: Store | Session,
    *,
    target: str | None = None,
    break_label: str | None = None,
    since: dt.datetime | None = None,
    until: dt.datetime | None = None,
) -> list[HistoryRow]:
    """Measurements oldest first, then by target and break number.

    Filters combine; the window is `since <= time < until`, both aware datetimes.
    """
    query = (
        select(
            Target.name,
            Break.label,
            ScanRecord.time,
            ScanRecord.id,
            Measurement.width_median_m,
            Measurement.width_sigma_m,
            Measurement.length_m,
            Measurement.depth_m,
        )
        .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        .join(Break, Break.id == Measurement.break_id)
        .join(Target, Target.id == Break.target_id)
        .order_by(ScanRecord.time, Target.name, Break.number)
    )
    if target is not None:
        query = query.where(Target.name == target)
    if break_label is not None:
        query = query.where(Break.label == break_label)
    if since is not None:
        query = query.where(ScanRecord.time >= as_utc(since, "since"))
    if until is not None:
        query = query.where(ScanRecord.time < as_utc(until, "until"))
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    return [
        HistoryRow(
            target=name,
            break_label=label,
            time=time,
            scan_id=scan_id,
            width_mm=width * 1e3,
            width_sigma_mm=sigma * 1e3,
            length_mm=length * 1e3,
            depth_mm=depth * 1e3,
        )
        for name, label, time, scan_id, width, sigma, length, depth in rows
    ]


def growth_rates(rows: Iterable[HistoryRow]) -> dict[tuple[str, str], Trend]:
    """Per (target, break label), the least-squares slope of width against time."""
    series: dict[tuple[str, str], list[HistoryRow]] = defaultdict(list)
    for row in rows:
        series[(row.target, row.break_label)].append(row)
    return {key: _trend(group) for key, group in series.items()}


def _trend(rows: list[HistoryRow]) -> Trend:
    rows = sorted(rows, key=lambda r: r.time)
    t0 = rows[0].time
    days = np.array([(r.time - t0).total_seconds() / _SECONDS_PER_DAY for r in rows])
    width = np.array([r.width_mm for r in rows])
    n = len(rows)
    change = float(width[-1] - width[0])
    dt_days = days - days.mean()
    sxx = float(dt_days @ dt_days)
    # One measurement, or several at one instant, give no slope.
    if n < 2 or sxx == 0.0:
        return Trend(rate_mm_per_day=None, rate_se_mm_per_day=None, n=n, change_mm=change)
    rate = float(dt_days @ (width - width.mean())) / sxx
    se = None
    if n >= 3:
        residual = width - width.mean() - rate * dt_days
        se = float(np.sqrt(float(residual @ residual) / (n - 2) / sxx))
    return Trend(rate_mm_per_day=rate, rate_se_mm_per_day=se, n=n, change_mm=change)
