"""Read-only queries for the dashboard: target health, break summaries, alerts, scans.

Each function is one or two SELECTs; the figures of breaks (latest width,
growth rate and its interval) are those of the store's history API
(`history.break_history` and `BreakSeries.trend`), kept a row a break by the store
(summaries.py), never computed a second way.

This module writes nothing and formats nothing.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import func, select

from crackwatch.daemon.idle import IdleTally, idle_tallies
from crackwatch.daemon.store import summaries
from crackwatch.daemon.store.alerts import UNITS
from crackwatch.daemon.store.cycles import cycle_counts
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.health import HealthSettings
from crackwatch.daemon.store.models import Alert, Break, Measurement, ScanRecord, Target
from crackwatch.daemon.store.status import status
from crackwatch.daemon.store.trends import RateFit, t_quantile
from crackwatch.drivers.arrays import FloatArray


@dataclass(frozen=True)
class TargetHealth:
    """One target's state: scans, cycles, last and next scan, open alerts."""

    name: str
    scans: int
    processed: int
    failed_scans: int
    breaks: int
    open_alerts: int
    last_scan: dt.datetime | None
    next_scan: dt.datetime | None
    interval_s: float | None
    cycles: Mapping[str, int]
    last_error: str | None
    idle: IdleTally | None = None
    no_scan_intervals: float = HealthSettings.no_scan_intervals
    # When a daemon first scheduled it (None: never).
    scheduled_at: dt.datetime | None = None

    def overdue_intervals(self, now: dt.datetime) -> float | None:
        """How many intervals have passed since the last scan, or since the target was first
        scheduled when it never delivered one (None without an interval or either time)."""
        since = self.last_scan if self.last_scan is not None else self.scheduled_at
        if self.interval_s is None or since is None:
            return None
        return (now - since).total_seconds() / self.interval_s

    def is_overdue(self, now: dt.datetime) -> bool:
        n = self.overdue_intervals(now)
        return n is not None and n >= self.no_scan_intervals

    def to_json(self, now: dt.datetime) -> dict[str, Any]:
        return {
            "name": self.name,
            "scans": self.scans,
            "processed": self.processed,
            "failed_scans": self.failed_scans,
            "breaks": self.breaks,
            "open_alerts": self.open_alerts,
            "last_scan": None if self.last_scan is None else self.last_scan.isoformat(),
            "next_scan": None if self.next_scan is None else self.next_scan.isoformat(),
            "interval_s": self.interval_s,
            "overdue": self.is_overdue(now),
            "cycles": dict(self.cycles),
            "idle_cycles": None if self.idle is None else self.idle.to_json(),
            "last_error": self.last_error,
        }


@dataclass(frozen=True)
class BreakSummary:
    """A break's latest measurement and its growth rate over all its measurements."""

    target: str
    label: str
    status: str
    first_seen: dt.datetime
    last_seen: dt.datetime
    width_mm: float | None
    width_sigma_mm: float | None
    length_mm: float | None
    depth_mm: float | None
    last_scan_id: int | None
    rate: RateFit
    # The highest level of the break's open alerts (None: none open).
    alert_level: str | None = None

    def rate_interval(self) -> tuple[float, float] | None:
        """The 95 % interval of the rate with its full uncertainty (as the rate alert uses)."""
        spread = self.rate.rate_uncertainty_mm_per_day()
        rate = self.rate.rate_mm_per_day
        if rate is None or spread is None:
            return None
        half = t_quantile(self.rate.n - 2) * spread
        return rate - half, rate + half

    def to_json(self) -> dict[str, Any]:
        ci = self.rate_interval()
        return {
            "target": self.target,
            "break": self.label,
            "status": self.status,
            "first_seen": self.first_seen.isoformat(),
            "last_seen": self.last_seen.isoformat(),
            "measurements": self.rate.n,
            "width_mm": _round(self.width_mm),
            "width_sigma_mm": _round(self.width_sigma_mm),
            "length_mm": _round(self.length_mm),
            "depth_mm": _round(self.depth_mm),
            "last_scan": self.last_scan_id,
            "rate_mm_per_day": self.rate.rate_mm_per_day,
            "rate_uncertainty_mm_per_day": self.rate.rate_uncertainty_mm_per_day(),
            "rate_ci95_mm_per_day": None if ci is None else list(ci),
            "alert": self.alert_level,
        }


@dataclass(frozen=True)
class AlertView:
    """An alert as the pages show it, open or acknowledged; values in mm or mm/day."""

    id: int
    target: str
    break_label: str | None
    kind: str
    value: float
    uncertainty: float
    threshold: float
    message: str
    raised_at: dt.datetime
    acknowledged_at: dt.datetime | None
    level: str = "alarm"
    escalated_at: dt.datetime | None = None
    cleared_at: dt.datetime | None = None

    @property
    def unit(self) -> str:
        return UNITS.get(self.kind, "")


@dataclass(frozen=True)
class ScanView:
    """A kept scan and how far its processing got."""

    id: int
    target: str
    time: dt.datetime
    status: str
    n_points: int
    path: str
    error: str | None


@dataclass(frozen=True, eq=False)
class ScanBreak:
    """A break as measured in one scan: its centreline (k, 3) metres and its width."""

    label: str
    width_mm: float
    width_sigma_mm: float
    centerline_m: FloatArray


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


def _aware(value: dt.datetime | str | None) -> dt.datetime | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = dt.datetime.fromisoformat(value)
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def target_names(store: Store) -> list[str]:
    with use_session(store, write=False) as session:
        return list(session.scalars(select(Target.name).order_by(Target.name)))


def target_health(
    store: Store, intervals_s: Mapping[str, float], state_dir: Path | None = None
) -> list[TargetHealth]:
    """Every target's health; `intervals_s` (from the configuration) gives the next scans,
    the state directory the idle cycles."""
    cycles = cycle_counts(store)
    idle = idle_tallies(state_dir) if state_dir is not None else {}
    out = []
    for t in status(store):
        last = _aware(t["last_scan"])
        # The configuration's schedule, else the one the daemon last wrote to the store.
        interval = intervals_s.get(t["target"], t["interval_s"])
        next_scan = None
        if interval is not None and last is not None:
            next_scan = last + dt.timedelta(seconds=interval)
        out.append(
            TargetHealth(
                name=t["target"],
                scans=t["scans"],
                processed=t["processed"],
                failed_scans=t["failed"],
                breaks=t["breaks"],
                open_alerts=t["open_alerts"],
                last_scan=last,
                next_scan=next_scan,
                interval_s=interval,
                cycles=cycles.get(t["target"], {}),
                last_error=t["last_error"],
                idle=idle.get(t["target"]),
                no_scan_intervals=t["no_scan_intervals"] or HealthSettings.no_scan_intervals,
                scheduled_at=_aware(t["scheduled_at"]),
            )
        )
    return out


def break_summaries(
    store: Store, target: str | None = None, label: str | None = None
) -> list[BreakSummary]:
    """The breaks of every target (or of `target`, or its break `label`) by target name
    and number, each with its latest measurement, trend and open alert level.

    The figures are the store's own (summaries.py: those of `history.break_history`
    and its `trend()`, kept a row a break), so the page shows what `crackwatch
    history` prints, reading a row a break.
    """
    return [
        BreakSummary(
            target=f.target,
            label=f.label,
            status=f.status,
            first_seen=f.first_seen,
            last_seen=f.last_seen,
            width_mm=f.width_mm,
            width_sigma_mm=f.width_sigma_mm,
            length_mm=f.length_mm,
            depth_mm=f.depth_mm,
            last_scan_id=f.last_scan_id,
            rate=f.rate,
            alert_level=f.alert_level,
        )
        for f in summaries.break_summaries(store, target, label)
    ]


def break_summary(store: Store, target: str, label: str) -> BreakSummary | None:
    """One break's summary (None for a break with no measurement)."""
    found = break_summaries(store, target, label)
    return found[0] if found else None


def break_exists(store: Store, target: str, label: str) -> bool:
    with use_session(store, write=False) as session:
        return bool(
            session.scalar(
                select(func.count(Break.id))
                .join(Target, Target.id == Break.target_id)
                .where(Target.name == target, Break.label == label)
            )
        )


def _alert_query() -> Any:
    return (
        select(
            Alert.id,
            Target.name,
            Break.label,
            Alert.kind,
            Alert.value,
            Alert.uncertainty,
            Alert.threshold,
            Alert.message,
            Alert.raised_at,
            Alert.acknowledged_at,
            Alert.level,
            Alert.escalated_at,
            Alert.cleared_at,
        )
        .join(Target, Target.id == Alert.target_id)
        .outerjoin(Break, Break.id == Alert.break_id)
        .order_by(Alert.raised_at.desc(), Alert.id.desc())
    )


def alerts(
    store: Store,
    *,
    target: str | None = None,
    break_label: str | None = None,
    open_only: bool = False,
    limit: int | None = None,
) -> list[AlertView]:
    """Alerts newest first; filters combine."""
    query = _alert_query()
    if target is not None:
        query = query.where(Target.name == target)
    if break_label is not None:
        query = query.where(Break.label == break_label)
    if open_only:
        query = query.where(Alert.acknowledged_at.is_(None), Alert.cleared_at.is_(None))
    if limit is not None:
        query = query.limit(limit)
    with use_session(store, write=False) as session:
        return [AlertView(*row) for row in session.execute(query).all()]


def alert_by_id(store: Store, alert_id: int) -> AlertView | None:
    with use_session(store, write=False) as session:
        row = session.execute(_alert_query().where(Alert.id == alert_id)).first()
    return None if row is None else AlertView(*row)


def _scan_query() -> Any:
    """A ScanView's columns, each scan with its target's name."""
    return select(
        ScanRecord.id,
        Target.name,
        ScanRecord.time,
        ScanRecord.status,
        ScanRecord.n_points,
        ScanRecord.path,
        ScanRecord.error,
    ).join(Target, Target.id == ScanRecord.target_id)


def recent_scans(store: Store, target: str, limit: int = 20) -> list[ScanView]:
    """The target's latest scans, newest first."""
    query = _scan_query().where(Target.name == target).order_by(ScanRecord.time.desc()).limit(limit)
    with use_session(store, write=False) as session:
        return [ScanView(*row) for row in session.execute(query).all()]


def scan_by_id(store: Store, scan_id: int) -> ScanView | None:
    query = _scan_query().where(ScanRecord.id == scan_id)
    with use_session(store, write=False) as session:
        row = session.execute(query).first()
    return None if row is None else ScanView(*row)


def scan_breaks(store: Store, scan_id: int) -> list[ScanBreak]:
    """The breaks measured in a scan, by number, with their centrelines."""
    query = (
        select(
            Break.label,
            Measurement.width_median_m,
            Measurement.width_sigma_m,
            Measurement.centerline,
        )
        .join(Break, Break.id == Measurement.break_id)
        .where(Measurement.scan_id == scan_id)
        .order_by(Break.number, Measurement.id)
    )
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    # A scan measured again (a newer method) has a row per measurement: the latest wins.
    latest = {r[0]: ScanBreak(r[0], r[1] * 1e3, r[2] * 1e3, r[3]) for r in rows}
    return list(latest.values())
