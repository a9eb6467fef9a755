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

Each break also gets its measurement's terms added to its running fit sums
(trends.FitSums), which the alert check fits the growth rate from.

Writes go through SQLAlchemy Core statements on a plain connection (no ORM
session, no object per measurement); the hot statements (the scan's insert,
the read of its target's breaks, the per-break updates and inserts) are
compiled once and run on the driver's cursor within SQLAlchemy's transaction,
one executemany per statement a scan, and the width figures, checks and
packing of a scan's breaks are one numpy pass over all of them. This runs
once a scan for years; benchmarks/bench_store.py compares it with a raw
sqlite3 executemany that leaves the same rows.

This module does not read history (history.py) nor check alerts (alerts.py).
"""

from __future__ import annotations

import datetime as dt
import math
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import (
    Column,
    Connection,
    Executable,
    LargeBinary,
    String,
    bindparam,
    case,
    exists,
    func,
    insert,
    literal,
    select,
    type_coerce,
    update,
)
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store.db import Store, use_connection, use_session
from crackwatch.daemon.store.identity import MIN_MATCH_BUFFER_M, match_breaks
from crackwatch.daemon.store.locks import lock_scan_target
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
    utc_now,
)
from crackwatch.daemon.store.packing import pack_centrelines, pack_profiles, unpack_centrelines
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError

EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
# The running sums of trends.FitSums, as Break.fit_<name> columns.
FIT_SUMS = ("t", "tt", "w", "ww", "tw", "ss", "tss", "tts")

_breaks = Break.__table__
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
# The scan's target, time and measurements so far, and the target's breaks (one row
# each, or one row of NULLs), in one statement read as the driver's tuples (ints,
# text, floats, bytes; the time as the driver gives it): no conversion a row.
_SCAN_AND_BREAKS = (
    select(
        ScanRecord.target_id,
        type_coerce(ScanRecord.time, String()),
        select(func.count())
        .select_from(Measurement)
        .where(Measurement.scan_id == ScanRecord.id)
        .scalar_subquery(),
        Break.id,
        Break.number,
        Break.label,
        Break.status,
        type_coerce(Break.centerline, LargeBinary()),
        Break.width_m,
        Break.fit_origin_day,
    )
    .select_from(ScanRecord)
    .outerjoin(Break, Break.target_id == ScanRecord.target_id)
    .where(ScanRecord.id == bindparam("scan_id"))
)
_MARK_PROCESSED = (
    update(ScanRecord)
    .where(ScanRecord.id == bindparam("scan_id"))
    .values(status="processed", error=None)
)
_WHEN = bindparam("b_time", type_=_breaks.c.last_seen.type)
# SET expressions all see the row as it was, so `_NEWER` is the old last_seen: the
# cached centreline follows the latest scan, and recovery may record an older one.
# Sums add up in any order, so an older scan adds its terms all the same.
_NEWER = _breaks.c.last_seen <= _WHEN
_UPDATE_SEEN = (
    update(_breaks)
    .where(_breaks.c.id == bindparam("b_id"))
    .values(
        first_seen=case((_breaks.c.first_seen > _WHEN, _WHEN), else_=_breaks.c.first_seen),
        last_seen=case((_NEWER, _WHEN), else_=_breaks.c.last_seen),
        centerline=case(
            (_NEWER, bindparam("b_line", type_=_breaks.c.centerline.type)),
            else_=_breaks.c.centerline,
        ),
        width_m=case(
            (_NEWER, bindparam("b_width", type_=_breaks.c.width_m.type)), else_=_breaks.c.width_m
        ),
        fit_origin_day=func.coalesce(_breaks.c.fit_origin_day, bindparam("b_origin")),
        fit_n=_breaks.c.fit_n + 1,
        **{f"fit_{n}": _breaks.c[f"fit_{n}"] + bindparam(f"b_{n}") for n in FIT_SUMS},
    )
)
_INSERT_BREAK = (
    insert(_breaks)
    .values(
        target_id=bindparam("b_target"),
        number=bindparam("b_number"),
        label=bindparam("b_label"),
        first_seen=_WHEN,
        last_seen=_WHEN,
        status="active",
        split_from_id=bindparam("b_parent"),
        centerline=bindparam("b_line", type_=_breaks.c.centerline.type),
        width_m=bindparam("b_width"),
        fit_origin_day=bindparam("b_origin"),
        fit_n=1,
        **{f"fit_{n}": bindparam(f"b_{n}") for n in FIT_SUMS},
    )
    .returning(_breaks.c.id)
)
_MERGE = (
    update(_breaks)
    .where(_breaks.c.id == bindparam("b_id"))
    .values(status="merged", merged_into_id=bindparam("b_into"))
)
_measurements = Measurement.__table__
_INSERT_MEASUREMENT = insert(_measurements).values(
    break_id=bindparam("m_break"),
    scan_id=bindparam("m_scan"),
    width_median_m=bindparam("m_median"),
    width_mean_m=bindparam("m_mean"),
    width_max_m=bindparam("m_max"),
    width_sigma_m=bindparam("m_sigma"),
    length_m=bindparam("m_length"),
    depth_m=bindparam("m_depth"),
    n_points=bindparam("m_points"),
    centerline=bindparam("m_line", type_=_measurements.c.centerline.type),
    width_profile_m=bindparam("m_profile", type_=_measurements.c.width_profile_m.type),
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
    values = {
        "time": time,
        "path": path,
        "sha256": sha256,
        "n_points": n_points,
        "step_rad": step_rad,
        "settings": None if settings is None else dict(settings),
    }
    with use_connection(store, write=True) as conn:
        values["scanner_id"] = None if scanner is None else _get_or_create(conn, Scanner, scanner)
        # The binds the driver does not take as they are, converted here, and the
        # column default SQLAlchemy would have filled in.
        driver_values = values | {
            "target": target,
            "time": _bind(conn, _scans.c.time, time),
            "settings": _bind(conn, _scans.c.settings, values["settings"]),
            "created_at": _bind(conn, _scans.c.created_at, utc_now()),
        }
        # All fetched, so the statement is done before the next one.
        inserted = _driver_execute(conn, _INSERT_NEW_SCAN, driver_values).fetchall()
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
        target_id = _get_or_create(conn, Target, target)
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
                .order_by(Break.number)
            )
        )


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
    measured = ScanBreaks.of(breaks, scan_id)
    with use_connection(store, write=True) as conn:
        # Numbering and matching read the target's breaks: one writer a target at a time.
        lock_scan_target(conn, scan_id)
        fetched = _driver_execute(conn, _SCAN_AND_BREAKS, {"scan_id": scan_id}).fetchall()
        if not fetched:
            raise InputError(f"no scan with id {scan_id} in the store")
        target_id, raw_time, recorded = fetched[0][:3]
        if recorded:
            raise InputError(f"scan {scan_id} already has {recorded} measurements recorded")
        scan_time = _utc(raw_time)
        rows = [_KnownBreak(*row[3:]) for row in fetched if row[3] is not None]
        next_number = 1 + max((r.number for r in rows), default=0)
        # A break without a cached centreline has no measurement to match against.
        known = [r for r in rows if r.status == "active" and r.centerline is not None]
        matching = match_breaks(
            measured.centrelines,
            measured.median_m.tolist(),
            unpack_centrelines([r.centerline for r in known]),
            [r.width_m or 0.0 for r in known],
            min_buffer_m=min_buffer_m,
        )

        # Each break's sums count from its own origin: its first measurement's day.
        scan_day = (scan_time - EPOCH).total_seconds() / 86400.0
        origins = np.array(
            [
                scan_day
                if j is None or known[j].fit_origin_day is None
                else known[j].fit_origin_day
                for j in matching.continues
            ]
        )
        keys = [f"b_{n}" for n in FIT_SUMS]
        terms = [
            dict(zip(keys, row, strict=True))
            for row in fit_terms(
                scan_day - origins, measured.median_m * 1e3, measured.sigma_m * 1e3
            )
        ]
        lines = pack_centrelines(measured.centrelines)
        widths = measured.median_m.tolist()
        break_ids: list[int] = []
        labels: list[str] = []
        seen: list[dict[str, Any]] = []
        for index, continued in enumerate(matching.continues):
            values = {
                "b_line": lines[index],
                "b_width": widths[index],
                "b_origin": float(origins[index]),
                **terms[index],
            }
            if continued is not None:
                break_ids.append(known[continued].id)
                labels.append(known[continued].label)
                seen.append({"b_id": known[continued].id, **values})
                continue
            parent = matching.split_from[index]
            new_id = conn.scalar(
                _INSERT_BREAK,
                {
                    "b_target": target_id,
                    "b_number": next_number,
                    "b_label": break_label(next_number),
                    "b_parent": None if parent is None else known[parent].id,
                    "b_time": scan_time,
                    **values,
                },
            )
            assert new_id is not None
            break_ids.append(int(new_id))
            labels.append(break_label(next_number))
            next_number += 1

        if seen:
            # The rows go to the driver as they are: the time converted once, here.
            stored_time = _bind(conn, _breaks.c.last_seen, scan_time)
            for row in seen:
                row["b_time"] = stored_time
            _driver_execute(conn, _UPDATE_SEEN, seen)
        if matching.merged:
            conn.execute(
                _MERGE, [{"b_id": known[j].id, "b_into": break_ids[i]} for j, i in matching.merged]
            )
        if breaks:
            _driver_execute(conn, _INSERT_MEASUREMENT, measured.rows(scan_id, break_ids, lines))
        _driver_execute(conn, _MARK_PROCESSED, {"scan_id": scan_id})
        return labels


# Per (statement, dialect): its SQL, and what makes a row's driver parameters of a dict.
_COMPILED: dict[tuple[int, str], tuple[str, Callable[[dict[str, Any]], Any]]] = {}


def _driver_execute(
    conn: Connection, statement: Executable, rows: dict[str, Any] | list[dict[str, Any]]
) -> Any:
    """Execute (a dict) or executemany (a list) on the driver's cursor, compiled once.

    Only for values the driver takes as they are (ints, floats, bytes, None,
    or a value its column type has converted already): SQLAlchemy would
    otherwise process every bind of every row, and its execution machinery
    cost more than a scan's statements do. The connection's transaction is
    SQLAlchemy's, begun before any statement runs (Store.connection,
    Session.connection); a driver error comes back as SQLAlchemy's DBAPIError,
    as from any other statement. Returns the driver's cursor, to fetch from.
    """
    key = (id(statement), conn.dialect.name)
    if key not in _COMPILED:
        compiled = statement.compile(dialect=conn.dialect)
        # Values fixed in the statement; a bind left to the rows must be in each row.
        fixed = {k: v for k, v in compiled.params.items() if not compiled.binds[k].required}
        if compiled.positional:
            _COMPILED[key] = (compiled.string, _positional(compiled.positiontup or [], fixed))
        else:
            _COMPILED[key] = (compiled.string, lambda row: fixed | row)
    sql, parameters = _COMPILED[key]
    cursor = conn.connection.cursor()
    dbapi_error = conn.dialect.loaded_dbapi.Error
    try:
        if isinstance(rows, dict):
            cursor.execute(sql, parameters(rows))
        else:
            cursor.executemany(sql, [parameters(row) for row in rows])
    except dbapi_error as exc:
        raise DBAPIError.instance(sql, rows, exc, dbapi_error) from exc
    return cursor


def _positional(
    names: Sequence[str], fixed: dict[str, Any]
) -> Callable[[dict[str, Any]], tuple[Any, ...]]:
    """The driver's parameter tuple, in `names` order, of a row over the fixed values."""
    if len(names) == 1:
        # itemgetter of one name gives the bare value, not a 1-tuple.
        (name,) = names
        return lambda row: ((fixed | row)[name],)
    pick = operator.itemgetter(*names)
    if not fixed:
        return pick
    return lambda row: pick(fixed | row)


class _KnownBreak(NamedTuple):
    """A break of _SCAN_AND_BREAKS: the centreline still packed."""

    id: int
    number: int
    label: str
    status: str
    centerline: bytes | None
    width_m: float | None
    fit_origin_day: float | None


def fit_terms(days: FloatArray, width_mm: FloatArray, sigma_mm: FloatArray) -> list[list[float]]:
    """Per measurement, what it adds to each of its break's FIT_SUMS, in that order."""
    ss = sigma_mm * sigma_mm
    columns = (days, days * days, width_mm, width_mm * width_mm, days * width_mm, ss, days * ss)
    return np.column_stack([*columns, days * days * ss]).tolist()


@dataclass(frozen=True, eq=False)
class ScanBreaks:
    """A scan's breaks checked, with their width figures computed for all of them at once."""

    breaks: Sequence[MeasuredBreak]
    centrelines: list[FloatArray]
    profiles: list[FloatArray]
    median_m: FloatArray
    mean_m: FloatArray
    max_m: FloatArray
    sigma_m: FloatArray

    @classmethod
    def of(cls, breaks: Sequence[MeasuredBreak], scan_id: int) -> ScanBreaks:
        centrelines = [np.asarray(b.centerline_m, dtype=np.float64) for b in breaks]
        profiles = [np.asarray(b.width_profile_m, dtype=np.float64).reshape(-1) for b in breaks]
        shaped = all(
            c.ndim == 2 and c.shape[1] == 3 and len(c) > 0 and p.size > 0
            for c, p in zip(centrelines, profiles, strict=True)
        )
        if not breaks:
            empty = np.zeros(0)
            return cls(breaks, [], [], empty, empty, empty, empty)
        scalars = np.array(
            [(b.width_sigma_m, b.length_m, b.depth_m) for b in breaks], dtype=np.float64
        )
        flat = np.concatenate(profiles) if shaped else np.zeros(0)
        if not (
            shaped
            and np.isfinite(np.concatenate(centrelines)).all()
            and np.isfinite(flat).all()
            and np.isfinite(scalars).all()
            and flat.min() >= 0
            and scalars[:, 0].min() >= 0
        ):
            # Only on bad input: find the first bad break, for the message.
            for i, b in enumerate(breaks):
                _check_break(b, i, scan_id)
        counts = np.array([p.size for p in profiles])
        starts = np.cumsum(counts) - counts
        # Sorted within each break (the break index as the primary key): medians by index.
        ordered = flat[np.lexsort((flat, np.repeat(np.arange(len(profiles)), counts)))]
        median = 0.5 * (ordered[starts + (counts - 1) // 2] + ordered[starts + counts // 2])
        return cls(
            breaks,
            centrelines,
            profiles,
            median,
            np.add.reduceat(flat, starts) / counts,
            np.maximum.reduceat(flat, starts),
            scalars[:, 0],
        )

    def rows(
        self, scan_id: int, break_ids: Sequence[int], lines: Sequence[bytes]
    ) -> list[dict[str, Any]]:
        """The measurement rows (binds of _INSERT_MEASUREMENT)."""
        return [
            {
                "m_break": break_id,
                "m_scan": scan_id,
                "m_median": median,
                "m_mean": mean,
                "m_max": top,
                "m_sigma": sigma,
                "m_length": float(b.length_m),
                "m_depth": float(b.depth_m),
                "m_points": int(b.n_points),
                "m_line": line,
                "m_profile": profile,
            }
            for break_id, b, median, mean, top, sigma, line, profile in zip(
                break_ids,
                self.breaks,
                self.median_m.tolist(),
                self.mean_m.tolist(),
                self.max_m.tolist(),
                self.sigma_m.tolist(),
                lines,
                pack_profiles(self.profiles),
                strict=True,
            )
        ]


def _check_break(b: MeasuredBreak, index: int, scan_id: int) -> None:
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


def _bind(conn: Connection, column: Column[Any], value: Any) -> Any:
    """`value` as the driver takes it for `column` (a time as UTC text on SQLite, JSON as text)."""
    key = (column, conn.dialect.name)
    if key not in _BIND_PROCESSORS:
        _BIND_PROCESSORS[key] = column.type.dialect_impl(conn.dialect).bind_processor(conn.dialect)
    process = _BIND_PROCESSORS[key]
    return value if process is None else process(value)


_BIND_PROCESSORS: dict[tuple[Column[Any], str], Callable[[Any], Any] | None] = {}


def _utc(value: str | dt.datetime) -> dt.datetime:
    """A scan time as the driver returns it (UTC text on SQLite) as an aware UTC datetime."""
    if isinstance(value, str):
        return dt.datetime.fromisoformat(value).replace(tzinfo=dt.UTC)
    return value.astimezone(dt.UTC) if value.tzinfo else value.replace(tzinfo=dt.UTC)


def _get_or_create(
    conn: Session | Connection, model: type[Target] | type[Scanner], name: str
) -> int:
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
