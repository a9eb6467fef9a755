"""Reprocessing: the kept raw scans measured again with the current measurement method.

`reprocess` takes the scans kept in the state directory (every recorded scan
that was processed or failed, of one target or all, from a time on) that the
current method (`measure.METHOD_VERSION`) has not measured yet, and measures
them again. The rows go in beside the old ones, under the new method; no row
is rewritten or deleted, so the old method's history stays as it was. Each
target is one transaction: all of its new rows or none.

Before anything is measured, every scan file is checked against the store:
present, and with the sha256 recorded when it was kept; a missing or altered
file stops the whole run with the file named, the store untouched. A scan
that the old method measured but the new one cannot is an error too (the
target's new rows would have a hole); one that failed before and fails again
is skipped. No alert is raised for the past: alerts follow the next scans.
Each target is looked at as the daemon does (its region and scanner position,
`views`, from the configuration); without them, the whole scan. Breaks go to the
registered frame with each scan's stored registration; a scan that did not register
is skipped (scans from before registration have none and are taken as they are).

This module is the command's engine; the command line is cli.py.
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import exists, select

from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.pipeline import analyze, sha256_of
from crackwatch.daemon.registered import in_frame
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.measurements import record_measurements
from crackwatch.daemon.store.models import Measurement, ScanRecord, Target, as_utc
from crackwatch.daemon.store.registrations import registered_frame, registration_problem
from crackwatch.daemon.store.summaries import refresh_target
from crackwatch.drivers.errors import CrackwatchError, InputError, StoreError
from crackwatch.drivers.ptx import read_ptx_scans

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KeptScan:
    """A recorded scan to measure again: its id, target, time, file and status."""

    scan_id: int
    target: str
    time: dt.datetime
    path: Path
    sha256: str
    status: str


@dataclass(frozen=True)
class Reprocessed:
    """What reprocessing one target did."""

    target: str
    method: str
    scans: int
    measurements: int
    skipped: int


def kept_scans(
    store: Store, state_dir: Path, *, target: str | None = None, since: dt.datetime | None = None
) -> list[KeptScan]:
    """The scans the current method has not measured, oldest first (by target, time).

    InputError for a target the store does not know.
    """
    with store.session() as session:
        if (
            target is not None
            and session.scalar(select(Target.id).where(Target.name == target)) is None
        ):
            known = ", ".join(session.scalars(select(Target.name).order_by(Target.name))) or "none"
            raise InputError(f"--target {target!r}: no such target in the store (known: {known})")
        query = (
            select(
                ScanRecord.id,
                Target.name,
                ScanRecord.time,
                ScanRecord.path,
                ScanRecord.sha256,
                ScanRecord.status,
            )
            .join(Target, Target.id == ScanRecord.target_id)
            .where(
                ScanRecord.status.in_(("processed", "failed")),
                ~exists().where(
                    Measurement.scan_id == ScanRecord.id, Measurement.method == METHOD_VERSION
                ),
            )
            .order_by(Target.name, ScanRecord.time, ScanRecord.id)
        )
        if target is not None:
            query = query.where(Target.name == target)
        if since is not None:
            query = query.where(ScanRecord.time >= as_utc(since, "--since"))
        rows = session.execute(query).all()
    return [KeptScan(r[0], r[1], r[2], state_dir / r[3], r[4], r[5]) for r in rows]


def verify_files(scans: list[KeptScan]) -> None:
    """StoreError naming the first scan file that is missing or not what was kept."""
    for scan in scans:
        if not scan.path.is_file():
            raise StoreError(
                f"{scan.path}: kept scan {scan.scan_id} of target {scan.target!r} "
                f"({scan.time.isoformat()}) is missing"
            )
        digest = sha256_of(scan.path)
        if digest != scan.sha256:
            raise StoreError(
                f"{scan.path}: kept scan {scan.scan_id} of target {scan.target!r} was altered "
                f"(sha256 {digest}, recorded {scan.sha256})"
            )


def reprocess(
    store: Store,
    state_dir: Path,
    *,
    target: str | None = None,
    since: dt.datetime | None = None,
    alpha: float | str = "auto",
    views: Mapping[str, ScanView] | None = None,
) -> list[Reprocessed]:
    """Measure the kept scans again with the current method; what was done per target.

    `views` gives each target's region and scanner position, by target name.
    """
    scans = kept_scans(store, state_dir, target=target, since=since)
    verify_files(scans)
    by_target: dict[str, list[KeptScan]] = {}
    for scan in scans:
        by_target.setdefault(scan.target, []).append(scan)
    return [
        _reprocess_target(store, name, group, alpha, (views or {}).get(name))
        for name, group in by_target.items()
    ]


def _reprocess_target(
    store: Store, target: str, scans: list[KeptScan], alpha: float | str, view: ScanView | None
) -> Reprocessed:
    """One target's scans measured (outside any transaction), then recorded in one."""
    measured: list[tuple[KeptScan, list[MeasuredBreak]]] = []
    skipped = 0
    for scan in scans:
        if registration_problem(store, scan.scan_id) is not None:
            # It did not register: its breaks are not compared, by this method either.
            skipped += 1
            continue
        try:
            result = analyze(read_ptx_scans(scan.path)[0], alpha, view=view)
        except CrackwatchError as exc:
            if scan.status == "failed":
                skipped += 1
                log.info("scan %d of %s fails again: %s", scan.scan_id, target, exc)
                continue
            raise InputError(
                f"{scan.path}: scan {scan.scan_id} of target {target!r} cannot be measured by "
                f"method {METHOD_VERSION} ({exc}); nothing of {target!r} was reprocessed"
            ) from exc
        frame = registered_frame(store, scan.scan_id)
        breaks = result.measurement.breaks
        measured.append((scan, list(breaks if frame is None else in_frame(breaks, frame))))
    rows = 0
    with store.session(write=True) as session:
        for scan, breaks in measured:
            record_measurements(session, scan.scan_id, breaks, method=METHOD_VERSION)
            rows += len(breaks)
        refresh_target(session, target, METHOD_VERSION)
    log.info("target %s: %d scans measured by method %s", target, len(measured), METHOD_VERSION)
    return Reprocessed(target, METHOD_VERSION, len(measured), rows, skipped)
