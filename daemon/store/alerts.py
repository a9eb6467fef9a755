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
from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import (
    Alert,
    Break,
    Measurement,
    ScanRecord,
    Target,
    utc_now,
)
from crackwatch.daemon.store.trends import fit_trend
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
    """
    k = thresholds.k_sigma
    w, s = float(width_mm[-1]), float(sigma_mm[-1])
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
    if thresholds.change_mm is not None and len(width_mm) >= 2:
        change = w - float(width_mm[0])
        sigma = math.hypot(s, float(sigma_mm[0]))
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
    if thresholds.rate_mm_per_day is not None:
        keep = np.ones(len(days), dtype=bool)
        if thresholds.rate_window_days is not None:
            keep = days >= days[-1] - thresholds.rate_window_days
        trend = fit_trend(days[keep], width_mm[keep], sigma_mm[keep])
        lower = trend.rate_lower_bound_mm_per_day()
        spread = trend.rate_uncertainty_mm_per_day()
        rate = trend.rate_mm_per_day
        if (
            lower is not None
            and rate is not None
            and spread is not None
            and (lower > thresholds.rate_mm_per_day)
        ):
            found.append(
                Crossing(
                    "rate",
                    rate,
                    spread,
                    thresholds.rate_mm_per_day,
                    f"{name}: growing {rate:.4g} ± {spread:.2g} mm/day over {trend.n} "
                    f"measurements, 95 % interval above {thresholds.rate_mm_per_day:.4g} mm/day",
                )
            )
    return found


def check_alerts(
    store: Store | Session, scan_id: int, thresholds: AlertThresholds
) -> list[AlertRecord]:
    """Check the breaks measured in scan `scan_id`; store and log new alerts, return them.

    An open alert of the same break and kind is updated instead (not returned).
    One SELECT reads the measurements of the scan's breaks up to its time.
    """
    if not thresholds.any:
        return []
    with use_session(store, write=True) as session:
        scan = session.execute(
            select(ScanRecord.time, ScanRecord.target_id).where(ScanRecord.id == scan_id)
        ).first()
        if scan is None:
            raise InputError(f"no scan with id {scan_id} in the store")
        scan_time, target_id = scan
        in_scan = select(Measurement.break_id).where(Measurement.scan_id == scan_id)
        rows = session.execute(
            select(
                Measurement.break_id,
                ScanRecord.time,
                Measurement.width_median_m,
                Measurement.width_sigma_m,
            )
            .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
            .where(Measurement.break_id.in_(in_scan), ScanRecord.time <= scan_time)
            .order_by(Measurement.break_id, ScanRecord.time, ScanRecord.id)
        ).all()
        if not rows:
            return []
        names = dict(
            session.execute(
                select(Break.id, Target.name + " " + Break.label)
                .join(Target, Target.id == Break.target_id)
                .where(Break.id.in_(in_scan))
            ).all()
        )
        open_ids = {
            (b, k): a
            for a, b, k in session.execute(
                select(Alert.id, Alert.break_id, Alert.kind).where(
                    Alert.break_id.in_(in_scan), Alert.acknowledged_at.is_(None)
                )
            )
        }
        break_ids = np.array([r[0] for r in rows])
        t0 = rows[0][1]
        days = np.array([(r[1] - t0).total_seconds() / 86400.0 for r in rows])
        width = np.array([r[2] for r in rows]) * 1e3
        sigma = np.array([r[3] for r in rows]) * 1e3
        starts = np.flatnonzero(np.r_[True, break_ids[1:] != break_ids[:-1]])
        ends = np.r_[starts[1:], len(rows)]

        now = utc_now()
        raised: list[int] = []
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            break_id = int(break_ids[a])
            for c in crossings(names[break_id], days[a:b], width[a:b], sigma[a:b], thresholds):
                figures = {
                    "value": c.value,
                    "uncertainty": c.uncertainty,
                    "threshold": c.threshold,
                    "message": c.message,
                    "last_scan_id": scan_id,
                    "updated_at": now,
                }
                existing = open_ids.get((break_id, c.kind))
                if existing is not None:
                    session.execute(update(Alert).where(Alert.id == existing).values(**figures))
                    continue
                alert_id = session.scalar(
                    insert(Alert)
                    .values(
                        target_id=target_id,
                        break_id=break_id,
                        scan_id=scan_id,
                        kind=c.kind,
                        raised_at=now,
                        **figures,
                    )
                    .returning(Alert.id)
                )
                assert alert_id is not None
                raised.append(int(alert_id))
                log.warning("alert %d raised: %s", alert_id, c.message)
        return _alerts(session, Alert.id.in_(raised)) if raised else []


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
