"""The breaks' geometry for export: each break's latest centreline, width profile and figures.

Coordinates are those the measurement was made in: the **scan frame** (the
scan file's own coordinates, metres; see DESIGN.md, "Frames"). `SCAN_FRAME`
says so in words every export repeats. For drawings, `unrolled` puts the
centrelines on the panel's reference plane (2D, mm), the plane found again in
the target's latest kept scan, the same plane its measurement used.

Reads the store and kept scan files; writes nothing.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import func, select

from crackwatch.daemon.measure.analysis import detect_panel
from crackwatch.daemon.measure.reference import ReferencePlane
from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import Break, Measurement, ScanRecord, Target
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.ptx import read_ptx_scans

SCAN_FRAME = {
    "name": "scan",
    "units": "m",
    "description": "the coordinates of the scan file the measurement was made in (the "
    "scanner's frame, or the file's georeferenced frame where the file is); not WGS 84",
}


@dataclass(frozen=True, eq=False)
class BreakGeometry:
    """A break's latest measurement: centreline (k, 3) m in the scan frame, widths (k,) mm."""

    target: str
    label: str
    status: str
    scan_id: int
    time: dt.datetime
    centerline_m: FloatArray
    width_profile_mm: FloatArray
    width_mm: float
    width_sigma_mm: float
    length_mm: float
    depth_mm: float


def break_geometries(store: Store, target: str | None = None) -> list[BreakGeometry]:
    """Every break's latest measurement (by scan time), by target and break number."""
    latest = (
        select(Measurement.break_id, func.max(ScanRecord.time).label("time"))
        .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        .group_by(Measurement.break_id)
        .subquery()
    )
    query = (
        select(
            Target.name,
            Break.label,
            Break.status,
            ScanRecord.id,
            ScanRecord.time,
            Measurement.centerline,
            Measurement.width_profile_m,
            Measurement.width_median_m,
            Measurement.width_sigma_m,
            Measurement.length_m,
            Measurement.depth_m,
        )
        .join(Break, Break.id == Measurement.break_id)
        .join(Target, Target.id == Break.target_id)
        .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        .join(latest, (latest.c.break_id == Break.id) & (latest.c.time == ScanRecord.time))
        .order_by(Target.name, Break.number, Measurement.id)
    )
    if target is not None:
        query = query.where(Target.name == target)
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    found: dict[tuple[str, str], BreakGeometry] = {}
    for r in rows:
        # A scan measured again by a newer method has several rows: the latest wins.
        found[(r[0], r[1])] = BreakGeometry(
            target=r[0],
            label=r[1],
            status=r[2],
            scan_id=r[3],
            time=r[4],
            centerline_m=np.asarray(r[5], dtype=np.float64),
            width_profile_mm=np.asarray(r[6], dtype=np.float64) * 1e3,
            width_mm=r[7] * 1e3,
            width_sigma_mm=r[8] * 1e3,
            length_mm=r[9] * 1e3,
            depth_mm=r[10] * 1e3,
        )
    if target is not None and not found:
        raise InputError(f"target {target!r} has no measured breaks in the store")
    return list(found.values())


@dataclass(frozen=True, eq=False)
class Unrolled:
    """A target's breaks on its reference surface (unrolled where it is a cylinder):
    (k, 2) mm per break, and the panel's outline."""

    target: str
    scan_id: int
    surface: ReferencePlane
    lines_mm: dict[str, FloatArray]
    outline_mm: FloatArray

    def project(self, points_m: FloatArray) -> FloatArray:
        return self.surface.uv(np.asarray(points_m, dtype=np.float64)) * 1e3


def unrolled(store: Store, state_dir: Path, target: str) -> Unrolled:
    """The target's breaks on the reference plane of its latest processed scan."""
    with use_session(store, write=False) as session:
        row = session.execute(
            select(ScanRecord.id, ScanRecord.path)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == target, ScanRecord.status == "processed")
            .order_by(ScanRecord.time.desc())
            .limit(1)
        ).first()
    if row is None:
        raise InputError(f"target {target!r} has no processed scan to draw")
    scan_id, rel_path = row
    panel = detect_panel(read_ptx_scans(state_dir / rel_path)[0])
    flat = Unrolled(target, scan_id, panel.plane, {}, np.zeros((0, 2)))
    lines = {g.label: flat.project(g.centerline_m) for g in break_geometries(store, target)}
    uv = panel.mouths.uv[panel.on_panel] * 1e3
    return Unrolled(target, scan_id, panel.plane, lines, _hull(uv))


def _hull(uv: FloatArray) -> FloatArray:
    """The convex outline of the panel's beams on the plane, closed, mm."""
    from scipy.spatial import ConvexHull

    if len(uv) < 3:
        return np.zeros((0, 2))
    ring = uv[ConvexHull(uv).vertices]
    return np.vstack([ring, ring[:1]])
