"""The store's binary centrelines (store/packing.py): plain micrometres near the datum, an
origin and micrometres from it for georeferenced coordinates."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from sqlalchemy import select

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import KeptScan, Store, record_measurements, record_scan
from crackwatch.daemon.store.models import Measurement
from crackwatch.daemon.store.packing import (
    CENTRELINE_UNIT_M,
    ORIGIN_TAG,
    pack_centrelines,
    unpack_centreline,
    unpack_centrelines,
)
from crackwatch.drivers.errors import GeometryError, StoreError

T0 = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)


def line(offset_m: tuple[float, float, float], k: int = 21, seed: int = 0) -> np.ndarray:
    """A 0.2 m polyline with micrometre-scale wiggle, moved by `offset_m`."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 0.2, k)
    local = np.column_stack([x, 0.3 + rng.normal(0, 1e-3, k), rng.normal(0, 1e-3, k)])
    return local + np.asarray(offset_m)


def test_near_the_datum_the_bytes_are_the_plain_micrometres() -> None:
    c = line((1.5, -20.0, 3.0))
    [blob] = pack_centrelines([c])
    assert blob == np.rint(c / CENTRELINE_UNIT_M).astype("<i4").tobytes()


@pytest.mark.parametrize("offset_m", [(512_345.6, 5_401_234.5, 312.7), (-4.9e6, 3.1e6, -2.0e3)])
def test_georeferenced_centrelines_keep_the_micrometre(offset_m: tuple[float, ...]) -> None:
    far = [line(offset_m, seed=s) for s in range(3)]
    near = line((0.0, 0.0, 0.0), seed=9)
    blobs = pack_centrelines([far[0], near, far[1], far[2]])
    assert blobs[0].startswith(ORIGIN_TAG)
    assert len(blobs[0]) == len(ORIGIN_TAG) + 24 + 21 * 12
    assert len(blobs[1]) == 21 * 12
    back = unpack_centrelines(blobs)
    for got, want in zip(back, [far[0], near, far[1], far[2]], strict=True):
        assert np.abs(got - want).max() <= 0.5 * CENTRELINE_UNIT_M + 1e-9
    np.testing.assert_array_equal(unpack_centreline(blobs[2]), back[2])


def test_a_stored_centreline_of_broken_length_is_refused() -> None:
    [blob] = pack_centrelines([line((6.0e5, 0.0, 0.0))])
    with pytest.raises(StoreError, match=f"of {len(blob) - 5} bytes is not whole points"):
        unpack_centreline(blob[:-5])


def test_a_centreline_longer_than_the_stored_span_is_refused() -> None:
    c = line((6.0e5, 0.0, 0.0))
    c[-1, 0] += 3000.0
    with pytest.raises(GeometryError, match=r"measured centreline .*beyond the stored range"):
        pack_centrelines([c])


def test_a_georeferenced_target_keeps_its_identities_and_centrelines(store: Store) -> None:
    offset_m = (512_345.6, 5_401_234.5, 312.7)
    labels = []
    for day in range(3):
        scan = record_scan(
            store,
            KeptScan("bridge", T0 + dt.timedelta(days=day), f"s{day}.las", f"{day:064}", 9, 2e-3),
        )
        breaks = [
            MeasuredBreak(
                centerline_m=line(offset_m, seed=day) + np.array([0.0, y_m, 0.0]),
                width_profile_m=np.full(21, 0.002),
                width_sigma_m=1e-4,
                length_m=0.2,
                depth_m=0.004,
                n_points=300,
            )
            for y_m in (0.0, 0.1)
        ]
        labels.append(record_measurements(store, scan, breaks))
    assert labels == [["B1", "B2"]] * 3
    with store.session() as s:
        stored = s.scalars(select(Measurement).order_by(Measurement.id.desc()).limit(2)).all()
    got = sorted((m.centerline for m in stored), key=lambda c: c[0, 1])
    for g, b in zip(got, breaks, strict=True):
        assert np.abs(g - b.centerline_m).max() <= 0.5 * CENTRELINE_UNIT_M + 1e-9
