"""The dashboard's index: a row a target, with its health and the breaks that stand out.

A fleet's index lists targets, not every break (50 targets of 20 breaks would be
a thousand table rows): each row gives the target's health (queries.TargetHealth),
how many breaks it has measured, its widest break and its fastest-widening one,
so that an operator sees where to look and follows the link to the target's own
page for all its breaks. The figures are the break summaries' (queries.py), never
computed a second way.

Reads only, through queries.py; formats nothing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.thresholds import level_rank
from crackwatch.daemon.web import queries


@dataclass(frozen=True)
class TargetRow:
    """A target as the index lists it."""

    health: queries.TargetHealth
    measured: int
    widest: queries.BreakSummary | None
    fastest: queries.BreakSummary | None
    # The highest level of its open alerts, its breaks' and its own (None: none open).
    alert_level: str | None


def target_row(
    health: queries.TargetHealth,
    breaks: Sequence[queries.BreakSummary],
    open_alerts: Sequence[queries.AlertView],
) -> TargetRow:
    """A target's row from its health, its breaks' summaries and its open alerts."""
    widths = [b for b in breaks if b.width_mm is not None]
    rates = [b for b in breaks if b.rate.rate_mm_per_day is not None]
    levels = [a.level for a in open_alerts]
    return TargetRow(
        health=health,
        measured=len(breaks),
        widest=max(widths, key=lambda b: b.width_mm or 0.0, default=None),
        fastest=max(rates, key=lambda b: b.rate.rate_mm_per_day or 0.0, default=None),
        alert_level=max(levels, key=level_rank, default=None),
    )


def target_rows(
    store: Store,
    intervals_s: Mapping[str, float],
    state_dir: Path | None,
    open_alerts: Sequence[queries.AlertView],
) -> list[TargetRow]:
    """Every target's row, by name; `open_alerts` are the store's open alerts."""
    breaks = queries.summaries_by_target(store)
    alerts: dict[str, list[queries.AlertView]] = {}
    for a in open_alerts:
        alerts.setdefault(a.target, []).append(a)
    return [
        target_row(h, breaks.get(h.name, []), alerts.get(h.name, []))
        for h in queries.target_health(store, intervals_s, state_dir)
    ]
