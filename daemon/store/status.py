"""The status of each target, from the store: scan counts by state, last scan, breaks, alerts.

The open alerts themselves are `alerts.open_alerts`.

Read-only; works while the daemon writes (WAL readers do not wait).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Select, case, func, select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import (
    Alert,
    Break,
    ScanRecord,
    Target,
    TargetScanCount,
    as_utc,
)


def status(store: Store | Session) -> list[dict[str, Any]]:
    """One dict per target.

    Keys: interval_s and no_scan_intervals (the schedule a daemon last ran it
    on; None before), scheduled_at (when a daemon first scheduled it), scans,
    processed, failed, kept, last_scan, breaks (active ones),
    merged_breaks, open_alerts, last_error; method (the measurement method
    history and alerts read, methods.py; None before any measurement),
    method_scans (the scans it measured) and measured_scans (by any method).
    """

    query = _status_query()
    with use_session(store, write=False) as session:
        rows = session.execute(query).mappings().all()
        last_errors = dict(
            session.execute(
                select(ScanRecord.target_id, ScanRecord.error)
                .where(ScanRecord.status == "failed")
                .order_by(ScanRecord.time)
            ).all()
        )
        methods = active_methods(session)
    return [
        {
            "target": r["name"],
            "interval_s": r["interval_s"],
            "no_scan_intervals": r["no_scan_intervals"],
            "scheduled_at": None if r["scheduled_at"] is None else str(r["scheduled_at"]),
            "scans": r["scans"] or 0,
            "processed": r["processed"] or 0,
            "failed": r["failed"] or 0,
            "kept": r["kept"] or 0,
            "last_scan": None if r["last_scan"] is None else str(r["last_scan"]),
            "breaks": r["breaks"] or 0,
            "merged_breaks": r["merged_breaks"] or 0,
            "open_alerts": r["open_alerts"] or 0,
            "last_error": last_errors.get(r["id"]),
            "method": None if r["name"] not in methods else methods[r["name"]].method,
            "method_scans": 0 if r["name"] not in methods else methods[r["name"]].scans,
            "measured_scans": 0 if r["name"] not in methods else methods[r["name"]].measured_scans,
        }
        for r in rows
    ]


def _status_query() -> Select[Any]:
    """Per target (by name): its scans counted by status and its latest, its active and
    merged breaks, its open alerts."""

    def count(state: str) -> Any:
        counted = TargetScanCount.scans
        return func.sum(case((TargetScanCount.status == state, counted), else_=0))

    # The counts the scans' triggers keep (scancounts.py), a row a target and status.
    scans = (
        select(
            TargetScanCount.target_id,
            func.sum(TargetScanCount.scans).label("scans"),
            count("processed").label("processed"),
            count("failed").label("failed"),
            count("kept").label("kept"),
        )
        .group_by(TargetScanCount.target_id)
        .subquery()
    )
    # The latest: one seek down the scans' (target_id, time) unique index a target.
    last_scan = (
        select(func.max(ScanRecord.time))
        .where(ScanRecord.target_id == Target.id)
        .correlate(Target)
        .scalar_subquery()
        .label("last_scan")
    )
    breaks = (
        select(
            Break.target_id,
            func.sum(case((Break.status == "active", 1), else_=0)).label("breaks"),
            func.sum(case((Break.status == "merged", 1), else_=0)).label("merged_breaks"),
        )
        .group_by(Break.target_id)
        .subquery()
    )
    alerts = (
        select(Alert.target_id, func.count(Alert.id).label("open_alerts"))
        .where(Alert.acknowledged_at.is_(None), Alert.cleared_at.is_(None))
        .group_by(Alert.target_id)
        .subquery()
    )
    return (
        select(
            Target.id,
            Target.name,
            Target.interval_s,
            Target.no_scan_intervals,
            Target.scheduled_at,
            scans.c.scans,
            scans.c.processed,
            scans.c.failed,
            scans.c.kept,
            last_scan,
            breaks.c.breaks,
            breaks.c.merged_breaks,
            alerts.c.open_alerts,
        )
        .outerjoin(scans, scans.c.target_id == Target.id)
        .outerjoin(breaks, breaks.c.target_id == Target.id)
        .outerjoin(alerts, alerts.c.target_id == Target.id)
        .order_by(Target.name)
    )


def last_scan_times(store: Store | Session) -> dict[str, dt.datetime]:
    """The time of each target's latest recorded scan (any status), UTC."""
    query = (
        select(Target.name, func.max(ScanRecord.time))
        .join(ScanRecord, ScanRecord.target_id == Target.id)
        .group_by(Target.name)
    )
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    return {name: as_utc(t, "scan time") for name, t in rows if t is not None}
