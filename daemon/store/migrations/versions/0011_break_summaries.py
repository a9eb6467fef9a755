"""Each break's summary (latest figures and growth rate under a method), a row a break.

A page that lists every break reads one row a break instead of every measurement
(summaries.py keeps the rows). The rows of existing breaks are computed here, under
each target's method (the rule of methods.py over the target_methods counts), from
the measurements as `history.break_history` reads them and with the same trend
(`BreakSeries.trend`), so an upgraded store reads as one written since.

What the backfill computes is frozen here as this revision made it (the series'
trend widths, the robust rate of trends.py): a later change to the application's
trend does not change what this migration writes; the daemon refreshes the rows
it measures from then on.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-21
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic import op
from scipy import stats

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None

# One break's measurements under one method as history.py selects them, oldest first.
HISTORY = sa.text(
    "SELECT m.scan_time, m.scan_id, m.width_median_m, m.width_sigma_m, m.length_m, "
    "m.depth_m, m.change_m, m.change_sigma_m, m.method, "
    "COALESCE(r.width_median_m, m.width_median_m), COALESCE(r.width_sigma_m, m.width_sigma_m) "
    "FROM measurements m LEFT OUTER JOIN measurements r ON r.id = m.reference_id "
    "WHERE m.break_id = :break_id AND m.method = :method ORDER BY m.scan_time, m.scan_id"
)
# Each target's method: the one that measured most scans, the newest on a tie.
METHODS = sa.text(
    "SELECT target_id, method FROM target_methods ORDER BY target_id, scans, first_measurement_id"
)


def _summaries_table() -> sa.Table:
    return sa.table(
        "break_summaries",
        sa.column("break_id", sa.Integer),
        sa.column("method", sa.String),
        sa.column("measurements", sa.Integer),
        sa.column("last_scan_id", sa.Integer),
        sa.column("last_time", sa.DateTime(timezone=True)),
        *(
            sa.column(name, sa.Float)
            for name in (
                "width_mm",
                "width_sigma_mm",
                "length_mm",
                "depth_mm",
                "rate_mm_per_day",
                "rate_se_mm_per_day",
                "rate_ci95_low_mm_per_day",
                "rate_ci95_high_mm_per_day",
                "rate_sigma_mm_per_day",
            )
        ),
    )


def upgrade() -> None:
    op.create_table(
        "break_summaries",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("break_id", sa.Integer, sa.ForeignKey("breaks.id"), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("measurements", sa.Integer, nullable=False),
        sa.Column("last_scan_id", sa.Integer, sa.ForeignKey("scans.id"), nullable=False),
        sa.Column("last_time", sa.DateTime(timezone=True), nullable=False),
        sa.Column("width_mm", sa.Float, nullable=False),
        sa.Column("width_sigma_mm", sa.Float, nullable=False),
        sa.Column("length_mm", sa.Float, nullable=False),
        sa.Column("depth_mm", sa.Float, nullable=False),
        sa.Column("rate_mm_per_day", sa.Float),
        sa.Column("rate_se_mm_per_day", sa.Float),
        sa.Column("rate_ci95_low_mm_per_day", sa.Float),
        sa.Column("rate_ci95_high_mm_per_day", sa.Float),
        sa.Column("rate_sigma_mm_per_day", sa.Float),
        sa.UniqueConstraint("break_id", "method", name="uq_break_summaries_break_method"),
    )
    _backfill(op.get_bind())


def _backfill(conn: sa.Connection) -> None:
    """A summary for every break with measurements under its target's method."""
    # Ordered so that the last row of a target is its method.
    methods = dict(conn.execute(METHODS).all())
    table = _summaries_table()
    breaks = conn.execute(sa.text("SELECT id, target_id FROM breaks ORDER BY id")).all()
    for break_id, target_id in breaks:
        method = methods.get(target_id)
        if method is None:
            continue
        rows = conn.execute(HISTORY, {"break_id": break_id, "method": method}).all()
        if rows:
            values = frozen_summary_values(rows, method)
            conn.execute(table.insert(), [{"break_id": break_id, **values}])


# ---- the summary of one break's rows, frozen as this revision computed it ---------------

CONFIDENCE = 0.95
HUBER_K = 1.345
MAX_ITERATIONS = 50
MAD_TO_SIGMA = 1.4826


def _times_us(values: Sequence[Any]) -> np.ndarray:
    """Microseconds since 1970 (UTC) of the rows' times: ISO text (SQLite) or datetimes."""
    out = []
    for v in values:
        when = dt.datetime.fromisoformat(v) if isinstance(v, str) else v
        when = when.replace(tzinfo=dt.UTC) if when.tzinfo is None else when.astimezone(dt.UTC)
        out.append(_us(when))
    return np.array(out, dtype=np.int64)


def _us(when: dt.datetime) -> int:
    delta = when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (delta.days * 86400 + delta.seconds) * 1_000_000 + delta.microseconds


def frozen_summary_values(rows: Sequence[Any], method: str) -> dict[str, Any]:
    """The break_summaries columns (without the break's id) of a break's rows of HISTORY."""
    times, scans, width, sigma, length, depth, change, change_sigma, _, ref, _ = zip(
        *rows, strict=True
    )

    def mm(values: tuple[float | None, ...]) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64) * 1e3

    us = _times_us(times)
    days = (us - us[0]).astype(np.float64) / 86400e6
    width_mm, sigma_mm, change_mm = mm(width), mm(sigma), mm(change)
    change_sigma_mm, ref_mm = mm(change_sigma), mm(ref)
    measured = np.isfinite(change_mm)
    if np.count_nonzero(measured) >= 2:
        t_days = days[measured]
        t_width = ref_mm[measured] + change_mm[measured]
        t_sigma = change_sigma_mm[measured]
    else:
        t_days, t_width, t_sigma = days, width_mm, sigma_mm
    if np.any(np.diff(t_days) < 0):
        order = np.argsort(t_days, kind="stable")
        t_days, t_width, t_sigma = t_days[order], t_width[order], t_sigma[order]
    rate, se, ci, rate_sigma = _robust_rate(t_days, t_width, t_sigma)
    last = dt.datetime(1970, 1, 1, tzinfo=dt.UTC) + dt.timedelta(microseconds=int(us[-1]))
    return {
        "method": method,
        "measurements": len(t_days),
        "last_scan_id": int(scans[-1]),
        "last_time": last,
        "width_mm": float(width_mm[-1]),
        "width_sigma_mm": float(sigma_mm[-1]),
        "length_mm": float(mm(length)[-1]),
        "depth_mm": float(mm(depth)[-1]),
        "rate_mm_per_day": rate,
        "rate_se_mm_per_day": se,
        "rate_ci95_low_mm_per_day": None if ci is None else ci[0],
        "rate_ci95_high_mm_per_day": None if ci is None else ci[1],
        "rate_sigma_mm_per_day": rate_sigma,
    }


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.einsum("i,i->", a, b))


def _weighted_line(
    days: np.ndarray, width: np.ndarray, weight: np.ndarray
) -> tuple[float, np.ndarray]:
    total = float(weight.sum())
    t_mean = _dot(weight, days) / total
    w_mean = _dot(weight, width) / total
    dt_ = days - t_mean
    rate = _dot(weight, dt_ * (width - w_mean)) / _dot(weight, dt_**2)
    return rate, width - w_mean - rate * dt_


def _robust_rate(
    days: np.ndarray, width: np.ndarray, sigma_in: np.ndarray
) -> tuple[float | None, float | None, tuple[float, float] | None, float | None]:
    """(rate, standard error, 95 % interval, propagated sigma): weighted least squares
    with Huber's weights, the residuals' scale from their MAD when that exceeds the sigmas."""
    n = len(days)
    centred = days - days.mean()
    if n < 2 or not _dot(centred, centred) > 0.0:
        return None, None, None, None
    positive = sigma_in[sigma_in > 0]
    floor = float(np.median(positive)) if len(positive) else 1.0
    sigma = np.where(sigma_in > 0, sigma_in, floor)
    base = 1.0 / sigma**2
    huber = np.ones(n)
    for _ in range(MAX_ITERATIONS):
        rate, residual = _weighted_line(days, width, base * huber)
        if n < 3:
            break
        z = np.abs(residual) / sigma
        scale = max(1.0, MAD_TO_SIGMA * float(np.median(np.abs(z - np.median(z)))))
        updated = np.minimum(1.0, HUBER_K * scale / np.maximum(z, 1e-12))
        if np.allclose(updated, huber, atol=1e-6):
            break
        huber = updated
    weight = base * huber
    rate, residual = _weighted_line(days, width, weight)
    t_mean = _dot(weight, days) / float(weight.sum())
    sxx = _dot(weight, (days - t_mean) ** 2)
    rate_sigma = float(np.sqrt(np.sum((weight * (days - t_mean) * sigma) ** 2))) / sxx
    if n < 3:
        return rate, None, None, rate_sigma
    se = math.sqrt(_dot(weight, residual**2) / (n - 2) / sxx)
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 2)) * se
    return rate, se, (rate - half, rate + half), rate_sigma


def downgrade() -> None:
    op.drop_table("break_summaries")
