"""Writing to the store: kept scans, their processing state and reconstruction.

A monitoring cycle records its raw scan as soon as the file is kept
(`record_scan`, idempotent per target and scan time so a restarted daemon
never records a cycle twice), then either its measurements
(`record_measurements`, measurements.py, which also names the breaks and
marks the scan processed, in one transaction) or a failure (`mark_scan`).
`record_reconstruction` keeps what the alpha shape was. `scans_to_process`
lists the scans a crash left kept but unprocessed.

The scan's insert is a Core statement compiled once and run on the driver's
cursor (driver.py): it runs once a scan for years; benchmarks/bench_store.py
compares recording with a raw sqlite3 executemany that leaves the same rows.

This module does not read history (history.py) nor check alerts (alerts.py).
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy import Connection, bindparam, exists, insert, literal, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_connection, use_session
from crackwatch.daemon.store.driver import bind_value, driver_execute
from crackwatch.daemon.store.measurements import record_measurements
from crackwatch.daemon.store.models import (
    SCAN_STATUSES,
    Break,
    Measurement,
    Reconstruction,
    Scanner,
    ScanRecord,
    Target,
    as_utc,
    utc_now,
)
from crackwatch.drivers.errors import InputError

__all__ = [
    "mark_scan",
    "record_measurements",
    "record_reconstruction",
    "record_scan",
    "scan_labels",
    "scan_status",
    "scans_to_process",
]

_scans = ScanRecord.__table__
# Statements built once: a year of hourly scans runs them tens of thousands of times.
_TIME = bindparam("time", type_=_scans.c.time.type)
# The target's id, and the scan it already has at that time if any.
_TARGET_AND_SCAN = (
    select(Target.id, ScanRecord.id, ScanRecord.sha256)
    .select_from(Target)
    .outerjoin(ScanRecord, (ScanRecord.target_id == Target.id) & (ScanRecord.time == _TIME))
    .where(Target.name == bindparam("target"))
)
# The common case in one statement: the target exists and has no scan at that time.
_INSERT_NEW_SCAN = (
    insert(ScanRecord)
    .from_select(
        [
            "target_id",
            "scanner_id",
            "time",
            "path",
            "sha256",
            "n_points",
            "step_rad",
            "settings",
            "status",
        ],
        select(
            Target.id,
            bindparam("scanner_id", type_=_scans.c.scanner_id.type),
            _TIME,
            bindparam("path", type_=_scans.c.path.type),
            bindparam("sha256", type_=_scans.c.sha256.type),
            bindparam("n_points", type_=_scans.c.n_points.type),
            bindparam("step_rad", type_=_scans.c.step_rad.type),
            bindparam("settings", type_=_scans.c.settings.type),
            literal("kept", type_=_scans.c.status.type),
        ).where(
            Target.name == bindparam("target"),
            ~exists().where(ScanRecord.target_id == Target.id, ScanRecord.time == _TIME),
        ),
    )
    .returning(ScanRecord.id)
)
_INSERT_SCAN = (
    insert(ScanRecord)
    .values(
        target_id=bindparam("target_id"),
        scanner_id=bindparam("scanner_id"),
        time=_TIME,
        path=bindparam("path"),
        sha256=bindparam("sha256"),
        n_points=bindparam("n_points"),
        step_rad=bindparam("step_rad"),
        settings=bindparam("settings", type_=_scans.c.settings.type),
        status="kept",
    )
    .returning(ScanRecord.id)
)
_SCAN_ROW = select(ScanRecord.target_id, ScanRecord.time).where(
    ScanRecord.id == bindparam("scan_id")
)


@dataclass(frozen=True)
class KeptScan:
    """A raw scan kept in the state directory, as the store records it.

    Attributes:
        target: the target's name.
        time: when the scan was taken (timezone-aware).
        path: the scan file, relative to the state directory.
        sha256: the file's content digest.
        n_points: the scan's points.
        step_rad: its angular step (None: unknown).
        scanner: the scanner's identification line (None: unknown).
        settings: ScanSettings.to_json() of the scan, kept as JSON.
    """

    target: str
    time: dt.datetime
    path: str
    sha256: str
    n_points: int
    step_rad: float | None
    scanner: str | None = None
    settings: Mapping[str, Any] | None = None


def record_scan(store: Store | Session, kept: KeptScan) -> int:
    """Record a kept raw scan (status "kept") and return its id.

    The target, and the scanner if given, are created on first use. Recording the
    same (target, time) again returns the existing id; a different file content for
    that pair is refused.
    """
    target, path, sha256, scanner = kept.target, kept.path, kept.sha256, kept.scanner
    n_points, step_rad, settings = kept.n_points, kept.step_rad, kept.settings
    if not target:
        raise InputError("target name must not be empty")
    time = as_utc(kept.time, f"scan time of target {target!r}")
    values = {
        "time": time,
        "path": path,
        "sha256": sha256,
        "n_points": n_points,
        "step_rad": step_rad,
        "settings": None if settings is None else dict(settings),
    }
    with use_connection(store, write=True) as conn:
        values["scanner_id"] = None if scanner is None else get_or_create(conn, Scanner, scanner)
        # The binds the driver does not take as they are, converted here, and the
        # column default SQLAlchemy would have filled in.
        driver_values = values | {
            "target": target,
            "time": bind_value(conn, _scans.c.time, time),
            "settings": bind_value(conn, _scans.c.settings, values["settings"]),
            "created_at": bind_value(conn, _scans.c.created_at, utc_now()),
        }
        # All fetched, so the statement is done before the next one.
        inserted = driver_execute(conn, _INSERT_NEW_SCAN, driver_values).fetchall()
        if inserted:
            return int(inserted[0][0])
        # A new target, or a scan recorded before (a restarted daemon).
        found = conn.execute(_TARGET_AND_SCAN, {"target": target, "time": time}).first()
        if found is not None and found[1] is not None:
            if found[2] != sha256:
                raise InputError(
                    f"target {target!r} already has scan {found[1]} at {time.isoformat()} "
                    f"with sha256 {found[2]}, not {sha256}"
                )
            return int(found[1])
        target_id = get_or_create(conn, Target, target)
        scan_id = conn.scalar(_INSERT_SCAN, {"target_id": target_id, **values})
        assert scan_id is not None
        return int(scan_id)


def mark_scan(
    store: Store | Session,
    scan_id: int,
    status: str,
    *,
    error: str | None = None,
    alpha: float | None = None,
) -> None:
    """Set a scan's status; `error` replaces the previous one.

    `alpha` (metres), when given, is recorded as the scan's reconstruction
    (`record_reconstruction` keeps the rest of it).
    """
    if status not in SCAN_STATUSES:
        raise InputError(f"scan status must be one of {', '.join(SCAN_STATUSES)}, got {status!r}")
    with use_session(store, write=True) as session:
        _scan_row(session, scan_id)
        session.execute(
            update(ScanRecord).where(ScanRecord.id == scan_id).values(status=status, error=error)
        )
        if alpha is not None:
            record_reconstruction(session, scan_id, ScanReconstruction(alpha))


@dataclass(frozen=True)
class ScanReconstruction:
    """A scan's reconstruction as the store records it: its alpha (metres) and what is
    known of the rest (None: not recorded, or kept as recorded before).

    Attributes:
        alpha_m: the alpha-shape radius.
        n_points, n_vertices, n_faces: the cloud's points, the mesh's vertices and faces.
        seconds: the stages' wall times by name.
        mesh_path: the mesh file, relative to the state directory.
    """

    alpha_m: float
    n_points: int | None = None
    n_vertices: int | None = None
    n_faces: int | None = None
    seconds: Mapping[str, float] | None = None
    mesh_path: str | None = None


def record_reconstruction(
    store: Store | Session, scan_id: int, reconstruction: ScanReconstruction
) -> None:
    """Record (or replace) the reconstruction of a scan."""
    alpha_m, seconds = reconstruction.alpha_m, reconstruction.seconds
    if not (math.isfinite(alpha_m) and alpha_m > 0):
        raise InputError(
            f"scan {scan_id}: alpha must be a positive radius in metres, got {alpha_m}"
        )
    values = {
        "alpha_m": float(alpha_m),
        "n_points": reconstruction.n_points,
        "n_vertices": reconstruction.n_vertices,
        "n_faces": reconstruction.n_faces,
        "seconds": None if seconds is None else {k: float(v) for k, v in seconds.items()},
        "mesh_path": reconstruction.mesh_path,
    }
    with use_session(store, write=True) as session:
        _scan_row(session, scan_id)
        existing = session.scalar(
            select(Reconstruction.id).where(Reconstruction.scan_id == scan_id)
        )
        if existing is None:
            session.execute(insert(Reconstruction).values(scan_id=scan_id, **values))
        else:
            # An alpha-only update (mark_scan) keeps the sizes recorded before it.
            given = {k: v for k, v in values.items() if v is not None}
            session.execute(
                update(Reconstruction).where(Reconstruction.id == existing).values(**given)
            )


def scans_to_process(store: Store | Session) -> list[tuple[int, str, str]]:
    """(scan_id, target, path) of every scan still "kept", oldest scan time first."""
    with use_session(store, write=False) as session:
        rows = session.execute(
            select(ScanRecord.id, Target.name, ScanRecord.path)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(ScanRecord.status == "kept")
            .order_by(ScanRecord.time, ScanRecord.id)
        ).all()
    return [(int(r[0]), str(r[1]), str(r[2])) for r in rows]


def scan_status(store: Store | Session, scan_id: int) -> tuple[str, str | None]:
    """(status, error) of a recorded scan."""
    with use_session(store, write=False) as session:
        status, error = session.execute(
            select(ScanRecord.status, ScanRecord.error).where(ScanRecord.id == scan_id)
        ).one()
    return str(status), error


def scan_labels(store: Store | Session, scan_id: int) -> list[str]:
    """The labels of the breaks measured in a recorded scan, in break order."""
    with use_session(store, write=False) as session:
        return list(
            session.scalars(
                select(Break.label)
                .join(Measurement, Measurement.break_id == Break.id)
                .where(Measurement.scan_id == scan_id)
                .distinct()
                .order_by(Break.number)
            )
        )


def get_or_create(
    conn: Session | Connection, model: type[Target] | type[Scanner], name: str
) -> int:
    """The id of the target or scanner named `name`, created if new."""
    found = conn.scalar(select(model.id).where(model.name == name))
    if found is not None:
        return int(found)
    try:
        # A savepoint: another writer creating the same name first (daemons sharing a
        # database) fails this insert alone, and its row is read instead.
        with conn.begin_nested():
            created = conn.scalar(insert(model).values(name=name).returning(model.id))
    except IntegrityError:
        created = conn.scalar(select(model.id).where(model.name == name))
    assert created is not None
    return int(created)


def _scan_row(conn: Session | Connection, scan_id: int) -> tuple[int, dt.datetime]:
    row = conn.execute(_SCAN_ROW, {"scan_id": scan_id}).first()
    if row is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    return int(row[0]), row[1]
