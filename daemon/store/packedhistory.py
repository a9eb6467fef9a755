"""Break series on PostgreSQL with no object per row: each column packed by the server.

`packed_break_history` (one break) and `packed_break_series` (a series per
break, one grouped SELECT) read the measurements' columns as one bytea each
(pgbinary.py) from ix_measurements_history alone, never the scans; the rows
are sorted here by scan time and id, and the few reference measurements the
changes are from, and the breaks' width levels, are read apart (one small
SELECT each) rather than joined to every row. The values are those of
history.py's generic path, NULL changes as NaN; the tests hold the two to
each other.

PostgreSQL only; history.py chooses. Read-only.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Float, Select, cast, func, literal_column, select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.breakseries import BreakSeries
from crackwatch.daemon.store.models import Break, BreakLevel, Measurement, Target, as_utc
from crackwatch.daemon.store.pgbinary import fetch_binary, packed, unpacked

_KINDS = ["time", "int", *["float"] * 6, "int"]


def _columns() -> list[Any]:
    nan = cast(literal_column("'NaN'"), Float)
    return [
        packed(Measurement.scan_time, "time"),
        packed(Measurement.scan_id, "int"),
        *(
            packed(c, "float")
            for c in (
                Measurement.width_median_m,
                Measurement.width_sigma_m,
                Measurement.length_m,
                Measurement.depth_m,
                func.coalesce(Measurement.change_m, nan),
                func.coalesce(Measurement.change_sigma_m, nan),
            )
        ),
        packed(func.coalesce(Measurement.reference_id, 0), "int"),
    ]


def _window(query: Select[Any], since: dt.datetime | None, until: dt.datetime | None) -> Any:
    if since is not None:
        query = query.where(Measurement.scan_time >= as_utc(since, "since"))
    if until is not None:
        query = query.where(Measurement.scan_time < as_utc(until, "until"))
    return query


def packed_break_history(
    session: Session,
    target: str,
    break_label: str,
    since: dt.datetime | None,
    until: dt.datetime | None,
    method: str | None,
) -> BreakSeries:
    """One break's series under `method` in the window (empty if none)."""
    break_id = (
        select(Break.id)
        .join(Target, Target.id == Break.target_id)
        .where(Target.name == target, Break.label == break_label)
        .scalar_subquery()
    )
    query = select(*_columns()).where(
        Measurement.break_id == break_id, Measurement.method == method
    )
    (row,) = fetch_binary(session, _window(query, since, until))
    arrays = unpacked(row, _KINDS)
    references = _references(session, [arrays[-1]])
    found = session.execute(
        select(BreakLevel.level_m, BreakLevel.level_sigma_m).where(
            BreakLevel.break_id == break_id, BreakLevel.method == method
        )
    ).first()
    level = None if found is None else (float(found[0]), float(found[1]))
    return _series(target, break_label, method, arrays, references, level)


def packed_break_series(
    session: Session,
    target: str | None,
    since: dt.datetime | None,
    until: dt.datetime | None,
    condition: Any,
) -> list[BreakSeries]:
    """A series per break (of `target`, or of all) whose rows meet `condition` (the
    methods), by target name and break number."""
    # Ordered here, not by the server: sorting rows of megabyte aggregates spills to disk.
    query = (
        select(Target.name, Break.number, Break.label, Measurement.method, Break.id, *_columns())
        .select_from(Measurement)
        .join(Break, Break.id == Measurement.break_id)
        .join(Target, Target.id == Break.target_id)
        .where(condition)
        .group_by(Target.name, Break.number, Break.label, Measurement.method, Break.id)
    )
    if target is not None:
        query = query.where(Target.name == target)
    rows = sorted(
        fetch_binary(session, _window(query, since, until)),
        key=lambda r: (r[0], r[1]),
    )
    arrays = [unpacked(row[5:], _KINDS) for row in rows]
    references = _references(session, [a[-1] for a in arrays])
    levels = _levels(session, sorted({int(row[4]) for row in rows}))
    return [
        _series(row[0], row[2], row[3], a, references, levels.get((int(row[4]), row[3])))
        for row, a in zip(rows, arrays, strict=True)
    ]


def _levels(session: Session, break_ids: list[int]) -> dict[tuple[int, str], tuple[float, float]]:
    """(level, sigma) in metres of each (break, method) of the breaks named."""
    if not break_ids:
        return {}
    found = session.execute(
        select(
            BreakLevel.break_id, BreakLevel.method, BreakLevel.level_m, BreakLevel.level_sigma_m
        ).where(BreakLevel.break_id.in_(break_ids))
    ).all()
    return {(int(b), str(m)): (float(lv), float(sd)) for b, m, lv, sd in found}


def _references(session: Session, ids: Sequence[np.ndarray]) -> dict[int, tuple[float, float]]:
    """(width, sigma) in metres of each reference measurement named (0: none)."""
    wanted = np.unique(np.concatenate([np.zeros(0, np.int64), *ids]))
    wanted = wanted[wanted > 0]
    if not len(wanted):
        return {}
    found = session.execute(
        select(Measurement.id, Measurement.width_median_m, Measurement.width_sigma_m).where(
            Measurement.id.in_(wanted.tolist())
        )
    ).all()
    return {int(i): (float(w), float(s)) for i, w, s in found}


def _series(
    target: str,
    label: str,
    method: str | None,
    arrays: Sequence[np.ndarray],
    references: dict[int, tuple[float, float]],
    level: tuple[float, float] | None,
) -> BreakSeries:
    time, scan_id, *metres, reference_id = arrays
    order = np.lexsort((scan_id, time))
    width, sigma, length, depth, change, change_sigma = (m[order] * 1e3 for m in metres)
    reference_id = reference_id[order]
    # A measurement with no reference is its own (the generic path's COALESCE).
    ref_width, ref_sigma = width.copy(), sigma.copy()
    has = reference_id > 0
    if has.any():
        distinct, inverse = np.unique(reference_id[has], return_inverse=True)
        table = np.array([references[int(i)] for i in distinct]) * 1e3
        ref_width[has] = table[inverse, 0]
        ref_sigma[has] = table[inverse, 1]
    if level is not None:
        # The break's level and its width at each scan with a change (history.py).
        ref_width[:], ref_sigma[:] = level[0] * 1e3, level[1] * 1e3
        known = np.isfinite(change)
        width = np.where(known, ref_width + change, width)
        sigma = np.where(known, ref_sigma, sigma)
    return BreakSeries(
        target=target,
        break_label=label,
        time=time[order],
        scan_id=scan_id[order],
        width_mm=width,
        width_sigma_mm=sigma,
        length_mm=length,
        depth_mm=depth,
        change_mm=change,
        change_sigma_mm=change_sigma,
        reference_width_mm=ref_width,
        method=method,
    )
