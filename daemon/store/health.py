"""Health alerts in the store: a target or its scanner gone wrong, raised once, cleared after.

The conditions, each read from the store alone (so that a restart neither
forgets nor repeats one):

- no_scan (target): its last scan (of any status) is `no_scan_intervals` of its
  intervals old or more; for a target that never delivered one, the time a daemon
  first scheduled it (targets.scheduled_at) is as old. The interval is the one
  the daemon last scheduled it on (targets.interval_s, `set_schedule`), so
  `overdue` gives `crackwatch status` and the dashboard the same answer while the
  daemon is dead, when no stored alert can be raised;
- unreachable (scanner): its last `unreachable_cycles` cycles all failed before a
  scan was kept (the scanner's errors after its retries; idle cycles leave no row);
- few_points (scanner): its newest scan has less than `min_points_share` of the
  median point count of up to USUAL_SCANS scans before it (at least MIN_USUAL):
  fog, an obstruction, a changed window;
- fit_failed (target): its newest scan was kept but could not be measured (the
  reference surface could not be fitted, or no panel found, or it did not register to
  its reference scan);
- moved (scanner): its newest registered scan puts the scanner more than
  `move_tolerance_mm` or `move_tolerance_mrad` from where it stood for the target's
  reference scan (store/registrations.py); a rebase onto that scan ends it.

`update_health` compares the conditions with the target's current health alerts
(those not cleared): a condition that holds with none is raised (level alarm),
one that holds with one updates its value, an alert whose condition has ended is
cleared (`cleared_at`). Acknowledging a health alert hides it from the open ones
but does not end it: the same episode is not raised again.

The `[health]` configuration is parsed here too (`parse_health`).
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import statistics
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, insert, select, update
from sqlalchemy.orm import Session

from crackwatch.daemon.store.alerts import AlertRecord, alerts_where
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import (
    HEALTH_ALERT_KINDS,
    Alert,
    Cycle,
    ScanRecord,
    Target,
    as_utc,
    utc_now,
)
from crackwatch.daemon.store.record import get_or_create
from crackwatch.daemon.store.registrations import latest_registration
from crackwatch.drivers.errors import InputError

log = logging.getLogger(__name__)

USUAL_SCANS = 10
MIN_USUAL = 3
_KEYS = (
    "no_scan_intervals",
    "unreachable_cycles",
    "min_points_share",
    "move_tolerance_mm",
    "move_tolerance_mrad",
)


@dataclass(frozen=True)
class HealthSettings:
    """When a target's health is bad: the `[health]` table."""

    no_scan_intervals: float = 2.0
    unreachable_cycles: int = 3
    min_points_share: float = 0.5
    move_tolerance_mm: float = 2.0
    move_tolerance_mrad: float = 1.0


@dataclass(frozen=True)
class Condition:
    """A health condition that holds now, before it is stored."""

    kind: str
    value: float
    threshold: float
    message: str
    scan_id: int | None = None
    scanner_id: int | None = None


def parse_health(
    raw: Mapping[str, Any], where: str, base: HealthSettings | None = None
) -> HealthSettings:
    """The `[health]` table over `base`; InputError "<where>: health.<key>: problem"."""

    def fail(key: str, problem: str) -> InputError:
        return InputError(f"{where}: health.{key}: {problem}")

    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: health: must be a table ([health])")
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        raise fail(unknown[0], f"unknown key (known: {', '.join(_KEYS)})")
    base = base or HealthSettings()
    values: dict[str, Any] = {}
    for key, lo, hi in (
        ("no_scan_intervals", 1.0, math.inf),
        ("unreachable_cycles", 1.0, math.inf),
        ("min_points_share", 0.0, 1.0),
        ("move_tolerance_mm", 0.0, math.inf),
        ("move_tolerance_mrad", 0.0, math.inf),
    ):
        value = raw.get(key, getattr(base, key))
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail(key, f"must be a number, got {type(value).__name__} {value!r}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise fail(key, f"must be within [{lo:g}, {hi:g}], got {value}")
        values[key] = value
    if values["unreachable_cycles"] != int(values["unreachable_cycles"]):
        raise fail(
            "unreachable_cycles", f"must be a whole number, got {values['unreachable_cycles']}"
        )
    return HealthSettings(
        no_scan_intervals=float(values["no_scan_intervals"]),
        unreachable_cycles=int(values["unreachable_cycles"]),
        min_points_share=float(values["min_points_share"]),
        move_tolerance_mm=float(values["move_tolerance_mm"]),
        move_tolerance_mrad=float(values["move_tolerance_mrad"]),
    )


def set_schedule(
    store: Store | Session,
    target: str,
    interval_s: float,
    no_scan_intervals: float,
    now: dt.datetime | None = None,
) -> None:
    """Record the schedule the daemon runs `target` on (the target is made if new), and
    `now` as when it was first scheduled unless a daemon did so before: a restart does
    not give a target that never delivered a scan its intervals' grace again."""
    now = now or utc_now()
    with use_session(store, write=True) as session:
        target_id = get_or_create(session, Target, target)
        session.execute(
            update(Target)
            .where(Target.id == target_id)
            .values(
                interval_s=interval_s,
                no_scan_intervals=no_scan_intervals,
                scheduled_at=func.coalesce(Target.scheduled_at, as_utc(now, "now")),
            )
        )


@dataclass(frozen=True)
class Overdue:
    """A target whose last scan is `intervals` of its intervals old (>= its threshold);
    for one that never delivered a scan (`scanned` False), `last_scan` is when it was
    first scheduled."""

    target: str
    last_scan: dt.datetime
    interval_s: float
    intervals: float
    threshold: float
    scanned: bool = True

    @property
    def since(self) -> str:
        """Since when, as `status` and the messages say it."""
        when = f"{self.last_scan:%Y-%m-%d %H:%M:%S} UTC"
        return f"last {when}" if self.scanned else f"none ever delivered, scheduled {when}"

    @property
    def message(self) -> str:
        return (
            f"{self.target}: no scan for {self.intervals:.1f} intervals of "
            f"{self.interval_s:g} s ({self.since})"
        )


def overdue(
    store: Store | Session,
    now: dt.datetime | None = None,
    intervals_s: Mapping[str, float] | None = None,
) -> dict[str, Overdue]:
    """The targets with no scan for their `no_scan_intervals` intervals or more, by name.

    The interval is `intervals_s`'s (a configuration given to the reader) or the
    store's (the daemon's last schedule); a target with neither has none, nor has one
    with no scan that no daemon has scheduled.
    """
    now = now or utc_now()
    query = (
        select(
            Target.name,
            Target.interval_s,
            Target.no_scan_intervals,
            func.max(ScanRecord.time),
            Target.scheduled_at,
        )
        .outerjoin(ScanRecord, ScanRecord.target_id == Target.id)
        .group_by(
            Target.id, Target.name, Target.interval_s, Target.no_scan_intervals, Target.scheduled_at
        )
    )
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    found = {}
    for name, stored_interval, threshold, last_scan, scheduled in rows:
        interval = (intervals_s or {}).get(name, stored_interval)
        last = last_scan if last_scan is not None else scheduled
        if interval is None or last is None:
            continue
        last = as_utc(last, "scan time")
        n = (now - last).total_seconds() / interval
        limit = HealthSettings.no_scan_intervals if threshold is None else threshold
        if n >= limit:
            found[name] = Overdue(name, last, interval, n, limit, scanned=last_scan is not None)
    return found


def conditions(
    session: Session, target: str, settings: HealthSettings, now: dt.datetime
) -> list[Condition]:
    """The health conditions that hold for `target` now."""
    found: list[Condition] = []
    late = overdue(session, now).get(target)
    if late is not None:
        found.append(Condition("no_scan", late.intervals, late.threshold, late.message))
    scans = session.execute(
        select(ScanRecord.id, ScanRecord.n_points, ScanRecord.status, ScanRecord.error,
               ScanRecord.scanner_id)
        .join(Target, Target.id == ScanRecord.target_id)
        .where(Target.name == target)
        .order_by(ScanRecord.time.desc(), ScanRecord.id.desc())
        .limit(USUAL_SCANS + 1)
    ).all()  # fmt: skip
    scanner_id = scans[0].scanner_id if scans else None
    streak = _failed_acquisitions(session, target, settings.unreachable_cycles)
    if streak is not None:
        found.append(
            Condition(
                "unreachable",
                settings.unreachable_cycles,
                settings.unreachable_cycles,
                f"{target}: {settings.unreachable_cycles} cycles in a row failed to get a "
                f"scan; the last: {streak}",
                scanner_id=scanner_id,
            )
        )
    if len(scans) >= MIN_USUAL + 1:
        newest, usual = scans[0], statistics.median(s.n_points for s in scans[1:])
        if usual > 0 and newest.n_points < settings.min_points_share * usual:
            share = newest.n_points / usual
            found.append(
                Condition(
                    "few_points",
                    share,
                    settings.min_points_share,
                    f"{target}: scan {newest.id} has {newest.n_points} points, {share:.0%} of "
                    f"the usual {usual:.0f} (median of the {len(scans) - 1} before it): fog, "
                    "an obstruction or a changed window?",
                    scan_id=newest.id,
                    scanner_id=newest.scanner_id,
                )
            )
    moved = _moved(session, target, settings)
    if moved is not None:
        found.append(moved)
    if scans and scans[0].status == "failed":
        found.append(
            Condition(
                "fit_failed",
                1,
                1,
                f"{target}: scan {scans[0].id} could not be measured: {scans[0].error}",
                scan_id=scans[0].id,
                scanner_id=scanner_id,
            )
        )
    return found


def _moved(session: Session, target: str, settings: HealthSettings) -> Condition | None:
    """The scanner moved beyond its tolerance since the target's reference scan."""
    latest = latest_registration(session, target)
    if latest is None:
        return None
    moved_mm, turned_mrad = latest.translation_m * 1e3, latest.rotation_rad * 1e3
    if moved_mm <= settings.move_tolerance_mm and turned_mrad <= settings.move_tolerance_mrad:
        return None
    return Condition(
        "moved",
        moved_mm,
        settings.move_tolerance_mm,
        f"{target}: scanner moved {moved_mm:.1f} mm / {turned_mrad:.1f} mrad since its "
        f"reference scan (scan {latest.scan_id}; tolerance {settings.move_tolerance_mm:g} mm "
        f"/ {settings.move_tolerance_mrad:g} mrad); its scans are registered onto the "
        f"reference, after a deliberate re-installation run `crackwatch target rebase {target}`",
        scan_id=latest.scan_id,
        scanner_id=latest.scanner_id,
    )


def _failed_acquisitions(session: Session, target: str, n: int) -> str | None:
    """The last error when the target's last `n` cycles all failed before keeping a scan."""
    rows = session.execute(
        select(Cycle.state, Cycle.scan_id, Cycle.error)
        .join(Target, Target.id == Cycle.target_id)
        .where(Target.name == target, Cycle.state != "acquiring")
        .order_by(Cycle.started_at.desc(), Cycle.id.desc())
        .limit(n)
    ).all()
    if len(rows) < n or not all(r.state == "failed" and r.scan_id is None for r in rows):
        return None
    return rows[0].error or "no reason recorded"


def update_health(
    store: Store | Session,
    target: str,
    settings: HealthSettings,
    now: dt.datetime | None = None,
) -> tuple[list[AlertRecord], list[AlertRecord]]:
    """Raise, update and clear `target`'s health alerts; (raised, cleared)."""
    now = now or utc_now()
    with use_session(store, write=True) as session:
        target_id = get_or_create(session, Target, target)
        holding = {c.kind: c for c in conditions(session, target, settings, now)}
        current = dict(
            session.execute(
                select(Alert.kind, Alert.id).where(
                    Alert.target_id == target_id,
                    Alert.kind.in_(HEALTH_ALERT_KINDS),
                    Alert.cleared_at.is_(None),
                )
            ).all()
        )
        raised, cleared = [], []
        for kind, c in holding.items():
            figures = {"value": c.value, "message": c.message, "updated_at": now}
            if c.scan_id is not None:
                figures["last_scan_id"] = c.scan_id
            if kind in current:
                session.execute(update(Alert).where(Alert.id == current[kind]).values(**figures))
                continue
            alert_id = session.scalar(
                insert(Alert)
                .values(
                    target_id=target_id,
                    scanner_id=c.scanner_id,
                    scan_id=c.scan_id,
                    kind=kind,
                    level="alarm",
                    uncertainty=0.0,
                    threshold=c.threshold,
                    raised_at=now,
                    **figures,
                )
                .returning(Alert.id)
            )
            assert alert_id is not None
            raised.append(int(alert_id))
            log.warning("health alert %d raised: %s", alert_id, c.message)
        for kind, alert_id in current.items():
            if kind not in holding:
                session.execute(
                    update(Alert).where(Alert.id == alert_id).values(cleared_at=now, updated_at=now)
                )
                cleared.append(alert_id)
                log.info("health alert %d (%s of %s) cleared", alert_id, kind, target)
        found = alerts_where(session, Alert.id.in_(raised + cleared)) if raised or cleared else []
    by_id = {a.id: a for a in found}
    return [by_id[i] for i in raised], [by_id[i] for i in cleared]


def recently_cleared(
    store: Store | Session, since: dt.datetime, targets: list[str] | None = None
) -> list[AlertRecord]:
    """Health alerts cleared since `since`, oldest first (their 'back to normal' messages)."""
    condition = Alert.cleared_at >= since
    if targets is not None:
        condition = condition & Target.name.in_(targets)
    with use_session(store, write=False) as session:
        return list(reversed(alerts_where(session, condition)))
