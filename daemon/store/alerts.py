"""Alerts: thresholds on a break's width, growth rate and change, beyond the uncertainty.

A threshold fires only when the figure exceeds it by more than its
measurement uncertainty allows, so scan-to-scan noise never raises an alert.
With k = `k_sigma` (default 2) and the break's measurements up to the scan:

- width:  w - k * sigma_w > width_mm, for the width w measured in the scan;
- change: (w - w_first) - k * sqrt(sigma_w^2 + sigma_first^2) > change_mm,
  against the break's first measurement (its baseline);
- rate:   the lower end of the 95 % confidence interval of the least-squares
  growth rate, rate - t(0.975, n - 2) * max(se, sigma_rate) > rate_mm_per_day,
  with at least three measurements (trends.py; optionally only those of the
  last `rate_window_days`).

The check costs the same after a year as after a day: the width and change
need the scan's and the break's first measurement (index lookups), the rate
the running fit sums kept on the break row (trends.FitSums), or, with a
window, only the measurements inside it (times `>= scan time - window`).
`crossings` on the break's arrays is the reference computation.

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
import math
import os
import shlex
import signal
import subprocess
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Select, bindparam, insert, select, update
from sqlalchemy.orm import Session, aliased

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import (
    Alert,
    Break,
    Measurement,
    ScanRecord,
    Target,
    utc_now,
)
from crackwatch.daemon.store.record import FIT_SUMS
from crackwatch.daemon.store.trends import FitSums, RateFit, fit_trend
from crackwatch.drivers.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_K_SIGMA = 2.0
DEFAULT_COMMAND_TIMEOUT_S = 30.0
_KEYS = (
    "width_mm",
    "rate_mm_per_day",
    "change_mm",
    "k_sigma",
    "rate_window_days",
    "command",
    "command_timeout_s",
)


@dataclass(frozen=True)
class AlertThresholds:
    """The `[alerts]` configuration; a threshold left None is not checked."""

    width_mm: float | None = None
    rate_mm_per_day: float | None = None
    change_mm: float | None = None
    k_sigma: float = DEFAULT_K_SIGMA
    rate_window_days: float | None = None
    command: tuple[str, ...] = ()
    command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S

    @property
    def any(self) -> bool:
        return any(v is not None for v in (self.width_mm, self.rate_mm_per_day, self.change_mm))


@dataclass(frozen=True)
class AlertRecord:
    """An alert as stored; `value`, `uncertainty`, `threshold` in mm or mm/day."""

    id: int
    target: str
    break_label: str
    kind: str
    value: float
    uncertainty: float
    threshold: float
    message: str
    scan_id: int
    last_scan_id: int
    raised_at: dt.datetime
    updated_at: dt.datetime
    acknowledged_at: dt.datetime | None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "target": self.target,
            "break": self.break_label,
            "kind": self.kind,
            "value": self.value,
            "uncertainty": self.uncertainty,
            "threshold": self.threshold,
            "unit": "mm/day" if self.kind == "rate" else "mm",
            "message": self.message,
            "scan": self.scan_id,
            "last_scan": self.last_scan_id,
            "raised_at": self.raised_at.isoformat(),
            "updated_at": self.updated_at.isoformat(),
            "acknowledged_at": None
            if self.acknowledged_at is None
            else self.acknowledged_at.isoformat(),
        }


@dataclass(frozen=True)
class Crossing:
    """A threshold crossed beyond the uncertainty, before it is stored."""

    kind: str
    value: float
    uncertainty: float
    threshold: float
    message: str


def parse_alert_thresholds(raw: Mapping[str, Any], where: str) -> AlertThresholds:
    """The `[alerts]` table of the configuration; InputError "<where>: alerts.<key>: problem"."""

    def fail(key: str, problem: str) -> InputError:
        return InputError(f"{where}: alerts.{key}: {problem}")

    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: alerts: must be a table ([alerts])")
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        raise fail(unknown[0], f"unknown key (known: {', '.join(_KEYS)})")

    def number(key: str, *, positive: bool) -> float | None:
        value = raw.get(key)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            raise fail(key, f"must be {'positive' if positive else 'zero or more'}, got {value}")
        return float(value)

    command: Any = raw.get("command", ())
    if isinstance(command, str):
        try:
            command = shlex.split(command)
        except ValueError as exc:
            raise fail("command", f"cannot be split into arguments ({exc})") from None
    if not isinstance(command, list | tuple) or not all(isinstance(c, str) for c in command):
        raise fail("command", "must be a string or an array of strings")
    if "command" in raw and not command:
        raise fail("command", "must not be empty")
    k_sigma = number("k_sigma", positive=False)
    timeout = number("command_timeout_s", positive=True)
    return AlertThresholds(
        width_mm=number("width_mm", positive=True),
        rate_mm_per_day=number("rate_mm_per_day", positive=False),
        change_mm=number("change_mm", positive=False),
        k_sigma=DEFAULT_K_SIGMA if k_sigma is None else k_sigma,
        rate_window_days=number("rate_window_days", positive=True),
        command=tuple(command),
        command_timeout_s=DEFAULT_COMMAND_TIMEOUT_S if timeout is None else timeout,
    )


def crossings(
    name: str,
    days: np.ndarray,
    width_mm: np.ndarray,
    sigma_mm: np.ndarray,
    thresholds: AlertThresholds,
) -> list[Crossing]:
    """The thresholds a break crosses at its last measurement (arrays in time order).

    `days`, `width_mm`, `sigma_mm` are the break's measurements up to and
    including the one checked, which is the last; `name` goes into messages.
    This is the reference that `check_alerts` follows without the arrays.
    """
    rate = None
    if thresholds.rate_mm_per_day is not None:
        keep = np.ones(len(days), dtype=bool)
        if thresholds.rate_window_days is not None:
            keep = days >= days[-1] - thresholds.rate_window_days
        rate = fit_trend(days[keep], width_mm[keep], sigma_mm[keep]).rate_fit()
    return figure_crossings(
        name,
        len(width_mm),
        (float(width_mm[-1]), float(sigma_mm[-1])),
        (float(width_mm[0]), float(sigma_mm[0])),
        rate,
        thresholds,
    )


def figure_crossings(
    name: str,
    n: int,
    last: tuple[float, float],
    first: tuple[float, float],
    rate: RateFit | None,
    thresholds: AlertThresholds,
) -> list[Crossing]:
    """The thresholds crossed, from a break's figures rather than its series.

    `n` measurements so far, the (width, sigma) in mm of the last (the one
    checked) and of the first, and the rate fit (needed when a rate threshold
    is set) over the measurements the rate threshold looks at.
    """
    k = thresholds.k_sigma
    w, s = last
    found: list[Crossing] = []
    if thresholds.width_mm is not None and w - k * s > thresholds.width_mm:
        found.append(
            Crossing(
                "width",
                w,
                s,
                thresholds.width_mm,
                f"{name}: width {w:.3f} ± {s:.3f} mm is above {thresholds.width_mm:.3f} mm "
                f"by more than {k:g} sigma",
            )
        )
    if thresholds.change_mm is not None and n >= 2:
        change = w - first[0]
        sigma = math.hypot(s, first[1])
        if change - k * sigma > thresholds.change_mm:
            found.append(
                Crossing(
                    "change",
                    change,
                    sigma,
                    thresholds.change_mm,
                    f"{name}: widened {change:+.3f} ± {sigma:.3f} mm since its first "
                    f"measurement, more than {thresholds.change_mm:.3f} mm by {k:g} sigma",
                )
            )
    if thresholds.rate_mm_per_day is not None and rate is not None:
        lower = rate.rate_lower_bound_mm_per_day()
        spread = rate.rate_uncertainty_mm_per_day()
        value = rate.rate_mm_per_day
        if (
            lower is not None
            and value is not None
            and spread is not None
            and (lower > thresholds.rate_mm_per_day)
        ):
            found.append(
                Crossing(
                    "rate",
                    value,
                    spread,
                    thresholds.rate_mm_per_day,
                    f"{name}: growing {value:.4g} ± {spread:.2g} mm/day over {rate.n} "
                    f"measurements, 95 % interval above {thresholds.rate_mm_per_day:.4g} mm/day",
                )
            )
    return found


_first_scan = aliased(ScanRecord)
_first = aliased(Measurement)
# Each break measured in the scan: its name, its running fit sums, the scan's
# measurement and its first one (the scan at its first_seen), by index lookups.
_BREAKS_IN_SCAN = (
    select(
        Break.id,
        Target.name + " " + Break.label,
        Break.last_seen,
        Break.fit_n,
        *(Break.__table__.c[f"fit_{n}"] for n in FIT_SUMS),
        Measurement.width_median_m,
        Measurement.width_sigma_m,
        _first.width_median_m,
        _first.width_sigma_m,
    )
    .join(Break, Break.id == Measurement.break_id)
    .join(Target, Target.id == Break.target_id)
    .outerjoin(
        _first_scan,
        (_first_scan.target_id == Break.target_id) & (_first_scan.time == Break.first_seen),
    )
    .outerjoin(_first, (_first.break_id == Break.id) & (_first.scan_id == _first_scan.id))
    .where(Measurement.scan_id == bindparam("scan_id"))
    .order_by(Break.id)
)


def check_alerts(
    store: Store | Session, scan_id: int, thresholds: AlertThresholds
) -> list[AlertRecord]:
    """Check the breaks measured in scan `scan_id`; store and log new alerts, return them.

    An open alert of the same break and kind is updated instead (not returned).
    The cost does not grow with the history: a break's figures come from its
    row (running fit sums), the scan's measurement and its first one; a rate
    window reads only the measurements inside it. A scan older than a break's
    latest measurement (recovery) is checked on that break's history up to it.
    """
    if not thresholds.any:
        return []
    with use_session(store, write=True) as session:
        target_id, names, figures = _scan_crossings(session, scan_id, thresholds)
        if not names:
            return []
        open_ids = {
            (b, k): a
            for a, b, k in session.execute(
                select(Alert.id, Alert.break_id, Alert.kind).where(
                    Alert.break_id.in_(list(names)), Alert.acknowledged_at.is_(None)
                )
            )
        }

        now = utc_now()
        raised: list[int] = []
        for break_id in sorted(figures):
            for c in figures[break_id]:
                figures_of = {
                    "value": c.value,
                    "uncertainty": c.uncertainty,
                    "threshold": c.threshold,
                    "message": c.message,
                    "last_scan_id": scan_id,
                    "updated_at": now,
                }
                existing = open_ids.get((break_id, c.kind))
                if existing is not None:
                    session.execute(update(Alert).where(Alert.id == existing).values(**figures_of))
                    continue
                alert_id = session.scalar(
                    insert(Alert)
                    .values(
                        target_id=target_id,
                        break_id=break_id,
                        scan_id=scan_id,
                        kind=c.kind,
                        raised_at=now,
                        **figures_of,
                    )
                    .returning(Alert.id)
                )
                assert alert_id is not None
                raised.append(int(alert_id))
                log.warning("alert %d raised: %s", alert_id, c.message)
        return _alerts(session, Alert.id.in_(raised)) if raised else []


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
    """The scan's target id, the name of each break measured in it, and their crossings."""
    scan = session.execute(
        select(ScanRecord.time, ScanRecord.target_id).where(ScanRecord.id == scan_id)
    ).first()
    if scan is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    scan_time, target_id = scan
    rows = session.execute(_BREAKS_IN_SCAN, {"scan_id": scan_id}).all()
    names = {r[0]: r[1] for r in rows}
    fast = [r for r in rows if r[2] <= scan_time and r[3] > 0 and r[-2] is not None]
    figures = _figures_from_rows(session, fast, scan_time, target_id, thresholds)
    slow = [r[0] for r in rows if r[0] not in figures]
    figures |= _figures_from_history(session, slow, names, scan_time, thresholds)
    return target_id, names, figures


def _figures_from_rows(
    session: Session,
    rows: Sequence[Any],
    scan_time: dt.datetime,
    target_id: int,
    thresholds: AlertThresholds,
) -> dict[int, list[Crossing]]:
    """Crossings of the breaks whose row covers exactly their history up to the scan."""
    if not rows:
        return {}
    rates: dict[int, RateFit] = {}
    if thresholds.rate_mm_per_day is not None:
        if thresholds.rate_window_days is None:
            rates = {r[0]: FitSums(r[3], *r[4 : 4 + len(FIT_SUMS)]).rate() for r in rows}
        else:
            since = scan_time - dt.timedelta(days=thresholds.rate_window_days)
            window = session.execute(
                _measurements_up_to(scan_time, [r[0] for r in rows]).where(
                    ScanRecord.target_id == target_id, ScanRecord.time >= since
                )
            ).all()
            rates = {b: fit_trend(*series).rate_fit() for b, series in _series(window).items()}
    return {
        r[0]: figure_crossings(
            r[1],
            r[3],
            (r[-4] * 1e3, r[-3] * 1e3),
            (r[-2] * 1e3, r[-1] * 1e3),
            rates.get(r[0]),
            thresholds,
        )
        for r in rows
    }


def _figures_from_history(
    session: Session,
    break_ids: Sequence[int],
    names: Mapping[int, str],
    scan_time: dt.datetime,
    thresholds: AlertThresholds,
) -> dict[int, list[Crossing]]:
    """Crossings of the breaks with measurements after the scan, from their series up to it."""
    if not break_ids:
        return {}
    rows = session.execute(_measurements_up_to(scan_time, break_ids)).all()
    return {
        b: crossings(names[b], days, width, sigma, thresholds)
        for b, (days, width, sigma) in _series(rows).items()
    }


def _measurements_up_to(scan_time: dt.datetime, break_ids: Sequence[int]) -> Select[Any]:
    return (
        select(
            Measurement.break_id,
            ScanRecord.time,
            Measurement.width_median_m,
            Measurement.width_sigma_m,
        )
        .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        .where(Measurement.break_id.in_(list(break_ids)), ScanRecord.time <= scan_time)
        .order_by(Measurement.break_id, ScanRecord.time, ScanRecord.id)
    )


def _series(rows: Sequence[Any]) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per break, (days since its first row, width mm, sigma mm) of rows in break, time order."""
    if not rows:
        return {}
    break_ids = np.array([r[0] for r in rows])
    t0 = rows[0][1]
    days = np.array([(r[1] - t0).total_seconds() / 86400.0 for r in rows])
    width = np.array([r[2] for r in rows]) * 1e3
    sigma = np.array([r[3] for r in rows]) * 1e3
    starts = np.flatnonzero(np.r_[True, break_ids[1:] != break_ids[:-1]])
    ends = np.r_[starts[1:], len(rows)]
    return {
        int(break_ids[a]): (days[a:b], width[a:b], sigma[a:b])
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True)
    }


def open_alerts(store: Store | Session, *, target: str | None = None) -> list[AlertRecord]:
    """Alerts not acknowledged yet, newest first (for `crackwatch status`)."""
    condition = Alert.acknowledged_at.is_(None)
    if target is not None:
        condition = condition & (Target.name == target)
    with use_session(store, write=False) as session:
        return _alerts(session, condition)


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


def _alerts(session: Session, condition: Any) -> list[AlertRecord]:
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
        )
        .join(Break, Break.id == Alert.break_id)
        .join(Target, Target.id == Alert.target_id)
        .where(condition)
        .order_by(Alert.raised_at.desc(), Alert.id.desc())
    ).all()
    return [AlertRecord(*row) for row in rows]
