"""Method versions, cross-sections and width changes on the measurements.

- measurements.method: the measurement method's version (measure.METHOD_VERSION)
  that made the row; rows made before this revision get "1", the method that
  made them. A scan may now hold one row per break and method, so the unique
  (break, scan) becomes (break, scan, method): reprocessing adds rows under a
  new method beside the old ones.
- measurements.cross_section: the break's binned cross-section (packing.py),
  which the next scans' width changes are measured against; NULL for rows
  made before it.
- measurements.change_m, change_sigma_m, reference_id: the width change since
  the break's reference measurement (its first under the same method), its
  standard uncertainty, and that reference; NULL where no change was measured.

- breaks lose fit_origin_day and the fit_* running sums: the growth rate is now
  a robust fit over the break's changes (trends.py), which no running sum
  gives; downgrading computes them again from the history, as 0004 did
  (written out here, so that it keeps producing revision-0004 data).

Downgrading refuses a database holding more than one method (revision 0006
keeps one row per break and scan) rather than deleting rows.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-21
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic import op

from crackwatch.drivers.errors import StoreError

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

FIRST_METHOD = "1"
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
_SUMS = ("t", "tt", "w", "ww", "tw", "ss", "tss", "tts")


def upgrade() -> None:
    with op.batch_alter_table("measurements") as batch:
        batch.add_column(
            sa.Column("method", sa.String(32), nullable=False, server_default=FIRST_METHOD)
        )
        batch.add_column(sa.Column("cross_section", sa.LargeBinary))
        batch.add_column(sa.Column("change_m", sa.Float))
        batch.add_column(sa.Column("change_sigma_m", sa.Float))
        batch.add_column(
            sa.Column(
                "reference_id",
                sa.Integer,
                sa.ForeignKey("measurements.id", name="fk_measurements_reference_id"),
            )
        )
        batch.drop_constraint("uq_measurements_break_scan", type_="unique")
        batch.create_unique_constraint(
            "uq_measurements_break_scan_method", ["break_id", "scan_id", "method"]
        )
    with op.batch_alter_table("measurements") as batch:
        batch.alter_column("method", server_default=None)
    with op.batch_alter_table("breaks") as batch:
        for name in ("origin_day", "n", *_SUMS):
            batch.drop_column(f"fit_{name}")


def downgrade() -> None:
    conn = op.get_bind()
    methods = [r[0] for r in conn.execute(sa.text("SELECT DISTINCT method FROM measurements"))]
    if len(methods) > 1:
        raise StoreError(
            f"the measurements hold methods {', '.join(sorted(methods))}; revision 0006 keeps "
            "one measurement per break and scan, so going back would delete rows"
        )
    with op.batch_alter_table("measurements") as batch:
        batch.drop_constraint("uq_measurements_break_scan_method", type_="unique")
        batch.create_unique_constraint("uq_measurements_break_scan", ["break_id", "scan_id"])
        batch.drop_constraint("fk_measurements_reference_id", type_="foreignkey")
        for name in ("reference_id", "change_sigma_m", "change_m", "cross_section", "method"):
            batch.drop_column(name)
    with op.batch_alter_table("breaks") as batch:
        batch.add_column(sa.Column("fit_origin_day", sa.Float))
        batch.add_column(sa.Column("fit_n", sa.Integer, nullable=False, server_default="0"))
        for name in _SUMS:
            batch.add_column(sa.Column(f"fit_{name}", sa.Float, nullable=False, server_default="0"))
    _fill_fit_sums()


def _days(value: Any) -> float:
    """Days since 1970 of a stored time (naive means UTC, as the store writes it)."""
    if isinstance(value, str):
        value = dt.datetime.fromisoformat(value)
    if value.tzinfo is None:
        value = value.replace(tzinfo=dt.UTC)
    return (value - _EPOCH).total_seconds() / 86400.0


def _fill_fit_sums() -> None:
    """Each break's sums over its measurements, the origin at its first one (by scan time)."""
    conn = op.get_bind()
    rows = conn.execute(
        sa.text(
            "SELECT m.break_id, s.time, m.width_median_m, m.width_sigma_m "
            "FROM measurements m JOIN scans s ON s.id = m.scan_id "
            "ORDER BY m.break_id, s.time, s.id"
        )
    ).fetchall()
    if not rows:
        return
    break_ids = np.array([r[0] for r in rows])
    days = np.array([_days(r[1]) for r in rows])
    width = np.array([r[2] for r in rows], dtype=np.float64) * 1e3
    ss = (np.array([r[3] for r in rows], dtype=np.float64) * 1e3) ** 2
    starts = np.flatnonzero(np.r_[True, break_ids[1:] != break_ids[:-1]])
    ends = np.r_[starts[1:], len(rows)]
    updates = []
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        t, w, s2 = days[a:b] - days[a], width[a:b], ss[a:b]
        sums = (t.sum(), t @ t, w.sum(), w @ w, t @ w, s2.sum(), t @ s2, (t * t) @ s2)
        updates.append(
            {
                "id": int(break_ids[a]),
                "origin": float(days[a]),
                "n": b - a,
                **{name: float(v) for name, v in zip(_SUMS, sums, strict=True)},
            }
        )
    setter = ", ".join(f"fit_{name} = :{name}" for name in _SUMS)
    conn.execute(
        sa.text(f"UPDATE breaks SET fit_origin_day = :origin, fit_n = :n, {setter} WHERE id = :id"),
        updates,
    )
