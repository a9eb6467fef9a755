"""Writing to the store: kept scans, their processing state and reconstruction, measured breaks.

A monitoring cycle records its raw scan as soon as the file is kept
(`record_scan`, idempotent per target and scan time so a restarted daemon
never records a cycle twice), then either its measurements
(`record_measurements`, which also names the breaks and marks the scan
processed, in one transaction) or a failure (`mark_scan`).
`record_reconstruction` keeps what the alpha shape was. `scans_to_process`
lists the scans a crash left kept but unprocessed.

Naming breaks follows identity.py: a break continuing a known break takes its
label; a new break or one split off another gets one more than the highest
number the target has had, so labels are never reused; a known break that
merged into another is marked merged and matched no more. Matching reads each
break's latest centreline from the break row itself, never the measurements.

Writes go through SQLAlchemy Core statements with one executemany per table
(no ORM object per measurement), since this runs once per break per scan for
years.

This module does not read history (history.py) nor check alerts (alerts.py).
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import Text, bindparam, case, func, insert, select, type_coerce, update
from sqlalchemy.orm import Session

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.identity import MIN_MATCH_BUFFER_M, match_breaks
from crackwatch.daemon.store.models import (
    SCAN_STATUSES,
    Break,
    Measurement,
    Reconstruction,
    Scanner,
    ScanRecord,
    Target,
    as_utc,
    break_label,
)
from crackwatch.drivers.errors import InputError

FloatArray = npt.NDArray[np.float64]

# Stored resolution: 1 um for centreline coordinates (as in the result JSON),
# 0.1 um for widths; far below what a scanner resolves, and it halves the JSON.
_CENTRELINE_DECIMALS = 6
_WIDTH_DECIMALS = 7

_breaks = Break.__table__
# Statements built once: a year of hourly scans runs them tens of thousands of times.
_EXISTING_SCAN = (
    select(ScanRecord.id, ScanRecord.sha256)
    .join(Target, Target.id == ScanRecord.target_id)
    .where(Target.name == bindparam("target"), ScanRecord.time == bindparam("time"))
)
_SCAN_ROW = select(ScanRecord.target_id, ScanRecord.time).where(
    ScanRecord.id == bindparam("scan_id")
)
_ANY_MEASUREMENT = (
    select(Measurement.id).where(Measurement.scan_id == bindparam("scan_id")).limit(1)
)
_TARGET_BREAKS = select(
    Break.id, Break.number, Break.label, Break.status, Break.centerline, Break.width_m
).where(Break.target_id == bindparam("target_id"))
_MARK_PROCESSED = (
    update(ScanRecord)
    .where(ScanRecord.id == bindparam("scan_id"))
    .values(status="processed", error=None)
)
_WHEN = bindparam("b_time", type_=_breaks.c.last_seen.type)
# The cached centreline follows the latest scan: recovery may record an older one.
_NEWER = _breaks.c.last_seen <= _WHEN
_UPDATE_SEEN = (
    update(_breaks)
    .where(_breaks.c.id == bindparam("b_id"))
    .values(
        first_seen=case((_breaks.c.first_seen > _WHEN, _WHEN), else_=_breaks.c.first_seen),
        last_seen=case((_NEWER, _WHEN), else_=_breaks.c.last_seen),
        centerline=case((_NEWER, bindparam("b_line", type_=Text())), else_=_breaks.c.centerline),
        width_m=case(
            (_NEWER, bindparam("b_width", type_=_breaks.c.width_m.type)), else_=_breaks.c.width_m
        ),
    )
)
# JSON columns get their text encoded here (once per centreline), so they bind as Text.
_INSERT_MEASUREMENT = insert(Measurement.__table__).values(
    break_id=bindparam("m_break"),
    scan_id=bindparam("m_scan"),
    width_median_m=bindparam("m_median"),
    width_mean_m=bindparam("m_mean"),
    width_max_m=bindparam("m_max"),
    width_sigma_m=bindparam("m_sigma"),
    length_m=bindparam("m_length"),
    depth_m=bindparam("m_depth"),
    n_points=bindparam("m_points"),
    centerline=bindparam("m_line", type_=Text()),
    width_profile_m=bindparam("m_profile", type_=Text()),
)


def record_scan(
    store: Store | Session,
    target: str,
    time: dt.datetime,
    path: str,
    sha256: str,
    n_points: int,
    step_rad: float | None,
    *,
    scanner: str | None = None,
    settings: Mapping[str, Any] | None = None,
) -> int:
    """Record a kept raw scan (status "kept") and return its id.

    The target, and the scanner (by its identification line) if given, are
    created on first use. `settings` is kept as JSON (ScanSettings.to_json()).
    Recording the same (target, time) again returns the existing id; a
    different file content for that pair is refused.
    """
    if not target:
        raise InputError("target name must not be empty")
    time = as_utc(time, f"scan time of target {target!r}")
    with use_session(store, write=True) as session:
        existing = session.execute(_EXISTING_SCAN, {"target": target, "time": time}).first()
        if existing is not None:
            if existing.sha256 != sha256:
                raise InputError(
                    f"target {target!r} already has scan {existing.id} at {time.isoformat()} "
                    f"with sha256 {existing.sha256}, not {sha256}"
                )
            return int(existing.id)
        scan_id = session.scalar(
            insert(ScanRecord)
            .values(
                target_id=_get_or_create(session, Target, target),
                scanner_id=None if scanner is None else _get_or_create(session, Scanner, scanner),
                time=time,
                path=path,
                sha256=sha256,
                n_points=n_points,
                step_rad=step_rad,
                settings=None if settings is None else dict(settings),
                status="kept",
            )
            .returning(ScanRecord.id)
        )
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
            record_reconstruction(session, scan_id, alpha)


def record_reconstruction(
    store: Store | Session,
    scan_id: int,
    alpha_m: float,
    *,
    n_points: int | None = None,
    n_vertices: int | None = None,
    n_faces: int | None = None,
    seconds: Mapping[str, float] | None = None,
    mesh_path: str | None = None,
) -> None:
    """Record (or replace) the reconstruction of a scan; `mesh_path` relative to the state dir."""
    if not (math.isfinite(alpha_m) and alpha_m > 0):
        raise InputError(
            f"scan {scan_id}: alpha must be a positive radius in metres, got {alpha_m}"
        )
    values = {
        "alpha_m": float(alpha_m),
        "n_points": n_points,
        "n_vertices": n_vertices,
        "n_faces": n_faces,
        "seconds": None if seconds is None else {k: float(v) for k, v in seconds.items()},
        "mesh_path": mesh_path,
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


def record_measurements(
    store: Store | Session,
    scan_id: int,
    breaks: Sequence[MeasuredBreak],
    *,
    min_buffer_m: float = MIN_MATCH_BUFFER_M,
) -> list[str]:
    """Store the breaks measured in a scan, name them, mark the scan processed.

    Returns the label given to each break, in input order. One transaction:
    either all of it is recorded or none.
    """
    centrelines = [_checked_centreline(b, i, scan_id) for i, b in enumerate(breaks)]
    profiles = [np.asarray(b.width_profile_m, dtype=np.float64) for b in breaks]
    widths = [float(np.median(p)) for p in profiles]
    with use_session(store, write=True) as session:
        target_id, scan_time = _scan_row(session, scan_id)
        if session.scalar(_ANY_MEASUREMENT, {"scan_id": scan_id}):
            recorded = session.scalar(
                select(func.count()).select_from(Measurement).where(Measurement.scan_id == scan_id)
            )
            raise InputError(f"scan {scan_id} already has {recorded} measurements recorded")

        rows = session.execute(_TARGET_BREAKS, {"target_id": target_id}).all()
        next_number = 1 + max((r.number for r in rows), default=0)
        # A break without a cached centreline has no measurement to match against.
        known = [r for r in rows if r.status == "active" and r.centerline]
        matching = match_breaks(
            centrelines,
            widths,
            [np.asarray(r.centerline, dtype=np.float64) for r in known],
            [r.width_m or 0.0 for r in known],
            min_buffer_m=min_buffer_m,
        )

        # Encoded once: the measurement and the break's cache hold the same text.
        stored_centrelines = [
            json.dumps(np.round(c, _CENTRELINE_DECIMALS).tolist()) for c in centrelines
        ]
        break_ids: list[int] = []
        labels: list[str] = []
        for index, continued in enumerate(matching.continues):
            if continued is not None:
                break_ids.append(known[continued].id)
                labels.append(known[continued].label)
                continue
            parent = matching.split_from[index]
            new_id = session.scalar(
                insert(Break)
                .values(
                    target_id=target_id,
                    number=next_number,
                    label=break_label(next_number),
                    first_seen=scan_time,
                    last_seen=scan_time,
                    status="active",
                    split_from_id=None if parent is None else known[parent].id,
                    centerline=type_coerce(stored_centrelines[index], Text()),
                    width_m=widths[index],
                )
                .returning(Break.id)
            )
            assert new_id is not None
            break_ids.append(int(new_id))
            labels.append(break_label(next_number))
            next_number += 1

        seen = [
            {"b_id": break_ids[i], "b_time": scan_time, "b_line": stored_centrelines[i],
             "b_width": widths[i]}
            for i, j in enumerate(matching.continues)
            if j is not None
        ]  # fmt: skip
        if seen:
            session.connection().execute(_UPDATE_SEEN, seen)
        if matching.merged:
            session.connection().execute(
                update(_breaks)
                .where(_breaks.c.id == bindparam("b_id"))
                .values(status="merged", merged_into_id=bindparam("b_into")),
                [{"b_id": known[j].id, "b_into": break_ids[i]} for j, i in matching.merged],
            )
        if breaks:
            session.connection().execute(
                _INSERT_MEASUREMENT,
                [
                    {
                        "m_break": break_id,
                        "m_scan": scan_id,
                        "m_median": width,
                        "m_mean": float(np.mean(profile)),
                        "m_max": float(np.max(profile)),
                        "m_sigma": float(b.width_sigma_m),
                        "m_length": float(b.length_m),
                        "m_depth": float(b.depth_m),
                        "m_points": int(b.n_points),
                        "m_line": line,
                        "m_profile": json.dumps(np.round(profile, _WIDTH_DECIMALS).tolist()),
                    }
                    for break_id, b, width, profile, line in zip(
                        break_ids, breaks, widths, profiles, stored_centrelines, strict=True
                    )
                ],
            )
        session.execute(_MARK_PROCESSED, {"scan_id": scan_id})
        return labels


def _checked_centreline(b: MeasuredBreak, index: int, scan_id: int) -> FloatArray:
    centreline = np.asarray(b.centerline_m, dtype=np.float64)
    where = f"break {index} of scan {scan_id}"
    if centreline.ndim != 2 or centreline.shape[1] != 3 or len(centreline) == 0:
        raise InputError(
            f"{where}: centerline_m must be (k, 3) with k >= 1, got {centreline.shape}"
        )
    if not np.isfinite(centreline).all():
        raise InputError(f"{where}: centerline_m has non-finite coordinates")
    profile = np.asarray(b.width_profile_m, dtype=np.float64)
    if profile.size == 0 or not np.isfinite(profile).all():
        raise InputError(f"{where}: width_profile_m must be a non-empty array of finite widths")
    scalars = (b.width_sigma_m, b.length_m, b.depth_m)
    if not all(math.isfinite(float(v)) for v in scalars):
        raise InputError(f"{where}: width_sigma_m, length_m and depth_m must be finite")
    if float(b.width_sigma_m) < 0 or float(np.min(profile)) < 0:
        raise InputError(f"{where}: widths and width_sigma_m must not be negative")
    return centreline


def _get_or_create(session: Session, model: type[Target] | type[Scanner], name: str) -> int:
    found = session.scalar(select(model.id).where(model.name == name))
    if found is not None:
        return int(found)
    created = session.scalar(insert(model).values(name=name).returning(model.id))
    assert created is not None
    return int(created)


def _scan_row(session: Session, scan_id: int) -> tuple[int, dt.datetime]:
    row = session.execute(_SCAN_ROW, {"scan_id": scan_id}).first()
    if row is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    return int(row[0]), row[1]
