"""Packed centrelines and width profiles; running fit sums on the breaks.

- measurements.centerline and width_profile_m, and breaks.centerline, go from
  JSON text to packed int32 (micrometres, tenths of a micrometre): the bytes
  of packing.py, converted row by row in chunks;
- breaks get fit_origin_day and the fit_* sums of trends.FitSums over their
  measurements, computed here from the history, so the alert check needs no
  history afterwards.

The encoding and the sums are written out here rather than imported, so this
revision keeps producing revision-0004 data whatever those modules become.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-12
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

CHUNK = 5000
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
_SUMS = ("t", "tt", "w", "ww", "tw", "ss", "tss", "tts")
# (table, column, unit in metres, values per point)
_PACKED = (
    ("measurements", "centerline", 1e-6, 3),
    ("measurements", "width_profile_m", 1e-7, 1),
    ("breaks", "centerline", 1e-6, 3),
)


def _pack(value: Any, unit_m: float) -> bytes | None:
    if value is None:
        return None
    if isinstance(value, str):
        value = json.loads(value)
    return np.rint(np.asarray(value, dtype=np.float64).reshape(-1) / unit_m).astype("<i4").tobytes()


def _unpack(value: Any, unit_m: float, per_point: int) -> str | None:
    if value is None:
        return None
    values = np.frombuffer(bytes(value), dtype="<i4") * unit_m
    decimals = round(-np.log10(unit_m))
    shaped = values.reshape(-1, 3) if per_point == 3 else values
    return json.dumps(np.round(shaped, decimals).tolist())


def _chunks(conn: sa.Connection, table: str, columns: list[str]) -> Iterator[list[Any]]:
    """The rows of `table` (id first), CHUNK at a time by id, so memory stays flat."""
    last = -1
    while True:
        rows = conn.execute(
            sa.text(
                f"SELECT id, {', '.join(columns)} FROM {table} WHERE id > :last "
                f"ORDER BY id LIMIT {CHUNK}"
            ),
            {"last": last},
        ).fetchall()
        if not rows:
            return
        yield rows
        last = rows[-1][0]


def _convert(table: str, columns: list[tuple[str, Callable[[Any], Any]]], new_type: Any) -> None:
    """Rewrite `columns` of `table` through their functions, into columns of `new_type`."""
    conn = op.get_bind()
    with op.batch_alter_table(table) as batch:
        for column, _ in columns:
            batch.add_column(sa.Column(f"{column}_new", new_type))
    names = [c for c, _ in columns]
    setter = ", ".join(f"{c}_new = :{c}" for c in names)
    for rows in _chunks(conn, table, names):
        conn.execute(
            sa.text(f"UPDATE {table} SET {setter} WHERE id = :id"),
            [
                {"id": row[0], **{c: fn(v) for (c, fn), v in zip(columns, row[1:], strict=True)}}
                for row in rows
            ],
        )
    with op.batch_alter_table(table) as batch:
        for column in names:
            batch.drop_column(column)
        for column in names:
            batch.alter_column(
                f"{column}_new",
                new_column_name=column,
                existing_type=new_type,
                nullable=table == "breaks",
            )


def _pack_all() -> None:
    for table in ("measurements", "breaks"):
        _convert(
            table,
            [(c, lambda v, u=u: _pack(v, u)) for t, c, u, _ in _PACKED if t == table],
            sa.LargeBinary(),
        )


def _unpack_all() -> None:
    for table in ("measurements", "breaks"):
        _convert(
            table,
            [(c, lambda v, u=u, k=k: _unpack(v, u, k)) for t, c, u, k in _PACKED if t == table],
            sa.JSON(),
        )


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


def upgrade() -> None:
    _pack_all()
    with op.batch_alter_table("breaks") as batch:
        batch.add_column(sa.Column("fit_origin_day", sa.Float))
        batch.add_column(sa.Column("fit_n", sa.Integer, nullable=False, server_default="0"))
        for name in _SUMS:
            batch.add_column(sa.Column(f"fit_{name}", sa.Float, nullable=False, server_default="0"))
    _fill_fit_sums()


def downgrade() -> None:
    with op.batch_alter_table("breaks") as batch:
        for name in ("origin_day", "n", *_SUMS):
            batch.drop_column(f"fit_{name}")
    _unpack_all()
