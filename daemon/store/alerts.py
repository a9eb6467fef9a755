"""Alerts: thresholds on a break's width, growth rate and change, beyond the uncertainty.

A threshold fires only when the figure exceeds it by more than its
measurement uncertainty allows, so scan-to-scan noise never raises an alert;
and only when it is settled, so that one scan gone wrong never raises one
either. The figures are those of the break's trend series under its target's
method (methods.py): the break's width level (levels.py: its reference-scan
width pooled over its scans) plus each scan's change since the reference, with
the change's sigma (history.py). With k = `k_sigma` (default 2):

- change: c - k * sigma_c > change_mm, where c is the median of the changes
  of the break's last three measurements up to the scan (the reference's own
  is zero), or with fewer, the least of them: two scans in a row must cross;
- width: w - k * sigma_w > width_mm, likewise the median of the last three
  widths (the least of fewer), sigma_w the change's and the level's;
- rate: the lower end of the 95 % confidence interval of the robust growth
  rate (trends.py: Huber-weighted least squares, so an outlier counts as
  little as a point HUBER_K sigmas off), rate - t(0.975, n - 2) * max(se,
  sigma_rate) > rate_mm_per_day, with at least three measurements
  (optionally only those of the last `rate_window_days`).

The check reads the series of the breaks measured in the scan, up to the
scan: one indexed SELECT, growing with the history (a year of hourly scans is
some ten thousand rows a break). `crossings` on a break's arrays is the
computation; `check_alerts` feeds it from the store.

An alert is stored and logged when it is raised, and stays open until
acknowledged; while it is open, later scans that still cross the threshold
update its value instead of raising it again, so the user command runs once
per alert. The command gets the alert as JSON on stdin and as
CRACKWATCH_ALERT_* environment variables; it runs in a background thread with
a timeout (its process group is killed when it overruns), so the daemon never
waits for it.

The configuration section is `[alerts]`, parsed by `parse_alert_thresholds`.
This module does not schedule checks: the pipeline calls `check_alerts` after
recording a scan's measurements, then `notify` with what it returned.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import signal
import subprocess
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import bindparam, func, insert, select, update
from sqlalchemy.orm import Session, aliased

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import (
    Alert,
    Break,
    BreakLevel,
    Measurement,
    Scanner,
    ScanRecord,
    Target,
    utc_now,
)
from crackwatch.daemon.store.thresholds import AlertThresholds, level_rank
from crackwatch.daemon.store.thresholds import Limits as Limits
from crackwatch.daemon.store.thresholds import parse_alert_thresholds as parse_alert_thresholds
from crackwatch.daemon.store.trends import fit_trend
from crackwatch.drivers.errors import InputError

log = logging.getLogger(__name__)

# What each kind's value, threshold and uncertainty are in.
UNITS = {
    "width": "mm",
    "change": "mm",
    "rate": "mm/day",
    "no_scan": "intervals",
    "unreachable": "cycles",
    "few_points": "share of the usual points",
    "fit_failed": "scans",
    "moved": "mm",
}


@dataclass(frozen=True)
class AlertRecord:
    """An alert as stored; `value`, `uncertainty`, `threshold` in UNITS[kind].

    `break_label` is None for a target's or a scanner's alert (health kinds),
    `scan_id` None where no scan caused it (no scan for N intervals). `level`
    is "warning" or "alarm" (health alerts are alarms); `escalated_at` when a
    warning became an alarm; `cleared_at` when a health alert's condition ended.
    """

    id: int
    target: str
    break_label: str | None
    kind: str
    value: float
    uncertainty: float
    threshold: float
    message: str
    scan_id: int | None
    last_scan_id: int | None
    raised_at: dt.datetime
    updated_at: dt.datetime
    acknowledged_at: dt.datetime | None
    level: str = "alarm"
    escalated_at: dt.datetime | None = None
    cleared_at: dt.datetime | None = None
    scanner: str | None = None

    def to_json(self) -> dict[str, Any]:
        def iso(value: dt.datetime | None) -> str | None:
            return None if value is None else value.isoformat()

        return {
            "id": self.id,
            "target": self.target,
            "break": self.break_label,
            "scanner": self.scanner,
            "kind": self.kind,
            "level": self.level,
            "value": self.value,
            "uncertainty": self.uncertainty,
            "threshold": self.threshold,
            "unit": UNITS.get(self.kind, ""),
            "message": self.message,
            "scan": self.scan_id,
            "last_scan": self.last_scan_id,
            "raised_at": self.raised_at.isoformat(),
            "updated_at": self.updated_at.isoformat(),
            "escalated_at": iso(self.escalated_at),
            "cleared_at": iso(self.cleared_at),
            "acknowledged_at": iso(self.acknowledged_at),
        }


@dataclass(frozen=True)
class Crossing:
    """A threshold crossed beyond the uncertainty, before it is stored; `level` is the
    highest tier crossed and `threshold` that tier's."""

    kind: str
    value: float
    uncertainty: float
    threshold: float
    message: str
    level: str = "alarm"


@dataclass(frozen=True, eq=False)
class TrendSeries:
    """A break's trend series up to the scan checked (the last), in time order: days,
    widths and their sigmas (mm), the change since its reference with its sigma, and
    the sigma the trend weighs each width by (the change's, which leaves out the
    reference's own error, common to every width)."""

    days: np.ndarray
    width_mm: np.ndarray
    width_sigma_mm: np.ndarray
    change_mm: np.ndarray
    change_sigma_mm: np.ndarray
    trend_sigma_mm: np.ndarray

    @classmethod
    def of_widths(cls, days: np.ndarray, width_mm: np.ndarray, sigma_mm: np.ndarray) -> TrendSeries:
        """The series of raw widths (no change measured): changes since the first width."""
        change_sigma = np.hypot(sigma_mm, sigma_mm[0])
        return cls(days, width_mm, sigma_mm, width_mm - width_mm[0], change_sigma, sigma_mm)


def settled(values: np.ndarray, sigmas: np.ndarray) -> tuple[float, float]:
    """The median of the last three values (the least of fewer) and its sigma: what one
    scan alone cannot move past the threshold."""
    last = values[-3:]
    order = np.argsort(last, kind="stable")
    pick = order[1] if len(last) == 3 else order[0]
    return float(last[pick]), float(sigmas[-3:][pick])


def _tier(thresholds: AlertThresholds, kind: str, exceeds: Any) -> tuple[str, float] | None:
    """The highest tier whose `kind` threshold `exceeds(threshold)`: (level, threshold)."""
    for level, limits in thresholds.tiers():
        limit = getattr(limits, f"{kind}_mm" if kind != "rate" else "rate_mm_per_day")
        if limit is not None and exceeds(limit):
            return level, limit
    return None


def _checks(thresholds: AlertThresholds, kind: str) -> bool:
    field = f"{kind}_mm" if kind != "rate" else "rate_mm_per_day"
    return any(getattr(limits, field) is not None for _, limits in thresholds.tiers())


def crossings(name: str, series: TrendSeries, thresholds: AlertThresholds) -> list[Crossing]:
    """The thresholds a break crosses at its last measurement, each kind at its highest
    tier (alarm before warning); `name` goes into messages."""
    k = thresholds.k_sigma
    found: list[Crossing] = []
    if _checks(thresholds, "width"):
        w, s = settled(series.width_mm, series.width_sigma_mm)
        tier = _tier(thresholds, "width", lambda limit: w - k * s > limit)
        if tier is not None:
            level, limit = tier
            message = (
                f"{name}: width {w:.3f} ± {s:.3f} mm is above {limit:.3f} mm by more than "
                f"{k:g} sigma"
            )
            found.append(Crossing("width", w, s, limit, message, level))
    if _checks(thresholds, "change") and len(series.days) >= 2:
        change, sigma = settled(series.change_mm, series.change_sigma_mm)
        tier = _tier(thresholds, "change", lambda limit: change - k * sigma > limit)
        if tier is not None:
            level, limit = tier
            message = (
                f"{name}: widened {change:+.3f} ± {sigma:.3f} mm since its reference "
                f"measurement, more than {limit:.3f} mm by {k:g} sigma"
            )
            found.append(Crossing("change", change, sigma, limit, message, level))
    if _checks(thresholds, "rate"):
        found.extend(_rate_crossing(name, series, thresholds))
    return found


def _rate_crossing(name: str, series: TrendSeries, thresholds: AlertThresholds) -> list[Crossing]:
    keep = np.ones(len(series.days), dtype=bool)
    if thresholds.rate_window_days is not None:
        keep = series.days >= series.days[-1] - thresholds.rate_window_days
    rate = fit_trend(
        series.days[keep], series.width_mm[keep], series.trend_sigma_mm[keep]
    ).rate_fit()
    lower = rate.rate_lower_bound_mm_per_day()
    spread = rate.rate_uncertainty_mm_per_day()
    value = rate.rate_mm_per_day
    if lower is None or value is None or spread is None:
        return []
    tier = _tier(thresholds, "rate", lambda limit: lower > limit)
    if tier is None:
        return []
    level, limit = tier
    message = (
        f"{name}: growing {value:.4g} ± {spread:.2g} mm/day over {rate.n} "
        f"measurements, 95 % interval above {limit:.4g} mm/day"
    )
    return [Crossing("rate", value, spread, limit, message, level)]


_reference = aliased(Measurement)
# The series of the breaks measured in a scan under a method, up to that scan's time.
_SERIES_UP_TO = (
    select(
        Measurement.break_id,
        ScanRecord.time,
        Measurement.width_median_m,
        Measurement.width_sigma_m,
        Measurement.change_m,
        Measurement.change_sigma_m,
        func.coalesce(BreakLevel.level_m, _reference.width_median_m, Measurement.width_median_m),
        func.coalesce(
            BreakLevel.level_sigma_m, _reference.width_sigma_m, Measurement.width_sigma_m
        ),
    )
    .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
    .outerjoin(_reference, _reference.id == Measurement.reference_id)
    .outerjoin(
        BreakLevel,
        (BreakLevel.break_id == Measurement.break_id) & (BreakLevel.method == Measurement.method),
    )
    .where(
        Measurement.method == bindparam("method"),
        Measurement.break_id.in_(bindparam("break_ids", expanding=True)),
        ScanRecord.time <= bindparam("time", type_=ScanRecord.__table__.c.time.type),
    )
    .order_by(Measurement.break_id, ScanRecord.time, ScanRecord.id)
)


def trend_series(rows: Sequence[Any]) -> dict[int, TrendSeries]:
    """Per break, its TrendSeries from rows of _SERIES_UP_TO (break, time order)."""
    by_break: dict[int, list[Any]] = {}
    for row in rows:
        by_break.setdefault(row[0], []).append(row[1:])
    found = {}
    for break_id, group in by_break.items():
        t0 = group[0][0]
        days = np.array([(r[0] - t0).total_seconds() / 86400.0 for r in group])
        mm = np.array([[np.nan if v is None else v for v in r[1:]] for r in group]) * 1e3
        width, sigma, change, change_sigma, ref_width, ref_sigma = mm.T
        measured = np.isfinite(change)
        if measured.any():
            # Scans whose change could not be measured are left out of the trend.
            days, change, change_sigma = days[measured], change[measured], change_sigma[measured]
            ref_width, ref_sigma = ref_width[measured], ref_sigma[measured]
            width, sigma = ref_width + change, np.hypot(change_sigma, ref_sigma)
            found[break_id] = TrendSeries(days, width, sigma, change, change_sigma, change_sigma)
        else:
            found[break_id] = TrendSeries.of_widths(days, width, sigma)
    return found


def check_alerts(
    store: Store | Session, scan_id: int, thresholds: AlertThresholds
) -> list[AlertRecord]:
    """Check the breaks measured in scan `scan_id`; store and log new and escalated alerts,
    return them (each is a notification to send).

    An open alert of the same break and kind is updated instead; when the scan
    crosses a higher tier than the alert's (a warning's figure now past the
    alarm's), the alert becomes an alarm and is returned again, with
    `escalated_at`. An alarm never goes back to a warning while open. A break's
    figures come from its series under its target's method, up to the scan (a
    scan recorded late, by recovery, is checked on the history up to it); a scan
    that method did not measure raises nothing.
    """
    if not thresholds.any:
        return []
    with use_session(store, write=True) as session:
        target_id, names, figures = _scan_crossings(session, scan_id, thresholds)
        if not names:
            return []
        open_ids = {
            (b, k): (a, level)
            for a, b, k, level in session.execute(
                select(Alert.id, Alert.break_id, Alert.kind, Alert.level).where(
                    Alert.break_id.in_(list(names)), Alert.acknowledged_at.is_(None)
                )
            )
        }
        now = utc_now()
        told: list[int] = []
        for break_id in sorted(figures):
            for c in figures[break_id]:
                told += _record_crossing(
                    session,
                    open_ids.get((break_id, c.kind)),
                    c,
                    (target_id, break_id, scan_id),
                    now,
                )
        return alerts_where(session, Alert.id.in_(told)) if told else []


def _record_crossing(
    session: Session,
    existing: tuple[int, str] | None,
    c: Crossing,
    ids: tuple[int, int, int],
    now: dt.datetime,
) -> list[int]:
    """Store one crossing (of the target, break and scan `ids`): a new alert, an
    escalation or an update; the ids to tell."""
    target_id, break_id, scan_id = ids
    figures: dict[str, Any] = {
        "value": c.value,
        "uncertainty": c.uncertainty,
        "last_scan_id": scan_id,
        "updated_at": now,
    }
    if existing is None:
        alert_id = session.scalar(
            insert(Alert)
            .values(
                target_id=target_id,
                break_id=break_id,
                scan_id=scan_id,
                kind=c.kind,
                level=c.level,
                threshold=c.threshold,
                message=c.message,
                raised_at=now,
                **figures,
            )
            .returning(Alert.id)
        )
        assert alert_id is not None
        log.warning("alert %d raised (%s): %s", alert_id, c.level, c.message)
        return [int(alert_id)]
    alert_id, level = existing
    rank, held = level_rank(c.level), level_rank(level)
    if rank >= held:
        # The message and threshold follow the tier the alert holds.
        figures |= {"threshold": c.threshold, "message": c.message}
    if rank > held:
        figures |= {"level": c.level, "escalated_at": now}
    session.execute(update(Alert).where(Alert.id == alert_id).values(**figures))
    if rank > held:
        log.warning("alert %d escalated (%s -> %s): %s", alert_id, level, c.level, c.message)
        return [alert_id]
    return []


def crossings_in_scan(
    store: Store | Session, scan_id: int, thresholds: AlertThresholds
) -> dict[str, list[Crossing]]:
    """What `check_alerts` finds in a scan, by break name ("target label"), storing nothing."""
    with use_session(store, write=False) as session:
        _, names, figures = _scan_crossings(session, scan_id, thresholds)
    return {names[b]: found for b, found in figures.items()}


def _scan_crossings(
    session: Session, scan_id: int, thresholds: AlertThresholds
) -> tuple[int, dict[int, str], dict[int, list[Crossing]]]:
    """The scan's target id, the name of each break measured in it (by the target's
    method), and their crossings."""
    scan = session.execute(
        select(ScanRecord.time, ScanRecord.target_id, Target.name)
        .join(Target, Target.id == ScanRecord.target_id)
        .where(ScanRecord.id == scan_id)
    ).first()
    if scan is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    scan_time, target_id, target = scan
    coverage = active_methods(session, [target]).get(target)
    if coverage is None:
        return target_id, {}, {}
    names = dict(
        session.execute(
            select(Break.id, Target.name + " " + Break.label)
            .join(Measurement, Measurement.break_id == Break.id)
            .join(Target, Target.id == Break.target_id)
            .where(Measurement.scan_id == scan_id, Measurement.method == coverage.method)
        ).all()
    )
    if not names:
        return target_id, {}, {}
    rows = session.execute(
        _SERIES_UP_TO,
        {"method": coverage.method, "break_ids": sorted(names), "time": scan_time},
    ).all()
    figures = {
        b: crossings(names[b], series, thresholds) for b, series in trend_series(rows).items()
    }
    return target_id, names, figures


def open_alerts(store: Store | Session, *, target: str | None = None) -> list[AlertRecord]:
    """Alerts neither acknowledged nor cleared, newest first (for `crackwatch status`)."""
    condition = Alert.acknowledged_at.is_(None) & Alert.cleared_at.is_(None)
    if target is not None:
        condition = condition & (Target.name == target)
    with use_session(store, write=False) as session:
        return alerts_where(session, condition)


def acknowledge_alert(store: Store | Session, alert_id: int) -> None:
    """Close an alert; the same threshold crossed again later raises a new one."""
    with use_session(store, write=True) as session:
        done = session.execute(
            update(Alert)
            .where(Alert.id == alert_id, Alert.acknowledged_at.is_(None))
            .values(acknowledged_at=utc_now())
        )
        if done.rowcount == 0:  # type: ignore[attr-defined]
            known = session.scalar(select(Alert.id).where(Alert.id == alert_id))
            raise InputError(
                f"alert {alert_id} is already acknowledged"
                if known
                else f"no alert with id {alert_id} in the store"
            )


def notify(alerts: Sequence[AlertRecord], thresholds: AlertThresholds) -> list[threading.Thread]:
    """Run the configured command for each alert, in the background; the threads started."""
    if not thresholds.command:
        return []
    return [run_alert_command(a, thresholds.command, thresholds.command_timeout_s) for a in alerts]


def alert_environment(alert: AlertRecord) -> dict[str, str]:
    """The CRACKWATCH_ALERT_* variables the command gets."""
    record = alert.to_json()
    return {f"CRACKWATCH_ALERT_{k.upper()}": "" if v is None else str(v) for k, v in record.items()}


def run_alert_command(
    alert: AlertRecord, command: Sequence[str], timeout_s: float
) -> threading.Thread:
    """Start `command` for `alert` in a daemon thread and return the thread (never waits)."""
    payload = json.dumps(alert.to_json())
    env = {**os.environ, **alert_environment(alert)}

    def run() -> None:
        try:
            proc = subprocess.Popen(
                list(command),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=env,
                text=True,
                start_new_session=True,
            )
        except OSError as exc:
            log.error("alert %d: command %s cannot start: %s", alert.id, command[0], exc)
            return
        try:
            _, err = proc.communicate(payload, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            # The whole group, so a shell's children do not keep the pipes open.
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            log.error("alert %d: command %s killed after %g s", alert.id, command[0], timeout_s)
            return
        if proc.returncode != 0:
            log.error(
                "alert %d: command %s exited with %d: %s",
                alert.id,
                command[0],
                proc.returncode,
                err.strip()[-500:],
            )
        else:
            log.info("alert %d: command %s done", alert.id, command[0])

    thread = threading.Thread(target=run, name=f"alert-{alert.id}", daemon=True)
    thread.start()
    return thread


def alerts_where(session: Session, condition: Any) -> list[AlertRecord]:
    """The alerts matching `condition` (over alerts, targets, breaks), newest first."""
    rows = session.execute(
        select(
            Alert.id,
            Target.name,
            Break.label,
            Alert.kind,
            Alert.value,
            Alert.uncertainty,
            Alert.threshold,
            Alert.message,
            Alert.scan_id,
            Alert.last_scan_id,
            Alert.raised_at,
            Alert.updated_at,
            Alert.acknowledged_at,
            Alert.level,
            Alert.escalated_at,
            Alert.cleared_at,
            Scanner.name,
        )
        .outerjoin(Break, Break.id == Alert.break_id)
        .outerjoin(Scanner, Scanner.id == Alert.scanner_id)
        .join(Target, Target.id == Alert.target_id)
        .where(condition)
        .order_by(Alert.raised_at.desc(), Alert.id.desc())
    ).all()
    return [AlertRecord(*row) for row in rows]
