"""A column's scans through the daemon: a ragged column's scan is failed with why and the
daemon goes on to measure the next scan on its cylinder."""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

import numpy as np

from crackwatch.daemon.pipeline import keep_scan, process_pending
from crackwatch.daemon.store import KeptScan, open_store, upgrade
from crackwatch.daemon.store.history import history
from crackwatch.daemon.store.record import record_scan, scan_status
from crackwatch.sim.cylinder import Column, column_scan

AT = dt.datetime(2026, 6, 1, tzinfo=dt.UTC)


def bumped(column: Column, scan, amplitude_m: float):
    """The scan with its beams pushed out radially by bumps 40 mm apart on the column."""
    centre, axis, toward, tangent = column.frame()
    xyz = scan.xyz.copy()
    rel = xyz[scan.valid] - centre
    z = rel @ axis
    radial = rel - z[:, None] * axis
    s = column.radius_m * np.arctan2(rel @ tangent, rel @ toward)
    bump = amplitude_m * np.sin(2 * np.pi * s / 0.04) * np.sin(2 * np.pi * z / 0.04)
    xyz[scan.valid] += (bump / np.linalg.norm(radial, axis=1))[:, None] * radial
    return dataclasses.replace(scan, xyz=xyz)


def test_a_ragged_column_fails_its_scan_and_the_next_is_measured(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    upgrade(store)
    column = Column()
    scans = [
        dataclasses.replace(bumped(column, column_scan(column, step_rad=2e-3), 3e-3), time=AT),
        dataclasses.replace(column_scan(column, step_rad=2e-3, seed=1), time=AT + dt.timedelta(1)),
    ]
    ids = []
    for scan in scans:
        path, digest = keep_scan(scan, tmp_path, "column")
        kept = KeptScan("column", scan.time, str(path.relative_to(tmp_path)), digest, 1, None)
        ids.append(record_scan(store, kept))
    assert process_pending(store, tmp_path) == 2
    status, error = scan_status(store, ids[0])
    assert status == "failed"
    assert error is not None and "too ragged" in error and "local noise" in error
    assert scan_status(store, ids[1]) == ("processed", None)
    rows = history(store, target="column")
    assert [r.break_label for r in rows] == ["B1"]
    assert abs(rows[0].width_mm - 5.0) < 0.5
    store.close()
