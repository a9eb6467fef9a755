"""Recording a scan's measured breaks: naming them, measuring their change, storing the rows.

`record_measurements` stores the breaks one scan's measurement found, under
the method version that measured them, names them, and marks the scan
processed, in one transaction.

Naming follows identity.py. A scan measured for the first time is matched
against its target's known breaks (each break row caches its latest
centreline): a break continuing a known one takes its label; a new break, or
one split off another, gets one more than the highest number the target has
had, so labels are never reused; a known break that merged into another is
marked merged and matched no more. A scan measured again by a newer method
(`crackwatch reprocess`) is matched against its own earlier measurements
instead, so each break keeps its label across methods; that leaves the break
rows (what the next scan is matched against) and merges as they were.

Each measurement's width change is measured against its break's reference
measurement: the break's first measurement under the same method that has a
cross-section (measure/change.py compares the two sections). A break's first
such measurement is its own reference, change zero. Each measurement with a change
is added to its break's width level (levels.py) in the same transaction.

The summaries of the breaks measured under the method (summaries.py) are
deleted in the same transaction: the caller refreshes them, or readers compute
them from the history, never from a row older than the measurements.

Writes go through SQLAlchemy Core statements compiled once and run on the
driver's cursor (driver.py), one executemany per statement a scan. This module
does not read history (history.py) nor check alerts (alerts.py).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from sqlalchemy import (
    Connection,
    Integer,
    LargeBinary,
    String,
    bindparam,
    case,
    delete,
    func,
    insert,
    literal,
    select,
    type_coerce,
    update,
)
from sqlalchemy.orm import Session, aliased

from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.measure.change import width_change
from crackwatch.daemon.store.db import Store, use_connection
from crackwatch.daemon.store.driver import bind_value, driver_execute, utc_of
from crackwatch.daemon.store.identity import MIN_MATCH_BUFFER_M, Matching, match_breaks
from crackwatch.daemon.store.levels import LevelSums, add_to_levels
from crackwatch.daemon.store.locks import lock_scan_target
from crackwatch.daemon.store.models import (
    Break,
    BreakSummaryRow,
    Measurement,
    ScanRecord,
    Target,
    TargetMethod,
    break_label,
)
from crackwatch.daemon.store.packing import pack_centrelines, unpack_centrelines, unpack_section
from crackwatch.daemon.store.scanbreaks import MeasurementLinks, ScanBreaks
from crackwatch.drivers.errors import InputError

BREAKS = Break.__table__
MEASUREMENTS = Measurement.__table__
METHOD = bindparam("method", type_=MEASUREMENTS.c.method.type)


def _count_in_scan(same_method: bool) -> Any:
    rows = select(func.count()).select_from(Measurement).where(Measurement.scan_id == ScanRecord.id)
    chosen = Measurement.method == METHOD if same_method else Measurement.method != METHOD
    return rows.where(chosen).scalar_subquery()


# Statements built once: a year of hourly scans runs them tens of thousands of times.
# The scan's target, time, its measurements so far under this method and under others,
# and the target's breaks (one row each, or one row of NULLs), read as the driver's
# tuples (ints, text, floats, bytes; the time as the driver gives it).
SCAN_AND_BREAKS = (
    select(
        ScanRecord.target_id,
        type_coerce(ScanRecord.time, String()),
        _count_in_scan(same_method=True),
        _count_in_scan(same_method=False),
        Break.id,
        Break.number,
        Break.label,
        Break.status,
        type_coerce(Break.centerline, LargeBinary()),
        Break.width_m,
    )
    .select_from(ScanRecord)
    .outerjoin(Break, Break.target_id == ScanRecord.target_id)
    .where(ScanRecord.id == bindparam("scan_id"))
)
# A scan measured before by other methods: its breaks as those measured them, newest
# row first, to match a newer method's breaks against.
EARLIER_IN_SCAN = (
    select(
        Break.id,
        Break.number,
        Break.label,
        Break.status,
        type_coerce(Measurement.centerline, LargeBinary()),
        Measurement.width_median_m,
    )
    .join(Break, Break.id == Measurement.break_id)
    .where(Measurement.scan_id == bindparam("scan_id"), Measurement.method != METHOD)
    .order_by(Measurement.id.desc())
)
_reference_scan = aliased(ScanRecord)
# Each break's reference measurement under the method (its earliest with a section).
REFERENCES = (
    select(
        Measurement.break_id,
        Measurement.id,
        type_coerce(Measurement.cross_section, LargeBinary()),
        Measurement.width_median_m,
    )
    .join(_reference_scan, _reference_scan.id == Measurement.scan_id)
    .where(
        Measurement.method == METHOD,
        Measurement.break_id.in_(bindparam("break_ids", expanding=True)),
        Measurement.reference_id.is_(None),
        Measurement.cross_section.is_not(None),
    )
    .order_by(Measurement.break_id, _reference_scan.time.desc(), Measurement.id.desc())
)
MARK_PROCESSED = (
    update(ScanRecord)
    .where(ScanRecord.id == bindparam("scan_id"))
    .values(status="processed", error=None)
)
_WHEN = bindparam("b_time", type_=BREAKS.c.last_seen.type)
# SET expressions all see the row as it was, so `_NEWER` is the old last_seen: the
# cached centreline follows the latest scan, and recovery may record an older one.
_NEWER = BREAKS.c.last_seen <= _WHEN
UPDATE_SEEN = (
    update(BREAKS)
    .where(BREAKS.c.id == bindparam("b_id"))
    .values(
        first_seen=case((BREAKS.c.first_seen > _WHEN, _WHEN), else_=BREAKS.c.first_seen),
        last_seen=case((_NEWER, _WHEN), else_=BREAKS.c.last_seen),
        centerline=case(
            (_NEWER, bindparam("b_line", type_=BREAKS.c.centerline.type)),
            else_=BREAKS.c.centerline,
        ),
        width_m=case(
            (_NEWER, bindparam("b_width", type_=BREAKS.c.width_m.type)), else_=BREAKS.c.width_m
        ),
    )
)
INSERT_BREAK = (
    insert(BREAKS)
    .values(
        target_id=bindparam("b_target"),
        number=bindparam("b_number"),
        label=bindparam("b_label"),
        first_seen=_WHEN,
        last_seen=_WHEN,
        status="active",
        split_from_id=bindparam("b_parent"),
        centerline=bindparam("b_line", type_=BREAKS.c.centerline.type),
        width_m=bindparam("b_width"),
    )
    .returning(BREAKS.c.id)
)
MERGE = (
    update(BREAKS)
    .where(BREAKS.c.id == bindparam("b_id"))
    .values(status="merged", merged_into_id=bindparam("b_into"))
)
INSERT_MEASUREMENT = insert(MEASUREMENTS).values(
    break_id=bindparam("m_break"),
    scan_id=bindparam("m_scan"),
    width_median_m=bindparam("m_median"),
    width_mean_m=bindparam("m_mean"),
    width_max_m=bindparam("m_max"),
    width_sigma_m=bindparam("m_sigma"),
    length_m=bindparam("m_length"),
    depth_m=bindparam("m_depth"),
    n_points=bindparam("m_points"),
    centerline=bindparam("m_line", type_=MEASUREMENTS.c.centerline.type),
    width_profile_m=bindparam("m_profile", type_=MEASUREMENTS.c.width_profile_m.type),
    method=bindparam("m_method"),
    cross_section=bindparam("m_section", type_=LargeBinary()),
    change_m=bindparam("m_change"),
    change_sigma_m=bindparam("m_change_sigma"),
    reference_id=bindparam("m_reference"),
    scan_time=bindparam("m_time", type_=MEASUREMENTS.c.scan_time.type),
)
SUMMARIES = BreakSummaryRow.__table__
# The summaries of the breaks measured, under the method: older than the new rows now
# (the caller refreshes them in its transaction, summaries.py; none is read stale).
FORGET_SUMMARIES = delete(SUMMARIES).where(
    SUMMARIES.c.break_id.in_(bindparam("break_ids", expanding=True)),
    SUMMARIES.c.method == METHOD,
)
TARGET_METHODS = TargetMethod.__table__
_TARGET = bindparam("t_target", type_=Integer())
# One more scan measured by the method on the target (no row: its first, below).
COUNT_METHOD_SCAN = (
    update(TARGET_METHODS)
    .where(TARGET_METHODS.c.target_id == _TARGET, TARGET_METHODS.c.method == METHOD)
    .values(scans=TARGET_METHODS.c.scans + 1)
)
FIRST_METHOD_SCAN = insert(TARGET_METHODS).from_select(
    ["target_id", "method", "scans", "first_measurement_id"],
    select(_TARGET, METHOD, literal(1, Integer()), func.min(Measurement.id)).where(
        Measurement.scan_id == bindparam("scan_id"), Measurement.method == METHOD
    ),
)
COUNT_MEASURED_SCAN = (
    update(Target.__table__)
    .where(Target.__table__.c.id == _TARGET)
    .values(measured_scans=Target.__table__.c.measured_scans + 1)
)


class KnownBreak(NamedTuple):
    """A break to match against: its row, and the centreline (packed) and width to use."""

    id: int
    number: int
    label: str
    status: str
    centerline: bytes | None
    width_m: float | None


@dataclass(frozen=True)
class ScanState:
    """What recording a scan's measurements starts from."""

    scan_id: int
    target_id: int
    time: dt.datetime
    known: list[KnownBreak]
    next_number: int
    remeasured: bool


def record_measurements(
    store: Store | Session,
    scan_id: int,
    breaks: Sequence[MeasuredBreak],
    *,
    method: str = METHOD_VERSION,
    min_buffer_m: float = MIN_MATCH_BUFFER_M,
) -> list[str]:
    """Store the breaks measured in a scan by `method`, name them, mark the scan processed.

    Returns the label given to each break, in input order. One transaction:
    either all of it is recorded or none. A scan already measured by `method`
    is refused; one measured by other methods keeps its rows, and its breaks
    their labels.
    """
    measured = ScanBreaks.of(breaks, scan_id)
    with use_connection(store, write=True) as conn:
        # Numbering and matching read the target's breaks: one writer a target at a time.
        lock_scan_target(conn, scan_id)
        state = _scan_state(conn, scan_id, method)
        lines = pack_centrelines(measured.centrelines)
        break_ids, labels = _name_breaks(conn, state, measured, lines, min_buffer_m)
        if breaks:
            links = _links(conn, measured, break_ids, lines, method)
            stored_time = bind_value(conn, MEASUREMENTS.c.scan_time, state.time)
            driver_execute(conn, INSERT_MEASUREMENT, measured.rows(scan_id, links, stored_time))
            add_to_levels(conn, method, _level_contributions(measured, links))
            conn.execute(FORGET_SUMMARIES, {"break_ids": sorted(set(break_ids)), "method": method})
            _count_scan(conn, state, method)
        driver_execute(conn, MARK_PROCESSED, {"scan_id": scan_id})
        return labels


def _count_scan(conn: Connection, state: ScanState, method: str) -> None:
    """The scan counted as measured by `method` (target_methods), and as measured at all
    (targets.measured_scans) unless another method measured it before."""
    binds = {"t_target": state.target_id, "method": method, "scan_id": state.scan_id}
    if driver_execute(conn, COUNT_METHOD_SCAN, binds).rowcount == 0:
        driver_execute(conn, FIRST_METHOD_SCAN, binds)
    if not state.remeasured:
        driver_execute(conn, COUNT_MEASURED_SCAN, {"t_target": state.target_id})


def _scan_state(conn: Connection, scan_id: int, method: str) -> ScanState:
    fetched = driver_execute(
        conn, SCAN_AND_BREAKS, {"scan_id": scan_id, "method": method}
    ).fetchall()
    if not fetched:
        raise InputError(f"no scan with id {scan_id} in the store")
    target_id, raw_time, recorded, earlier = fetched[0][:4]
    if recorded:
        raise InputError(
            f"scan {scan_id} already has {recorded} measurements recorded by method {method}"
        )
    rows = [KnownBreak(*row[4:]) for row in fetched if row[4] is not None]
    next_number = 1 + max((r.number for r in rows), default=0)
    if earlier:
        seen: dict[int, KnownBreak] = {}
        for row in driver_execute(
            conn, EARLIER_IN_SCAN, {"scan_id": scan_id, "method": method}
        ).fetchall():
            seen.setdefault(row[0], KnownBreak(*row))
        known = list(seen.values())
    else:
        # A break without a cached centreline has no measurement to match against.
        known = [r for r in rows if r.status == "active" and r.centerline is not None]
    return ScanState(scan_id, target_id, utc_of(raw_time), known, next_number, bool(earlier))


def _name_breaks(
    conn: Connection,
    state: ScanState,
    measured: ScanBreaks,
    lines: Sequence[bytes],
    min_buffer_m: float,
) -> tuple[list[int], list[str]]:
    """The break id and label of each measured break: known ones continued (their rows
    updated), new ones inserted, merges marked; re-measured scans touch no known row."""
    known = state.known
    matching: Matching = match_breaks(
        measured.centrelines,
        measured.median_m.tolist(),
        unpack_centrelines([r.centerline for r in known]),
        [r.width_m or 0.0 for r in known],
        min_buffer_m=min_buffer_m,
    )
    widths = measured.median_m.tolist()
    next_number = state.next_number
    break_ids: list[int] = []
    labels: list[str] = []
    seen: list[dict[str, Any]] = []
    for index, continued in enumerate(matching.continues):
        values = {"b_line": lines[index], "b_width": widths[index]}
        if continued is not None:
            break_ids.append(known[continued].id)
            labels.append(known[continued].label)
            seen.append({"b_id": known[continued].id, **values})
            continue
        parent = matching.split_from[index]
        new_id = conn.scalar(
            INSERT_BREAK,
            {
                "b_target": state.target_id,
                "b_number": next_number,
                "b_label": break_label(next_number),
                "b_parent": None if parent is None else known[parent].id,
                "b_time": state.time,
                **values,
            },
        )
        assert new_id is not None
        break_ids.append(int(new_id))
        labels.append(break_label(next_number))
        next_number += 1
    if state.remeasured:
        return break_ids, labels
    if seen:
        # The rows go to the driver as they are: the time converted once, here.
        stored_time = bind_value(conn, BREAKS.c.last_seen, state.time)
        for row in seen:
            row["b_time"] = stored_time
        driver_execute(conn, UPDATE_SEEN, seen)
    if matching.merged:
        conn.execute(
            MERGE, [{"b_id": known[j].id, "b_into": break_ids[i]} for j, i in matching.merged]
        )
    return break_ids, labels


def _links(
    conn: Connection,
    measured: ScanBreaks,
    break_ids: Sequence[int],
    lines: Sequence[bytes],
    method: str,
) -> MeasurementLinks:
    """Each measurement's change since its break's reference measurement, and that
    reference; a break's first measurement with a section is its own reference."""
    references: dict[int, tuple[int, bytes, float]] = {}
    for break_id, ref_id, section, width in conn.execute(
        REFERENCES, {"method": method, "break_ids": sorted(set(break_ids))}
    ):
        # Rows come newest first within a break: the last one kept is the earliest.
        references[break_id] = (ref_id, section, width)
    changes: list[tuple[float, float] | None] = []
    reference_ids: list[int | None] = []
    for break_id, b in zip(break_ids, measured.breaks, strict=True):
        found = references.get(break_id)
        if found is None:
            changes.append(None if b.cross_section is None else (0.0, 0.0))
            reference_ids.append(None)
            continue
        ref_id, section, width = found
        change = (
            None
            if b.cross_section is None
            else width_change(unpack_section(section), b.cross_section, width)
        )
        changes.append(None if change is None else (change.change_m, change.sigma_m))
        reference_ids.append(ref_id)
    return MeasurementLinks(method, break_ids, lines, changes, reference_ids)


def _level_contributions(
    measured: ScanBreaks, links: MeasurementLinks
) -> list[tuple[int, LevelSums]]:
    """(break id, sums) of each measurement whose change was measured (levels.py)."""
    found = []
    for k, (break_id, change) in enumerate(zip(links.break_ids, links.changes, strict=True)):
        if change is None:
            continue
        one = LevelSums.of_scan(
            float(measured.median_m[k]), float(measured.sigma_m[k]), change[0], change[1]
        )
        if one is not None:
            found.append((break_id, one))
    return found
