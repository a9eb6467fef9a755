"""Reading the store: the width history of breaks, as records or as arrays, and their trends.

- `history` returns one `HistoryRow` per measurement: the records that
  `crackwatch history` prints as a table, CSV or JSON.
- `break_history` returns one break's measurements as a `BreakSeries` of
  numpy arrays (breakseries.py; one SELECT, no object per row; on
  PostgreSQL each column packed by the server, packedhistory.py): the API
  for analysis, plots and long series.
- `latest_break_history` the latest N of them (a bounded read), `history_page` a
  page of one break's records (`HistoryPage`: a window, after a time, a limit).
- `break_series` returns a BreakSeries per break of a target (or of all).
- `growth_rates` and `BreakSeries.trend()` give the trend figures (trends.py).

Every read is a single joined SELECT; the time window is `since <= t < until`.
Each target's rows are those of one method version (methods.py: the newest
that measured all its scans), or of the method asked for. A record carries
the width measured in its scan and the width change since its break's
reference measurement (measure/change.py). A break's width at each scan is its
width level (levels.py: its reference-scan width pooled over all its scans so
far) plus that scan's change, the same level for every scan, so the widths
scatter as the changes do; the trends read it, with the change's sigma. A
record also carries the width its scan alone gave (`scan_width_mm`); a scan
whose change could not be measured keeps that width.

This module does not write to the store, format tables or plot.
"""

from __future__ import annotations

import datetime as dt
import itertools
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import (
    Select,
    String,
    and_,
    case,
    false,
    func,
    or_,
    select,
    type_coerce,
)
from sqlalchemy.orm import Session, aliased

from crackwatch.daemon.store.breakseries import BreakSeries, TimeArray
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import Break, BreakLevel, Measurement, Target, as_utc
from crackwatch.daemon.store.packedhistory import packed_break_history, packed_break_series
from crackwatch.daemon.store.trends import Trend, fit_trend
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError


class HistoryRow(NamedTuple):
    """One measurement of one break, in the units of the public history record (mm).

    A NamedTuple rather than a frozen dataclass: `history` makes one per
    measurement, and a tuple is built about three times faster, which keeps a
    100,000-row history within 2x of the raw SELECT. Immutable all the same.
    """

    target: str
    break_label: str
    time: dt.datetime
    scan_id: int
    width_mm: float
    width_sigma_mm: float
    length_mm: float
    depth_mm: float
    change_mm: float | None = None
    change_sigma_mm: float | None = None
    method: str | None = None
    scan_width_mm: float | None = None
    scan_width_sigma_mm: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The record of `history --format json` (docs/history.schema.json), to a micrometre.

        `width_mm` is the break's width level (levels.py) plus the change since its
        reference, `scan_width_mm` the width this scan alone gave (the same where no
        change was measured); `change_mm` (with `change_sigma_mm`) is the width change
        since the break's reference measurement, null where it could not be measured;
        `method` the measurement method's version.
        """
        scan_width = self.width_mm if self.scan_width_mm is None else self.scan_width_mm
        scan_sigma = (
            self.width_sigma_mm if self.scan_width_sigma_mm is None else self.scan_width_sigma_mm
        )
        return {
            "target": self.target,
            "break": self.break_label,
            "time": self.time.astimezone(dt.UTC).isoformat(),
            "scan": self.scan_id,
            "width_mm": round(self.width_mm, 3),
            "width_sigma_mm": round(self.width_sigma_mm, 3),
            "length_mm": round(self.length_mm, 3),
            "depth_mm": round(self.depth_mm, 3),
            "change_mm": None if self.change_mm is None else round(self.change_mm, 3),
            "change_sigma_mm": None
            if self.change_sigma_mm is None
            else round(self.change_sigma_mm, 3),
            "method": self.method,
            "scan_width_mm": round(scan_width, 3),
            "scan_width_sigma_mm": round(scan_sigma, 3),
        }


def history(
    store: Store | Session,
    *,
    target: str | None = None,
    break_label: str | None = None,
    since: dt.datetime | None = None,
    until: dt.datetime | None = None,
    method: str | None = None,
) -> list[HistoryRow]:
    """Measurements oldest first, then by target and break number. Filters combine.

    Each target's rows are those of its method (methods.py), or of `method`.
    """
    return _history(store, target, break_label, HistoryPage(since, until), method)


@dataclass(frozen=True)
class HistoryPage:
    """A page of a history: `since <= time < until`, after `after` (the previous page's
    last time: one break's rows have one time each), at most `limit` rows."""

    since: dt.datetime | None = None
    until: dt.datetime | None = None
    after: dt.datetime | None = None
    limit: int | None = None


def history_page(
    store: Store | Session, target: str, break_label: str, page: HistoryPage
) -> list[HistoryRow]:
    """One page of a break's `history`, oldest first, under its target's method."""
    return _history(store, target, break_label, page, None)


def _history(
    store: Store | Session,
    target: str | None,
    break_label: str | None,
    page: HistoryPage,
    method: str | None,
) -> list[HistoryRow]:
    with use_session(store, write=False) as session:
        query = _select(
            target, break_label, page.since, page.until, with_names=True, in_mm=True
        ).order_by(Measurement.scan_time, Target.name, Break.number)
        query = query.where(_method_condition(session, target, method))
        if page.after is not None:
            query = query.where(Measurement.scan_time > as_utc(page.after, "after"))
        if page.limit is not None:
            query = query.limit(page.limit)
        result = session.connection().execute(query)
        try:
            return _history_rows(result.cursor)
        finally:
            result.close()


def _history_rows(cursor: Any) -> list[HistoryRow]:
    """A HistoryRow per row of the driver's cursor (times converted, lengths already in mm).

    One pass over the cursor, one tuple per row: at 100,000 rows any further
    pass or Python call per row shows against the raw SELECT.
    """
    first = cursor.fetchone()
    if first is None:
        return []
    rows = itertools.chain([first], cursor)
    # tuple.__new__ is HistoryRow(...) without its Python-level __new__ (same fields, same order).
    new, cls = tuple.__new__, HistoryRow
    if isinstance(first[2], str):
        # SQLite's UTC text with its zone appended parses to an aware datetime in one call.
        parse = dt.datetime.fromisoformat
        return [
            new(cls, (n, b, parse(t + "+00:00"), s, w, u, le, d, c, cs, m, sw, su))
            for n, b, t, s, w, u, le, d, c, cs, m, _, _, sw, su in rows
        ]
    return [
        new(cls, (n, b, _aware(t), s, w, u, le, d, c, cs, m, sw, su))
        for n, b, t, s, w, u, le, d, c, cs, m, _, _, sw, su in rows
    ]


def break_history(
    store: Store | Session,
    target: str,
    break_label: str,
    *,
    since: dt.datetime | None = None,
    until: dt.datetime | None = None,
    method: str | None = None,
) -> BreakSeries:
    """One break's measurements in the window; InputError if the target has no such break.

    Those of the target's method (methods.py), or of `method`.
    """
    with use_session(store, write=False) as session:
        chosen = method or _target_method(session, target)
        if _postgresql(session):
            series = packed_break_history(session, target, break_label, since, until, chosen)
        else:
            query = _select(target, break_label, since, until, with_names=False).order_by(
                Measurement.scan_time, Measurement.scan_id
            )
            rows = _fetch(session, query.where(Measurement.method == chosen))
            series = series_of_rows(target, break_label, rows, chosen)
        if not len(series) and not session.scalar(
            select(Break.id)
            .join(Target, Target.id == Break.target_id)
            .where(Target.name == target, Break.label == break_label)
        ):
            raise InputError(f"target {target!r} has no break {break_label!r}")
    return series


def latest_break_history(
    store: Store | Session, target: str, break_label: str, last: int
) -> BreakSeries:
    """The latest `last` measurements of a break under its target's method (`break_history`
    of them): a bounded read whatever the history's length, for a page's plot."""
    if last < 1:
        raise InputError(f"last: must be at least 1, got {last}")
    with use_session(store, write=False) as session:
        method = _target_method(session, target)
        since = _latest_since(session, target, break_label, method, last)
        return break_history(session, target, break_label, since=since, method=method)


def break_series(
    store: Store | Session,
    *,
    target: str | None = None,
    since: dt.datetime | None = None,
    until: dt.datetime | None = None,
    method: str | None = None,
) -> list[BreakSeries]:
    """A series per break with measurements in the window, by target name and break number;
    each target's of its method (methods.py), or of `method`."""
    with use_session(store, write=False) as session:
        condition = _method_condition(session, target, method)
        if _postgresql(session):
            return packed_break_series(session, target, since, until, condition)
        query = _select(target, None, since, until, with_names=True).order_by(
            Target.name, Break.number, Measurement.scan_time, Measurement.scan_id
        )
        rows = _fetch(session, query.where(condition))
    groups: dict[tuple[str, str], list[Sequence[Any]]] = {}
    for row in rows:
        groups.setdefault((row[0], row[1]), []).append(row[2:])
    return [
        series_of_rows(name, label, group, group[0][-3]) for (name, label), group in groups.items()
    ]


def growth_rates(rows: Iterable[HistoryRow]) -> dict[tuple[str, str], Trend]:
    """Per (target, break label), the trend of its rows (trends.py)."""
    series: dict[tuple[str, str], list[HistoryRow]] = defaultdict(list)
    for row in rows:
        series[(row.target, row.break_label)].append(row)
    trends = {}
    for key, group in series.items():
        group.sort(key=lambda r: r.time)
        # The change's rows where there are any: a reference width common to all of
        # them would move neither the rate nor the changes.
        changed = [r for r in group if r.change_mm is not None]
        t0 = group[0].time
        days = np.array([(r.time - t0).total_seconds() / 86400.0 for r in changed or group])
        if changed:
            trends[key] = fit_trend(
                days,
                np.array([r.change_mm for r in changed]),
                np.array([r.change_sigma_mm for r in changed]),
            )
        else:
            trends[key] = fit_trend(
                days,
                np.array([r.width_mm for r in group]),
                np.array([r.width_sigma_mm for r in group]),
            )
    return trends


def _postgresql(session: Session) -> bool:
    """Whether the series are read packed by the server (packedhistory.py)."""
    return session.get_bind().dialect.name == "postgresql"


def _fetch(session: Session, query: Select[Any]) -> list[tuple[Any, ...]]:
    """The rows as the driver's tuples: the columns need no conversion by SQLAlchemy
    (floats, ints, text; times are converted in bulk), so no Row object is made per row."""
    result = session.connection().execute(query)
    try:
        return result.cursor.fetchall()
    finally:
        result.close()


def _select(
    target: str | None,
    break_label: str | None,
    since: dt.datetime | None,
    until: dt.datetime | None,
    *,
    with_names: bool,
    in_mm: bool = False,
) -> Select[Any]:
    # The time as the driver gives it (ISO text on SQLite), parsed in bulk by numpy
    # rather than one datetime per row by the column type.
    time = type_coerce(Measurement.scan_time, String())
    width, sigma = level_width_columns(Measurement.width_median_m, Measurement.width_sigma_m)
    metres = [width, sigma, Measurement.length_m, Measurement.depth_m]
    change = [Measurement.change_m, Measurement.change_sigma_m]
    reference = [
        func.coalesce(BreakLevel.level_m, _reference.width_median_m, Measurement.width_median_m),
        func.coalesce(
            BreakLevel.level_sigma_m, _reference.width_sigma_m, Measurement.width_sigma_m
        ),
    ]
    # The records also carry the scan's own width (the series' arrays do not).
    own = [Measurement.width_median_m, Measurement.width_sigma_m] if in_mm else []
    columns: list[Any] = [
        time,
        Measurement.scan_id,
        *([c * 1e3 for c in metres] if in_mm else metres),
        *([c * 1e3 for c in change] if in_mm else change),
        Measurement.method,
        *([c * 1e3 for c in reference] if in_mm else reference),
        *[c * 1e3 for c in own],
    ]
    if with_names:
        columns = [Target.name, Break.label, *columns]
    return _filtered(select(*columns), target, break_label, since, until)


def _filtered(
    query: Select[Any],
    target: str | None,
    break_label: str | None,
    since: dt.datetime | None,
    until: dt.datetime | None,
) -> Select[Any]:
    # The scan's time and id are the measurement's own (no join with the scans): one
    # break's rows under one method are then a range of ix_measurements_history.
    query = (
        query.select_from(Measurement)
        .join(Break, Break.id == Measurement.break_id)
        .join(Target, Target.id == Break.target_id)
        .outerjoin(_reference, _reference.id == Measurement.reference_id)
        .outerjoin(
            BreakLevel,
            (BreakLevel.break_id == Measurement.break_id)
            & (BreakLevel.method == Measurement.method),
        )
    )
    if target is not None:
        query = query.where(Target.name == target)
    if break_label is not None:
        query = query.where(Break.label == break_label)
    if since is not None:
        query = query.where(Measurement.scan_time >= as_utc(since, "since"))
    if until is not None:
        query = query.where(Measurement.scan_time < as_utc(until, "until"))
    return query


_reference = aliased(Measurement)


def level_width_columns(width: Any, sigma: Any) -> tuple[Any, Any]:
    """The width and its sigma a record reads (to be selected with BreakLevel joined on
    the break and method): the level plus the change where both are known, the level's
    sigma (which holds a typical scan's change sigma, levels.py); else the scan's own."""
    known = BreakLevel.level_m.is_not(None) & Measurement.change_m.is_not(None)
    return (
        case((known, BreakLevel.level_m + Measurement.change_m), else_=width),
        case((known, BreakLevel.level_sigma_m), else_=sigma),
    )


def _latest_since(
    session: Session, target: str, break_label: str, method: str | None, last: int
) -> dt.datetime | None:
    """The time of the break's `last`-th latest measurement (None when it has fewer):
    `last` entries of ix_measurements_history read backwards."""
    break_id = (
        select(Break.id)
        .join(Target, Target.id == Break.target_id)
        .where(Target.name == target, Break.label == break_label)
        .scalar_subquery()
    )
    found = session.scalar(
        select(Measurement.scan_time)
        .where(Measurement.break_id == break_id, Measurement.method == method)
        .order_by(Measurement.scan_time.desc())
        .offset(last - 1)
        .limit(1)
    )
    return None if found is None else as_utc(found, "scan time")


def _target_method(session: Session, target: str) -> str | None:
    coverage = active_methods(session, [target]).get(target)
    return None if coverage is None else coverage.method


def _method_condition(session: Session, target: str | None, method: str | None) -> Any:
    """Rows of `method`, or of each target's own method."""
    if method is not None:
        return Measurement.method == method
    chosen = active_methods(session, None if target is None else [target])
    if not chosen:
        return false()
    return or_(
        *(and_(Target.name == c.target, Measurement.method == c.method) for c in chosen.values())
    )


def series_of_rows(
    target: str, label: str, rows: Sequence[Sequence[Any]], method: str | None
) -> BreakSeries:
    """One break's BreakSeries from rows of the history SELECT without names, in time
    order: time (ISO text or datetime), scan id, width, sigma, length, depth, change and
    its sigma (m, None where not measured), method, reference width and sigma (m)."""
    if not rows:
        empty = np.zeros(0)
        return BreakSeries(
            target,
            label,
            np.zeros(0, "datetime64[us]"),
            np.zeros(0, np.int64),
            *[empty] * 7,
            method=method,
        )
    times, scans, width, sigma, length, depth, change, change_sigma, _, ref, _ = zip(
        *rows, strict=True
    )

    def mm(values: tuple[float | None, ...]) -> FloatArray:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64) * 1e3

    return BreakSeries(
        target=target,
        break_label=label,
        time=_datetime64(times),
        scan_id=np.array(scans, dtype=np.int64),
        width_mm=mm(width),
        width_sigma_mm=mm(sigma),
        length_mm=mm(length),
        depth_mm=mm(depth),
        change_mm=mm(change),
        change_sigma_mm=mm(change_sigma),
        reference_width_mm=mm(ref),
        method=method,
    )


def _datetime64(values: Sequence[Any]) -> TimeArray:
    """UTC datetime64[us] from the driver's values: ISO text (SQLite) or datetimes.

    The store writes SQLite's times as zone-less UTC text; text that carries an offset
    (rows written by hand, "+00:00") is read through datetime, which applies it."""
    if isinstance(values[0], str):
        text = np.asarray(values, dtype=str)
        offset = (np.char.find(text, "+", 19) >= 0) | (np.char.find(text, "-", 19) >= 0)
        if not offset.any():
            return text.astype("datetime64[us]")
        return _datetime64([dt.datetime.fromisoformat(v) for v in values])
    return np.array(
        [v.astimezone(dt.UTC).replace(tzinfo=None) if v.tzinfo else v for v in values],
        dtype="datetime64[us]",
    )


def _aware(value: dt.datetime) -> dt.datetime:
    return value.astimezone(dt.UTC) if value.tzinfo else value.replace(tzinfo=dt.UTC)
