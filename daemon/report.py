"""Text for people: the history table and CSV, the status page, analysis summaries.

Formatting only; the figures come from the store and the analysis.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crackwatch.daemon.idle import IdleTally
from crackwatch.daemon.store.alerts import AlertRecord
from crackwatch.daemon.store.health import Overdue
from crackwatch.daemon.store.history import HistoryRow, Trend

CSV_FIELDS = (
    "target", "break", "time", "scan", "width_mm", "width_sigma_mm", "length_mm", "depth_mm",
    "change_mm", "change_sigma_mm", "method", "scan_width_mm", "scan_width_sigma_mm",
)  # fmt: skip


def history_csv(rows: Sequence[HistoryRow]) -> str:
    """The history records as CSV, the same rows and keys as `--format json`."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(row.to_json())
    return out.getvalue()


def _trend_line(trend: Trend | None) -> str:
    if trend is None or trend.rate_mm_per_day is None:
        return "trend: too few measurements"
    spread = trend.rate_uncertainty_mm_per_day()
    se = "" if spread is None else f" ± {spread:.3g}"
    ci = (
        ""
        if trend.rate_ci95_mm_per_day is None
        else " (95 % CI {:.3g} to {:.3g})".format(*trend.rate_ci95_mm_per_day)
    )
    previous = (
        ""
        if trend.change_since_previous_mm is None
        else f", since previous {trend.change_since_previous_mm:+.3f}"
        f" ± {trend.change_since_previous_sigma_mm or 0:.3f} mm"
    )
    return (
        f"trend: {trend.rate_mm_per_day:.4g}{se} mm/day{ci} over {trend.n} measurements; "
        f"change since first {trend.change_mm:+.3f} ± {trend.change_sigma_mm:.3f} mm{previous}"
    )


def history_table(
    rows: Sequence[HistoryRow], trends: Mapping[tuple[str, str], Trend] | None = None
) -> str:
    """One block per break: its measurements oldest first, then its trend."""
    if not rows:
        return "no measurements"
    trends = trends or {}
    blocks: dict[tuple[str, str], list[HistoryRow]] = {}
    for row in rows:
        blocks.setdefault((row.target, row.break_label), []).append(row)
    lines: list[str] = []
    header = (
        f"{'time (UTC)':<26} {'scan':>5} {'width mm':>9} {'± mm':>6} "
        f"{'change mm':>10} {'± mm':>6} {'length mm':>10} {'depth mm':>9}"
    )
    for (target, label), block in sorted(blocks.items()):
        methods = ", ".join(sorted({r.method or "?" for r in block}))
        lines += [f"{target} {label} (method {methods})", header]
        lines += [
            f"{r.time.strftime('%Y-%m-%d %H:%M:%S.%f')[:-3]:<26} {r.scan_id:>5} "
            f"{r.width_mm:>9.3f} {r.width_sigma_mm:>6.3f} "
            + (
                f"{'-':>10} {'-':>6} "
                if r.change_mm is None
                else f"{r.change_mm:>+10.3f} {r.change_sigma_mm or 0:>6.3f} "
            )
            + f"{r.length_mm:>10.1f} {r.depth_mm:>9.2f}"
            for r in block
        ]
        lines += [_trend_line(trends.get((target, label))), ""]
    return "\n".join(lines).rstrip()


def analysis_summary(doc: Mapping[str, Any]) -> str:
    """A few lines about an analysis result (the JSON of `analyze`)."""
    ref = doc["reference"]
    lines = [
        f"{doc['scan']['points']} points, alpha {doc['alpha'] * 1e3:.2f} mm, "
        f"{doc['mesh']['faces']} faces, noise {ref['noise_sigma_mm']:.3f} mm, "
        f"spacing {ref['point_spacing_mm']:.2f} mm",
    ]
    lines += [
        f"{b['id']}: width {b['width_mm']['median']:.2f} ± {b['width_mm']['sigma']:.2f} mm "
        f"(max {b['width_mm']['max']:.2f}), length {b['length_mm']:.1f} mm, "
        f"depth {b['depth_mm']:.2f} mm"
        for b in doc["breaks"]
    ]
    if not doc["breaks"]:
        lines.append("no breaks found")
    return "\n".join(lines)


def alerts_text(alerts: Sequence[AlertRecord]) -> str:
    """One line per open alert, newest first."""
    if not alerts:
        return "no open alerts"
    return "\n".join(
        f"{a.level.upper()} alert {a.id}: "
        + " ".join(p for p in (a.target, a.break_label) if p)
        + f" {a.kind}: {a.message} (raised {a.raised_at:%Y-%m-%d %H:%M:%S} UTC"
        + ("" if a.escalated_at is None else f", alarm since {a.escalated_at:%Y-%m-%d %H:%M:%S}")
        + ")"
        for a in alerts
    )


def _disk_use_mb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 1e6


@dataclass(frozen=True)
class StatusReport:
    """What the status page shows.

    Attributes:
        status: one mapping per target (`crackwatch.daemon.store.status.status`).
        state_dir: the state directory.
        alerts: the open alerts.
        intervals_s: the targets' intervals by name (from the configuration; else the
            schedule the daemon last wrote to the store, the status rows' interval_s).
        cycles: per target, its cycles counted by state.
        idle: per target, its idle cycles (the scanner had nothing new).
        database: a database server the scans are recorded in (its URL with the
            password masked, as `Store.location` gives it), None for the state
            directory's own.
        late: the targets with no scan for their N intervals (health.overdue), read
            from the store, so the warning shows even when the daemon is not running.
    """

    status: Sequence[Mapping[str, Any]]
    state_dir: Path
    alerts: Sequence[AlertRecord] = ()
    intervals_s: Mapping[str, float] = field(default_factory=dict)
    cycles: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    idle: Mapping[str, IdleTally] = field(default_factory=dict)
    database: str | None = None
    late: Mapping[str, Overdue] = field(default_factory=dict)


def status_text(report: StatusReport) -> str:
    """The status page: the state directory, one block per target, the open alerts.

    With the targets' intervals it shows each next run: the last scan plus the
    interval, or "due now" when that has passed, and the late targets' warning. Idle
    cycles (the scanner had nothing new) are listed apart from the cycles run.
    """
    state_dir = report.state_dir
    where = "" if report.database is None else f", database {report.database}"
    if not report.status:
        return f"state directory {state_dir}{where}: no targets yet"
    lines = [f"state directory {state_dir}: {_disk_use_mb(state_dir):.1f} MB{where}"]
    for t in report.status:
        lines += _target_lines(t, report)
    lines.append(alerts_text(report.alerts))
    return "\n".join(lines)


def _target_lines(t: Mapping[str, Any], report: StatusReport) -> list[str]:
    """The status page's block of one target."""
    lines = [
        f"{t['target']}: {t['scans']} scans ({t['processed']} processed, "
        f"{t['failed']} failed, {t['kept']} waiting), last scan {t['last_scan'] or '-'}, "
        f"{t['breaks']} breaks"
    ]
    states = report.cycles.get(t["target"])
    if states:
        lines.append(
            "  cycles: " + ", ".join(f"{n} {state}" for state, n in sorted(states.items()))
        )
    tally = report.idle.get(t["target"])
    if tally is not None:
        lines.append(
            f"  idle cycles: {tally.cycles} (nothing new from the scanner), latest "
            f"{tally.last:%Y-%m-%d %H:%M:%S} UTC"
        )
    interval = report.intervals_s.get(t["target"], t.get("interval_s"))
    if interval is not None and t["last_scan"]:
        last = dt.datetime.fromisoformat(t["last_scan"])
        due = last + dt.timedelta(seconds=interval)
        now = dt.datetime.now(dt.UTC)
        when = "due now" if due <= now else due.isoformat()
        lines.append(f"  next run: {when}")
    overdue = report.late.get(t["target"])
    if overdue is not None:
        lines.append(f"  WARNING: no scan for {overdue.intervals:.1f} intervals ({overdue.since})")
    if t.get("method"):
        reprocess = (
            ""
            if t["method_scans"] == t["measured_scans"]
            else f"; crackwatch reprocess --target {t['target']} measures the rest"
        )
        lines.append(
            f"  method {t['method']}: {t['method_scans']} of {t['measured_scans']} "
            f"measured scans{reprocess}"
        )
    if t.get("last_error"):
        lines.append(f"  last failure: {t['last_error']}")
    return lines
