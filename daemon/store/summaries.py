"""Each break's summary, kept in the store: its latest figures and its growth rate over all
its measurements under one method, so that a page listing every break reads a row a break.

The figures are those of the store's history API, never computed a second way:
the break's series under a method (`history.break_history`), its last
measurement, and `BreakSeries.trend().rate_fit()` (`summary_values`).

Who keeps them: `record_measurements` deletes the rows of the breaks it
measures under its method, so no row is ever older than the measurements; the
daemon refreshes the breaks of each scan in the transaction that records it
(`refresh_scan`), reprocessing refreshes the target's breaks under the new
method in its own transaction (`refresh_target`), `crackwatch db copy` copies
the rows as they are, and a daemon fills on start what is missing
(`refresh_missing`: a store written by another tool). `break_summaries` reads
them, each target's under its method (methods.py), with the highest level of
each break's open alerts; a break that has measurements but no row is
computed from its history there.

Writes only the break_summaries table.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import delete, insert, select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.breakseries import BreakSeries
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.history import break_history
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import (
    Alert,
    Break,
    BreakSummaryRow,
    Measurement,
    Target,
    as_utc,
)
from crackwatch.daemon.store.thresholds import level_rank
from crackwatch.daemon.store.trends import RateFit

SUMMARIES = BreakSummaryRow.__table__


@dataclass(frozen=True)
class BreakFigures:
    """A break of a target with its latest measurement (mm), its growth rate over all its
    measurements under `method` (mm/day), and the highest level of its open alerts."""

    target: str
    label: str
    status: str
    first_seen: dt.datetime
    last_seen: dt.datetime
    method: str
    width_mm: float
    width_sigma_mm: float
    length_mm: float
    depth_mm: float
    last_scan_id: int
    rate: RateFit
    alert_level: str | None = None


def summary_values(series: BreakSeries) -> dict[str, Any] | None:
    """The break_summaries columns (without the break's id) of a series; None if empty."""
    if len(series) == 0 or series.method is None:
        return None
    rate = series.trend().rate_fit()
    ci = rate.rate_ci95_mm_per_day
    return {
        "method": series.method,
        "measurements": rate.n,
        "last_scan_id": int(series.scan_id[-1]),
        "last_time": series.time[-1].astype("datetime64[us]").item().replace(tzinfo=dt.UTC),
        "width_mm": float(series.width_mm[-1]),
        "width_sigma_mm": float(series.width_sigma_mm[-1]),
        "length_mm": float(series.length_mm[-1]),
        "depth_mm": float(series.depth_mm[-1]),
        "rate_mm_per_day": rate.rate_mm_per_day,
        "rate_se_mm_per_day": rate.rate_se_mm_per_day,
        "rate_ci95_low_mm_per_day": None if ci is None else ci[0],
        "rate_ci95_high_mm_per_day": None if ci is None else ci[1],
        "rate_sigma_mm_per_day": rate.rate_sigma_mm_per_day,
    }


def refresh_breaks(store: Store | Session, break_ids: Iterable[int], method: str) -> int:
    """Compute and store the summaries of the breaks `break_ids` under `method` from their
    histories; how many rows were stored (a break with no measurement by it has none)."""
    ids = sorted(set(break_ids))
    if not ids:
        return 0
    with use_session(store, write=True) as session:
        names = session.execute(
            select(Break.id, Target.name, Break.label)
            .join(Target, Target.id == Break.target_id)
            .where(Break.id.in_(ids))
        ).all()
        rows = []
        for break_id, target, label in names:
            values = summary_values(break_history(session, target, label, method=method))
            if values is not None:
                rows.append({"break_id": break_id, **values})
        session.execute(
            delete(SUMMARIES).where(SUMMARIES.c.break_id.in_(ids), SUMMARIES.c.method == method)
        )
        if rows:
            session.execute(insert(SUMMARIES), rows)
        return len(rows)


def refresh_scan(store: Store | Session, scan_id: int, method: str) -> int:
    """Refresh the summaries of the breaks `method` measured in scan `scan_id`."""
    with use_session(store, write=True) as session:
        ids = session.scalars(
            select(Measurement.break_id).where(
                Measurement.scan_id == scan_id, Measurement.method == method
            )
        ).all()
        return refresh_breaks(session, ids, method)


def refresh_target(store: Store | Session, target: str, method: str) -> int:
    """Refresh every break of `target` under `method` (reprocessing measured them all)."""
    with use_session(store, write=True) as session:
        ids = session.scalars(
            select(Break.id).join(Target, Target.id == Break.target_id).where(Target.name == target)
        ).all()
        return refresh_breaks(session, ids, method)


def refresh_missing(store: Store | Session, targets: Sequence[str] | None = None) -> int:
    """Fill the summaries the breaks of `targets` (or of all) lack under their target's
    method; how many were stored."""
    with use_session(store, write=True) as session:
        methods = active_methods(session, targets)
        done = 0
        for name, coverage in methods.items():
            have = select(SUMMARIES.c.break_id).where(SUMMARIES.c.method == coverage.method)
            ids = session.scalars(
                select(Break.id)
                .join(Target, Target.id == Break.target_id)
                .where(Target.name == name, Break.id.not_in(have))
            ).all()
            done += refresh_breaks(session, ids, coverage.method)
        return done


def break_summaries(
    store: Store | Session, target: str | None = None, label: str | None = None
) -> list[BreakFigures]:
    """The breaks of every target (or of `target`, or its break `label`) with measurements
    under their target's method, by target name then break number: a row a break."""
    query = (
        select(
            Target.name,
            Break.id,
            Break.label,
            Break.status,
            Break.first_seen,
            Break.last_seen,
            *SUMMARIES.columns,
        )
        .join(Target, Target.id == Break.target_id)
        .outerjoin(SUMMARIES, SUMMARIES.c.break_id == Break.id)
        .order_by(Target.name, Break.number)
    )
    if target is not None:
        query = query.where(Target.name == target)
    if label is not None:
        query = query.where(Break.label == label)
    with use_session(store, write=False) as session:
        methods = active_methods(session, None if target is None else [target])
        rows = session.execute(query).all()
        # A break's rows, one a method: the target's is picked (none: computed from history).
        by_break: dict[int, tuple[str, Sequence[Any], dict[str, Any]]] = {}
        for row in rows:
            name, break_id, *head = row[:6]
            entry = by_break.setdefault(break_id, (name, head, {}))
            if row.method is not None:
                entry[2][row.method] = row
        levels = _open_levels(session, set(by_break))
        out: list[BreakFigures] = []
        for break_id, (name, head, kept) in by_break.items():
            coverage = methods.get(name)
            if coverage is None:
                continue
            figures = _figures(session, name, head, kept.get(coverage.method), coverage.method)
            if figures is not None:
                out.append(_with_level(figures, levels.get(break_id)))
        return out


def _figures(
    session: Session, target: str, head: Sequence[Any], kept: Any, method: str
) -> BreakFigures | None:
    """A break's figures from its summary row (`kept`: a row with the summaries' columns),
    or computed from its history when it has none."""
    label, status, first_seen, last_seen = head
    if kept is None:
        values = summary_values(break_history(session, target, label, method=method))
        if values is None:
            return None
    else:
        values = kept._mapping
    low, high = values["rate_ci95_low_mm_per_day"], values["rate_ci95_high_mm_per_day"]
    return BreakFigures(
        target=target,
        label=label,
        status=status,
        first_seen=as_utc(first_seen, "first_seen"),
        last_seen=as_utc(last_seen, "last_seen"),
        method=values["method"],
        width_mm=values["width_mm"],
        width_sigma_mm=values["width_sigma_mm"],
        length_mm=values["length_mm"],
        depth_mm=values["depth_mm"],
        last_scan_id=values["last_scan_id"],
        rate=RateFit(
            n=values["measurements"],
            rate_mm_per_day=values["rate_mm_per_day"],
            rate_se_mm_per_day=values["rate_se_mm_per_day"],
            rate_ci95_mm_per_day=None if low is None or high is None else (low, high),
            rate_sigma_mm_per_day=values["rate_sigma_mm_per_day"],
        ),
    )


def _with_level(figures: BreakFigures, level: str | None) -> BreakFigures:
    if level is None:
        return figures
    return BreakFigures(**{**figures.__dict__, "alert_level": level})


def _open_levels(session: Session, break_ids: set[int]) -> dict[int, str]:
    """The highest level of each break's open alerts (neither acknowledged nor cleared)."""
    if not break_ids:
        return {}
    query = select(Alert.break_id, Alert.level).where(
        Alert.break_id.is_not(None),
        Alert.acknowledged_at.is_(None),
        Alert.cleared_at.is_(None),
    )
    levels: dict[int, str] = {}
    for break_id, level in session.execute(query):
        held = levels.get(break_id)
        if break_id in break_ids and (held is None or level_rank(level) > level_rank(held)):
            levels[break_id] = level
    return levels
