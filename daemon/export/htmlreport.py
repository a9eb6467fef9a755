"""An HTML report of a period: per target its breaks' plots, trend tables and alerts.

One self-contained page (inline SVG and CSS, nothing fetched) that an engineer
can send as it is or print: print CSS keeps each break's plot and table on one
page. The figures are the store's (`history.break_series`, `BreakSeries.trend`)
over the period, the same `crackwatch history --since --until` prints.

Needs Jinja2 (the `web` extra). Reads the store; the CLI writes the file.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.history import BreakSeries, break_series
from crackwatch.daemon.store.trends import Trend, t_quantile
from crackwatch.daemon.web import queries
from crackwatch.daemon.web.svg import fmt_time, width_history_svg
from crackwatch.drivers.errors import InputError

TEMPLATES = Path(__file__).parent / "templates"


@dataclass(frozen=True, eq=False)
class BreakSection:
    series: BreakSeries
    trend: Trend
    plot: str

    def rate_interval(self) -> tuple[float, float] | None:
        spread = self.trend.rate_uncertainty_mm_per_day()
        if self.trend.rate_mm_per_day is None or spread is None:
            return None
        half = t_quantile(self.trend.n - 2) * spread
        return self.trend.rate_mm_per_day - half, self.trend.rate_mm_per_day + half


def html_report(
    store: Store,
    *,
    target: str | None = None,
    since: dt.datetime | None = None,
    until: dt.datetime | None = None,
) -> str:
    """The report page for the period `since <= t < until` (either open)."""
    try:
        import jinja2
    except ImportError:
        raise InputError("the HTML report needs Jinja2: pip install 'crackwatch[web]'") from None
    names = queries.target_names(store)
    if target is not None and target not in names:
        raise InputError(f"no target {target!r} in the store (targets: {', '.join(names)})")
    chosen = [target] if target is not None else names
    sections = []
    for name in chosen:
        breaks = [
            BreakSection(s, s.trend(), width_history_svg(s))
            for s in break_series(store, target=name, since=since, until=until)
            if len(s)
        ]
        raised = [
            a
            for a in queries.alerts(store, target=name)
            if (since is None or a.raised_at >= since) and (until is None or a.raised_at < until)
        ]
        sections.append({"name": name, "breaks": breaks, "alerts": raised})
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=True, trim_blocks=True
    )
    env.globals["fmt_time"] = fmt_time
    return env.get_template("report.html").render(
        targets=sections,
        since=since,
        until=until,
        generated=dt.datetime.now(dt.UTC),
    )
