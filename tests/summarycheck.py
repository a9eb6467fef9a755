"""The check every writer's test makes of the break summaries: each stored row is what the
break's history gives (`history.break_history(...).trend()`), computed here the slow way."""

from __future__ import annotations

import math

from sqlalchemy import select

from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.history import break_history
from crackwatch.daemon.store.methods import active_methods
from crackwatch.daemon.store.models import Break, BreakSummaryRow, Target


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def assert_summaries_match(store: Store, *, complete: bool = True) -> int:
    """Every stored summary equals its break's history under its method; with `complete`,
    every break with measurements under its target's method has one. How many rows."""
    with store.session() as s:
        rows = s.execute(
            select(Target.name, Break.label, BreakSummaryRow)
            .join(Break, Break.id == BreakSummaryRow.break_id)
            .join(Target, Target.id == Break.target_id)
        ).all()
        breaks = s.execute(
            select(Target.name, Break.label).join(Target, Target.id == Break.target_id)
        ).all()
    methods = active_methods(store)
    stored = {(name, label, row.method): row for name, label, row in rows}
    for (name, label, method), row in stored.items():
        series = break_history(store, name, label, method=method)
        rate = series.trend().rate_fit()
        assert row.measurements == len(series) == rate.n, (name, label)
        assert row.last_scan_id == int(series.scan_id[-1])
        assert row.last_time == series.datetimes()[-1]
        for got, want in [
            (row.width_mm, float(series.width_mm[-1])),
            (row.width_sigma_mm, float(series.width_sigma_mm[-1])),
            (row.length_mm, float(series.length_mm[-1])),
            (row.depth_mm, float(series.depth_mm[-1])),
            (row.rate_mm_per_day, rate.rate_mm_per_day),
            (row.rate_se_mm_per_day, rate.rate_se_mm_per_day),
            (row.rate_sigma_mm_per_day, rate.rate_sigma_mm_per_day),
            (row.rate_ci95_low_mm_per_day, None if rate.rate_ci95_mm_per_day is None
             else rate.rate_ci95_mm_per_day[0]),
        ]:  # fmt: skip
            assert _close(got, want), (name, label, got, want)
    if complete:
        for name, label in breaks:
            if name in methods and len(break_history(store, name, label)):
                assert (name, label, methods[name].method) in stored, (name, label)
    return len(stored)
