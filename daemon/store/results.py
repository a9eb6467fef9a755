"""What a remote dashboard shows of a scan, kept in the database: its result JSON and depth map.

The raw scan stays on its scanner's host (the state directory); a dashboard
reading a shared database elsewhere still needs the picture of each scan.
`record_scan_result` keeps, per processed scan, the result JSON of
DESIGN.md (`Analysis.to_json`; a non-finite number, which JSON cannot
hold, as null), the store's label of each of its breaks (the
result's own ids count from B1 in every scan), and the panel's depth map on
the scan's grid. `scan_result` and `latest_result` read them back.

The depth map is the depth below the panel's reference plane of each beam
on the panel, on the (rows, columns) grid of the scan as analysed (after its
region's crop), as little-endian int16 tens of micrometres (+-327 mm), off
the panel and where no beam returned `DEPTH_NONE`, zlib-compressed: a
1000 x 1000 grid is a few hundred kilobytes at most.

This module neither measures nor draws; it stores and reads.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import delete, insert, select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import ScanRecord, ScanResult, Target
from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import InputError

DEPTH_UNIT_M = 1e-5
DEPTH_NONE = np.iinfo(np.int16).min
_INT16 = np.dtype("<i2")


@dataclass(frozen=True, eq=False)
class DepthMap:
    """Depth below the reference plane on the scan's grid, metres; NaN off the panel."""

    depth_m: FloatArray

    @classmethod
    def of(cls, valid: BoolArray, depth_m: FloatArray, on_panel: BoolArray) -> DepthMap:
        """From a scan's (rows, columns) `valid` grid and its points' depth and panel mask."""
        grid = np.full(valid.shape, np.nan)
        grid[valid] = np.where(on_panel, depth_m, np.nan)
        return cls(grid)

    def pack(self) -> bytes:
        scaled = np.rint(self.depth_m / DEPTH_UNIT_M)
        limit = np.iinfo(np.int16).max
        packed = np.where(np.isfinite(scaled), np.clip(scaled, -limit, limit), DEPTH_NONE)
        return zlib.compress(packed.astype(_INT16).tobytes(), 6)

    @classmethod
    def unpack(cls, blob: bytes, rows: int, columns: int) -> DepthMap:
        values = np.frombuffer(zlib.decompress(blob), dtype=_INT16)
        if values.size != rows * columns:
            raise InputError(f"a depth map of {values.size} cells is not {rows} x {columns}")
        grid = values.reshape(rows, columns).astype(np.float64) * DEPTH_UNIT_M
        grid[values.reshape(rows, columns) == DEPTH_NONE] = np.nan
        return cls(grid)


@dataclass(frozen=True, eq=False)
class StoredResult:
    """A processed scan as a dashboard shows it."""

    scan_id: int
    result: dict[str, Any]
    labels: list[str]
    depth_map: DepthMap | None


def record_scan_result(
    store: Store | Session,
    scan_id: int,
    result: dict[str, Any],
    labels: list[str],
    depth_map: DepthMap | None,
) -> None:
    """Keep (or replace) what a dashboard shows of a recorded scan."""
    breaks = result.get("breaks", [])
    if len(labels) != len(breaks):
        raise InputError(
            f"scan {scan_id}: {len(labels)} label(s) for the result's {len(breaks)} break(s)"
        )
    values: dict[str, Any] = {
        "scan_id": scan_id,
        "result": _finite(result),
        "labels": list(labels),
    }
    if depth_map is not None:
        rows, columns = depth_map.depth_m.shape
        values |= {"depth_rows": rows, "depth_columns": columns, "depth_map": depth_map.pack()}
    with use_session(store, write=True) as session:
        if session.get(ScanRecord, scan_id) is None:
            raise InputError(f"no scan with id {scan_id} in the store")
        session.execute(delete(ScanResult).where(ScanResult.scan_id == scan_id))
        session.execute(insert(ScanResult).values(**values))


def _finite(value: Any) -> Any:
    """`value` with every non-finite float as None: JSON (and PostgreSQL's json) has no NaN."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _stored(row: ScanResult) -> StoredResult:
    depth = None
    if row.depth_map is not None and row.depth_rows and row.depth_columns:
        depth = DepthMap.unpack(row.depth_map, row.depth_rows, row.depth_columns)
    return StoredResult(row.scan_id, dict(row.result), list(row.labels), depth)


def scan_result(store: Store | Session, scan_id: int) -> StoredResult | None:
    """What was kept of a scan for the dashboard; None before it is processed."""
    with use_session(store, write=False) as session:
        row = session.scalar(select(ScanResult).where(ScanResult.scan_id == scan_id))
        return None if row is None else _stored(row)


def latest_result(store: Store | Session, target: str) -> StoredResult | None:
    """The newest processed scan of `target` (by scan time), as kept for the dashboard."""
    with use_session(store, write=False) as session:
        row = session.scalar(
            select(ScanResult)
            .join(ScanRecord, ScanRecord.id == ScanResult.scan_id)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == target)
            .order_by(ScanRecord.time.desc())
            .limit(1)
        )
        return None if row is None else _stored(row)
