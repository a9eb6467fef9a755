"""What a remote dashboard shows of a scan, kept in the database, on SQLite and PostgreSQL."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from crackwatch.daemon.pipeline import run_cycle
from crackwatch.daemon.store import KeptScan, history, record_scan
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.results import (
    DEPTH_UNIT_M,
    DepthMap,
    latest_result,
    record_scan_result,
    scan_result,
)
from crackwatch.drivers.errors import InputError
from crackwatch.sim.backend import SimScanner

T0 = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)


def test_depth_map_packs_to_ten_micrometres_and_keeps_the_holes() -> None:
    rng = np.random.default_rng(5)
    valid = rng.random((40, 60)) > 0.1
    depth = rng.normal(0.0, 0.01, valid.sum())
    on_panel = rng.random(valid.sum()) > 0.2
    packed = DepthMap.of(valid, depth, on_panel)
    expected = np.full(valid.shape, np.nan)
    expected[valid] = np.where(on_panel, depth, np.nan)
    back = DepthMap.unpack(packed.pack(), 40, 60).depth_m
    assert np.array_equal(np.isnan(back), np.isnan(expected))
    assert np.nanmax(np.abs(back - expected)) <= DEPTH_UNIT_M / 2 + 1e-12
    with pytest.raises(InputError, match="not 41 x 60"):
        DepthMap.unpack(packed.pack(), 41, 60)


def test_results_are_kept_replaced_and_read(store: Store) -> None:
    first = record_scan(store, KeptScan("site/a", T0, "a", "0" * 64, 1, None))
    later = record_scan(
        store, KeptScan("site/a", T0 + dt.timedelta(hours=1), "b", "1" * 64, 1, None)
    )
    depth = DepthMap(np.array([[0.001, np.nan], [0.0, 0.002]]))
    doc = {"scan": {"rows": 2, "columns": 2}, "breaks": [{"id": "B1"}, {"id": "B2"}]}
    assert scan_result(store, first) is None
    record_scan_result(store, later, doc, ["B4", "B1"], depth)
    record_scan_result(store, first, doc, ["B1", "B2"], None)
    got = scan_result(store, later)
    assert got is not None and got.result == doc and got.labels == ["B4", "B1"]
    np.testing.assert_array_equal(np.isnan(got.depth_map.depth_m), np.isnan(depth.depth_m))
    newest = latest_result(store, "site/a")
    assert newest is not None and newest.scan_id == later
    # Processed again (recovery): the new one replaces the old.
    record_scan_result(store, later, {**doc, "breaks": [{"id": "B1"}]}, ["B4"], None)
    again = scan_result(store, later)
    assert again is not None and again.labels == ["B4"] and again.depth_map is None
    assert latest_result(store, "site/none") is None
    with pytest.raises(InputError, match="1 label"):
        record_scan_result(store, first, doc, ["B1"], None)
    with pytest.raises(InputError, match="no scan with id 99"):
        record_scan_result(store, 99, doc, ["B1", "B2"], None)


@pytest.mark.slow
def test_a_cycle_keeps_its_result_and_depth_map(store: Store, tmp_path, scene) -> None:
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        scan_id, labels = run_cycle(store, tmp_path, "site/a", scanner)
    kept = scan_result(store, scan_id)
    assert kept is not None and kept.labels == labels
    assert sorted(labels) == sorted({r.break_label for r in history(store)})
    assert [b["id"] for b in kept.result["breaks"]] == [f"B{i + 1}" for i in range(len(labels))]
    depth = kept.depth_map.depth_m
    assert depth.shape == (kept.result["scan"]["rows"], kept.result["scan"]["columns"])
    # One cell a panel point, and the breaks' depth is in it (truth: 4-6 mm grooves).
    assert np.isfinite(depth).sum() == kept.result["reference"]["panel_points"]
    assert 0.002 < np.nanmax(depth) < 0.02
