"""The dashboard's index: a row a target, with its health and the breaks that stand out.

A fleet's index lists targets, not every break (50 targets of 20 breaks would be
a thousand table rows): each row gives the target's health (queries.TargetHealth),
how many breaks it has measured, its widest break and its fastest-widening one,
so that an operator sees where to look and follows the link to the target's own
page for all its breaks. The figures are the stored break summaries' (summaries.py),
never computed a second way: the index reads their width and rate columns alone
(no times, no object a break but the two it names); a target with a break that has
no stored row under its method is read through `queries.break_summaries`, which
computes that break's from its history as the target page does.

Reads only; formats nothing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import and_, select

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import Break, BreakSummaryRow, Target
from crackwatch.daemon.store.thresholds import level_rank
from crackwatch.daemon.store.trends import RateFit
from crackwatch.daemon.web import queries

SUMMARIES = BreakSummaryRow.__table__


@dataclass(frozen=True)
class Standout:
    """A break named on the index: its latest width (mm) and its growth rate."""

    label: str
    width_mm: float
    width_sigma_mm: float
    rate: RateFit


@dataclass(frozen=True)
class TargetRow:
    """A target as the index lists it."""

    health: queries.TargetHealth
    measured: int
    widest: Standout | None
    fastest: Standout | None
    # The highest level of its open alerts, its breaks' and its own (None: none open).
    alert_level: str | None


@dataclass(frozen=True)
class Measured:
    """A target's breaks with measurements under its method: how many, and the two named."""

    count: int = 0
    widest: Standout | None = None
    fastest: Standout | None = None

    @classmethod
    def of(cls, breaks: Sequence[Standout]) -> Measured:
        rates = [b for b in breaks if b.rate.rate_mm_per_day is not None]
        return cls(
            len(breaks),
            max(breaks, key=lambda b: b.width_mm, default=None),
            max(rates, key=lambda b: b.rate.rate_mm_per_day or 0.0, default=None),
        )


def target_rows(
    store: Store,
    intervals_s: Mapping[str, float],
    state_dir: Path | None,
    open_alerts: Sequence[queries.AlertView],
) -> list[TargetRow]:
    """Every target's row, by name; `open_alerts` are the store's open alerts."""
    breaks = measured_breaks(store)
    levels: dict[str, list[str]] = {}
    for a in open_alerts:
        levels.setdefault(a.target, []).append(a.level)
    rows = []
    for h in queries.target_health(store, intervals_s, state_dir):
        m = breaks.get(h.name, Measured())
        level = max(levels.get(h.name, []), key=level_rank, default=None)
        rows.append(TargetRow(h, m.count, m.widest, m.fastest, level))
    return rows


def measured_breaks(store: Store) -> dict[str, Measured]:
    """Each target's breaks with measurements under its method, by target name."""
    with use_session(store, write=False) as session:
        methods = active_methods(session)
        rows = session.execute(
            select(
                Target.name,
                Break.id,
                Break.label,
                SUMMARIES.c.method,
                SUMMARIES.c.width_mm,
                SUMMARIES.c.width_sigma_mm,
                SUMMARIES.c.measurements,
                SUMMARIES.c.rate_mm_per_day,
                SUMMARIES.c.rate_se_mm_per_day,
                SUMMARIES.c.rate_ci95_low_mm_per_day,
                SUMMARIES.c.rate_ci95_high_mm_per_day,
                SUMMARIES.c.rate_sigma_mm_per_day,
            )
            .join(Target, Target.id == Break.target_id)
            .outerjoin(
                SUMMARIES,
                and_(SUMMARIES.c.break_id == Break.id, SUMMARIES.c.method.in_(
                    sorted({c.method for c in methods.values()}) or [""]
                )),
            )
        ).all()  # fmt: skip
    by_target: dict[str, list[Any]] = {}
    kept: dict[int, bool] = {}
    names: dict[int, str] = {}
    for row in rows:
        coverage = methods.get(row[0])
        names[row[1]] = row[0]
        held = coverage is not None and row[3] == coverage.method
        kept[row[1]] = kept.get(row[1], False) or held
        if held:
            by_target.setdefault(row[0], []).append(row)
    found = {}
    for name, own in by_target.items():
        widest = max(own, key=lambda r: r[4])
        rates = [r for r in own if r[7] is not None]
        fastest = max(rates, key=lambda r: r[7]) if rates else None
        found[name] = Measured(
            len(own), _standout(widest), None if fastest is None else _standout(fastest)
        )
    # A break with no row under its target's method: the target read as its page reads it.
    for name in {names[b] for b, held in kept.items() if not held and names[b] in methods}:
        found[name] = Measured.of(
            [
                Standout(b.label, b.width_mm, b.width_sigma_mm, b.rate)
                for b in queries.break_summaries(store, name)
                if b.width_mm is not None and b.width_sigma_mm is not None
            ]
        )
    return found


def _standout(row: Sequence[Any]) -> Standout:
    """A break of a row of `measured_breaks`' SELECT."""
    label, _, width, sigma, n, rate, se, low, high, rate_sigma = row[2:]
    ci = None if low is None or high is None else (low, high)
    return Standout(label, width, sigma, RateFit(n, rate, se, ci, rate_sigma))
