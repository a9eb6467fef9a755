"""Writing to the store: kept scans, their processing state, and measured breaks.

A monitoring cycle records its raw scan as soon as the file is kept
(`record_scan`, idempotent per target and scan time so a restarted daemon
never records a cycle twice), then either its measurements
(`record_measurements`, which also names the breaks and marks the scan
processed, in one transaction) or a failure (`mark_scan`). `scans_to_process`
lists the scans a crash left kept but unprocessed.

Naming breaks: a measured break takes the label of the known break of the same
target whose latest centreline it lies along, else a new label. Labels are
never reused: a break that is not seen in one scan keeps its label for when it
comes back, and a new break gets one more than the highest number so far.

This module does not read history (history.py) nor measure anything.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import (
    SCAN_STATUSES,
    Break,
    Measurement,
    ScanRecord,
    Target,
    as_utc,
    break_label,
)
from crackwatch.drivers.errors import InputError

FloatArray = npt.NDArray[np.float64]

# Smallest distance at which a centreline still counts as the same break: the
# scatter of a centreline between scans of a hairline crack is a few mm.
MIN_MATCH_BUFFER_M = 0.005


def record_scan(
    store: Store | Session,
    target: str,
    time: dt.datetime,
    path: str,
    sha256: str,
    n_points: int,
    step_rad: float | None,
) -> int:
    """Record a kept raw scan (status "kept") and return its id.

    The target is created on first use. Recording the same (target, time) again
    returns the existing id; a different file content for that pair is refused.
    """
    if not target:
        raise InputError("target name must not be empty")
    time = as_utc(time, f"scan time of target {target!r}")
    with use_session(store, write=True) as session:
        existing = session.execute(
            select(ScanRecord.id, ScanRecord.sha256)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == target, ScanRecord.time == time)
        ).first()
        if existing is not None:
            if existing.sha256 != sha256:
                raise InputError(
                    f"target {target!r} already has scan {existing.id} at {time.isoformat()} "
                    f"with sha256 {existing.sha256}, not {sha256}"
                )
            return int(existing.id)
        scan = ScanRecord(
            target_id=_target_id(session, target),
            time=time,
            path=path,
            sha256=sha256,
            n_points=n_points,
            step_rad=step_rad,
            status="kept",
        )
        session.add(scan)
        session.flush()
        return scan.id


def mark_scan(
    store: Store | Session,
    scan_id: int,
    status: str,
    *,
    error: str | None = None,
    alpha: float | None = None,
) -> None:
    """Set a scan's status; `error` replaces the previous one, `alpha` is kept unless given."""
    if status not in SCAN_STATUSES:
        raise InputError(f"scan status must be one of {', '.join(SCAN_STATUSES)}, got {status!r}")
    with use_session(store, write=True) as session:
        scan = _scan(session, scan_id)
        scan.status = status
        scan.error = error
        if alpha is not None:
            scan.alpha = alpha


def scans_to_process(store: Store | Session) -> list[tuple[int, str, str]]:
    """(scan_id, target, path) of every scan still "kept", oldest scan time first."""
    with use_session(store, write=False) as session:
        rows = session.execute(
            select(ScanRecord.id, Target.name, ScanRecord.path)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(ScanRecord.status == "kept")
            .order_by(ScanRecord.time, ScanRecord.id)
        ).all()
    return [(int(r[0]), str(r[1]), str(r[2])) for r in rows]


def record_measurements(
    store: Store | Session, scan_id: int, breaks: Sequence[MeasuredBreak]
) -> list[str]:
    """Store the breaks measured in a scan, name them, mark the scan processed.

    Returns the label given to each break, in input order. One transaction:
    either all of it is recorded or none.
    """
    centrelines = [_checked_centreline(b, i, scan_id) for i, b in enumerate(breaks)]
    with use_session(store, write=True) as session:
        scan = _scan(session, scan_id)
        recorded = session.scalar(
            select(func.count()).select_from(Measurement).where(Measurement.scan_id == scan_id)
        )
        if recorded:
            raise InputError(f"scan {scan_id} already has {recorded} measurements recorded")

        known_breaks = {
            b.id: b for b in session.scalars(select(Break).where(Break.target_id == scan.target_id))
        }
        known = _latest_centrelines(session, scan.target_id)
        matches = match_breaks(
            centrelines,
            [b.width_median_m for b in breaks],
            [c for _, c, _ in known],
            [w for _, _, w in known],
        )

        next_number = 1 + max((b.number for b in known_breaks.values()), default=0)
        assigned: list[Break] = []
        for match in matches:
            if match is None:
                brk = Break(
                    target_id=scan.target_id,
                    number=next_number,
                    label=break_label(next_number),
                    first_seen=scan.time,
                    last_seen=scan.time,
                )
                session.add(brk)
                next_number += 1
            else:
                brk = known_breaks[known[match][0]]
                # Recovery may process an older scan after a newer one.
                brk.first_seen = min(brk.first_seen, scan.time)
                brk.last_seen = max(brk.last_seen, scan.time)
            assigned.append(brk)
        session.flush()

        session.add_all(
            Measurement(
                break_id=brk.id,
                scan_id=scan_id,
                width_median_m=b.width_median_m,
                width_mean_m=b.width_mean_m,
                width_max_m=b.width_max_m,
                width_sigma_m=float(b.width_sigma_m),
                length_m=float(b.length_m),
                depth_m=float(b.depth_m),
                n_points=int(b.n_points),
                centerline=c.tolist(),
                width_profile_m=np.asarray(b.width_profile_m, dtype=np.float64).tolist(),
            )
            for brk, b, c in zip(assigned, breaks, centrelines, strict=True)
        )
        scan.status = "processed"
        scan.error = None
        return [brk.label for brk in assigned]


def match_breaks(
    new_centrelines: Sequence[FloatArray],
    new_widths_m: Sequence[float],
    known_centrelines: Sequence[FloatArray],
    known_widths_m: Sequence[float],
) -> list[int | None]:
    """For each new break, the index of the known break it continues, or None.

    A pair qualifies when the mean distance from the new centreline's points to
    the known centreline (as a polyline) is below max(5 mm, the larger median
    width of the two): a centreline moves by about a width between scans as the
    break's edges are resampled. Pairs are taken greedily, closest first, and
    each known break is used at most once.
    """
    n_new, n_known = len(new_centrelines), len(known_centrelines)
    result: list[int | None] = [None] * n_new
    if n_new == 0 or n_known == 0:
        return result
    buffer = np.maximum(
        MIN_MATCH_BUFFER_M,
        np.maximum(
            np.asarray(new_widths_m, dtype=np.float64)[:, None],
            np.asarray(known_widths_m, dtype=np.float64)[None, :],
        ),
    )
    # A mean distance below the buffer needs some point within it, so pairs whose
    # bounding boxes are further apart than the buffer cannot match: skip them.
    new_lo, new_hi = _bounds(new_centrelines)
    known_lo, known_hi = _bounds(known_centrelines)
    gap = np.maximum(
        0.0, np.maximum(known_lo[None] - new_hi[:, None], new_lo[:, None] - known_hi[None])
    )
    near = np.linalg.norm(gap, axis=2) < buffer
    distance = np.full((n_new, n_known), np.inf)
    for i, j in zip(*np.nonzero(near), strict=True):
        distance[i, j] = mean_distance_to_polyline(new_centrelines[i], known_centrelines[j])
    new_idx, known_idx = np.nonzero(distance < buffer)
    order = np.argsort(distance[new_idx, known_idx], kind="stable")
    taken: set[int] = set()
    for i, j in zip(new_idx[order].tolist(), known_idx[order].tolist(), strict=True):
        if result[i] is None and j not in taken:
            result[i] = j
            taken.add(j)
    return result


def mean_distance_to_polyline(points: FloatArray, polyline: FloatArray) -> float:
    """Mean over `points` (k, 3) of the distance to the polyline through `polyline` (m, 3)."""
    pts = np.asarray(points, dtype=np.float64)
    line = np.asarray(polyline, dtype=np.float64)
    if len(line) == 1:
        return float(np.linalg.norm(pts - line[0], axis=1).mean())
    start, seg = line[:-1], np.diff(line, axis=0)
    seg_len2 = np.einsum("sj,sj->s", seg, seg)
    rel = pts[:, None, :] - start[None, :, :]
    along = np.einsum("ksj,sj->ks", rel, seg)
    # Repeated centreline points give zero-length segments: their nearest point is the start.
    t = np.clip(np.divide(along, seg_len2, out=np.zeros_like(along), where=seg_len2 > 0), 0, 1)
    offset = rel - t[:, :, None] * seg[None, :, :]
    return float(np.sqrt(np.einsum("ksj,ksj->ks", offset, offset).min(axis=1)).mean())


def _bounds(centrelines: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray]:
    """(n, 3) lower and upper corners of each centreline's bounding box."""
    lo = np.array([np.min(c, axis=0) for c in centrelines]).reshape(-1, 3)
    hi = np.array([np.max(c, axis=0) for c in centrelines]).reshape(-1, 3)
    return lo, hi


def _checked_centreline(b: MeasuredBreak, index: int, scan_id: int) -> FloatArray:
    centreline = np.asarray(b.centerline_m, dtype=np.float64)
    where = f"break {index} of scan {scan_id}"
    if centreline.ndim != 2 or centreline.shape[1] != 3 or len(centreline) == 0:
        raise InputError(
            f"{where}: centerline_m must be (k, 3) with k >= 1, got {centreline.shape}"
        )
    if not np.isfinite(centreline).all():
        raise InputError(f"{where}: centerline_m has non-finite coordinates")
    profile = np.asarray(b.width_profile_m, dtype=np.float64)
    if profile.size == 0 or not np.isfinite(profile).all():
        raise InputError(f"{where}: width_profile_m must be a non-empty array of finite widths")
    scalars = (b.width_sigma_m, b.length_m, b.depth_m)
    if not all(math.isfinite(float(v)) for v in scalars):
        raise InputError(f"{where}: width_sigma_m, length_m and depth_m must be finite")
    return centreline


def _latest_centrelines(session: Session, target_id: int) -> list[tuple[int, FloatArray, float]]:
    """(break_id, centreline, median width) from each break's latest measurement, by scan time."""
    # Rank without the JSON column, so only the winners' centrelines are read from disk.
    ranked = (
        select(
            Measurement.id,
            func.row_number()
            .over(
                partition_by=Measurement.break_id,
                order_by=(ScanRecord.time.desc(), ScanRecord.id.desc()),
            )
            .label("recency"),
        )
        .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        .where(ScanRecord.target_id == target_id)
        .subquery()
    )
    rows = session.execute(
        select(Measurement.break_id, Measurement.centerline, Measurement.width_median_m)
        .join(ranked, ranked.c.id == Measurement.id)
        .where(ranked.c.recency == 1)
        .order_by(Measurement.break_id)
    ).all()
    return [(int(r[0]), np.asarray(r[1], dtype=np.float64), float(r[2])) for r in rows]


def _target_id(session: Session, name: str) -> int:
    found = session.scalar(select(Target.id).where(Target.name == name))
    if found is not None:
        return found
    target = Target(name=name)
    session.add(target)
    session.flush()
    return target.id


def _scan(session: Session, scan_id: int) -> ScanRecord:
    scan = session.get(ScanRecord, scan_id)
    if scan is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    return scan
