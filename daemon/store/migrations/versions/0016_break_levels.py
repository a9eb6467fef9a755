"""Each break's width level: its reference-scan width pooled over its scans, a row a
break and method (levels.py).

The rows of existing breaks are computed here from their measurements with a measured
change, as record_measurements adds them; each break summary's width becomes its last
measurement's level plus change, as history reads it now (its rate is unchanged: a
level common to the series moves no rate). A downgrade drops the summaries, which the
readers then compute from the history.

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-21
"""

from __future__ import annotations

import math

import sqlalchemy as sa
from alembic import op
from scipy import stats

revision = "0016"
down_revision = "0015"
branch_labels = None
depends_on = None

# Each measurement with a change: its break, method, width, change and their sigmas.
CONTRIBUTIONS = sa.text(
    "SELECT break_id, method, width_median_m, width_sigma_m, change_m, change_sigma_m "
    "FROM measurements WHERE change_m IS NOT NULL AND change_sigma_m IS NOT NULL "
    "ORDER BY break_id, method, id"
)


def _sums(width: float, sigma: float, change: float, change_sigma: float) -> list[float] | None:
    """One scan's [n, sum(1/v), sum(x/v), sum(x^2/v)]; None where it has no weight."""
    variance = sigma**2 + change_sigma**2
    x = width - change
    if not (math.isfinite(x) and math.isfinite(variance) and variance > 0):
        return None
    return [1.0, 1.0 / variance, x / variance, x * x / variance]


def _level(sums: list[float]) -> tuple[float, float]:
    """The weighted mean and the larger of the scans' typical sigma and the scatter's
    standard error (widened by Student's t to a 95 % interval's half over 1.96)."""
    n, inverse, weighted, square = sums
    level = weighted / inverse
    own = math.sqrt(n / inverse)
    if n < 2:
        return level, own
    se = math.sqrt(max(square - level * weighted, 0.0) / ((n - 1) * inverse))
    return level, max(own, se * float(stats.t.ppf(0.975, n - 1)) / float(stats.norm.ppf(0.975)))


def _levels_table() -> sa.Table:
    return sa.table(
        "break_levels",
        sa.column("break_id", sa.Integer),
        sa.column("method", sa.String),
        sa.column("n", sa.Integer),
        *(
            sa.column(name, sa.Float)
            for name in (
                "inverse_sum",
                "weighted_sum",
                "square_sum",
                "level_m",
                "level_sigma_m",
            )
        ),
    )


def upgrade() -> None:
    op.create_table(
        "break_levels",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("break_id", sa.Integer, sa.ForeignKey("breaks.id"), nullable=False),
        sa.Column("method", sa.String(32), nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("inverse_sum", sa.Float, nullable=False),
        sa.Column("weighted_sum", sa.Float, nullable=False),
        sa.Column("square_sum", sa.Float, nullable=False),
        sa.Column("level_m", sa.Float, nullable=False),
        sa.Column("level_sigma_m", sa.Float, nullable=False),
        sa.UniqueConstraint("break_id", "method", name="uq_break_levels_break_method"),
    )
    bind = op.get_bind()
    levels: dict[tuple[int, str], list[float]] = {}
    for break_id, method, width, sigma, change, change_sigma in bind.execute(CONTRIBUTIONS):
        one = _sums(width, sigma, change, change_sigma)
        if one is None:
            continue
        key = (int(break_id), str(method))
        total = levels.setdefault(key, [0.0, 0.0, 0.0, 0.0])
        for k in range(4):
            total[k] += one[k]
    if levels:
        op.bulk_insert(
            _levels_table(),
            [
                {
                    "break_id": break_id,
                    "method": method,
                    "n": int(sums[0]),
                    "inverse_sum": sums[1],
                    "weighted_sum": sums[2],
                    "square_sum": sums[3],
                    "level_m": _level(sums)[0],
                    "level_sigma_m": _level(sums)[1],
                }
                for (break_id, method), sums in levels.items()
            ],
        )
    _summaries_at_levels(bind)


# Each summary's last measurement, where its break has a level and the change is known.
SUMMARY_LEVELS = sa.text(
    "SELECT s.id, 1000.0 * (l.level_m + m.change_m), 1000.0 * l.level_sigma_m "
    "FROM break_summaries s "
    "JOIN measurements m ON m.break_id = s.break_id AND m.method = s.method "
    "AND m.scan_id = s.last_scan_id "
    "JOIN break_levels l ON l.break_id = s.break_id AND l.method = s.method "
    "WHERE m.change_m IS NOT NULL"
)
SET_SUMMARY = sa.text(
    "UPDATE break_summaries SET width_mm = :width, width_sigma_mm = :sigma WHERE id = :id"
)


def _summaries_at_levels(bind: sa.Connection) -> None:
    rows = [
        {"id": int(i), "width": float(w), "sigma": float(s)}
        for i, w, s in bind.execute(SUMMARY_LEVELS)
    ]
    if rows:
        bind.execute(SET_SUMMARY, rows)


def downgrade() -> None:
    op.execute("DELETE FROM break_summaries")
    op.drop_table("break_levels")
