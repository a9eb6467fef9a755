"""Break identity through a simulated sequence of scans, on a real SQLite file."""

from __future__ import annotations

import datetime as dt

import numpy as np
from sqlalchemy import select

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    Store,
    break_history,
    record_measurements,
    record_scan,
)
from crackwatch.daemon.store.identity import match_breaks
from crackwatch.daemon.store.models import Break
from crackwatch.daemon.store.status import status

T0 = dt.datetime(2027, 3, 1, 8, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)


def crack(
    y_m: float, x0_m: float = 0.0, x1_m: float = 0.2, width_m: float = 0.002
) -> MeasuredBreak:
    """A straight break along x at height y, one centreline point per 5 mm."""
    x = np.linspace(x0_m, x1_m, max(2, round((x1_m - x0_m) / 0.005) + 1))
    return MeasuredBreak(
        centerline_m=np.column_stack([x, np.full_like(x, y_m), np.zeros_like(x)]),
        width_profile_m=np.full(len(x), width_m),
        width_sigma_m=1e-4,
        length_m=x1_m - x0_m,
        depth_m=0.004,
        n_points=200,
    )


def scan(store: Store, day: int, breaks: list[MeasuredBreak]) -> list[str]:
    scan_id = record_scan(store, "wall", T0 + day * DAY, f"s{day}.ptx", f"{day:064}", 10, None)
    return record_measurements(store, scan_id, breaks)


def breaks_by_label(store: Store) -> dict[str, Break]:
    with store.session() as s:
        return {b.label: b for b in s.scalars(select(Break))}


def test_new_merge_vanish_return_and_split(store: Store) -> None:
    a, b, e = crack(0.0), crack(0.1), crack(0.3)
    c, d = crack(0.2, 0.0, 0.12), crack(0.2, 0.16, 0.25)  # two pieces on one line
    cd = crack(0.2005, 0.0, 0.25)  # the two pieces joined, 0.5 mm off

    assert scan(store, 0, [a, b, c, d]) == ["B1", "B2", "B3", "B4"]
    # A new break appears; the others are followed through 1 mm of centreline scatter.
    assert scan(store, 1, [crack(0.001), b, c, d, e]) == ["B1", "B2", "B3", "B4", "B5"]
    # B1 is not seen; B3 and B4 merge: the joined break keeps the label of the
    # piece it shares the most length with (B3, 120 mm against 90 mm).
    assert scan(store, 2, [b, cd, e]) == ["B2", "B3", "B5"]
    known = breaks_by_label(store)
    assert (known["B4"].status, known["B4"].merged_into_id) == ("merged", known["B3"].id)
    assert known["B1"].status == "active"
    assert known["B1"].last_seen == T0 + DAY
    # B1 comes back under its label; the merged B4 is not matched again, though
    # the joined break covers it; a new break gets B6, not the free-looking B4.
    assert scan(store, 3, [crack(0.002), b, cd, e, crack(0.4)]) == ["B1", "B2", "B3", "B5", "B6"]
    # The joined break splits again: the larger piece stays B3, the other is new.
    assert scan(store, 4, [c, d]) == ["B3", "B7"]

    known = breaks_by_label(store)
    assert known["B7"].split_from_id == known["B3"].id
    assert {k: (v.first_seen, v.last_seen) for k, v in known.items()} == {
        "B1": (T0, T0 + 3 * DAY),
        "B2": (T0, T0 + 3 * DAY),
        "B3": (T0, T0 + 4 * DAY),
        "B4": (T0, T0 + DAY),
        "B5": (T0 + DAY, T0 + 3 * DAY),
        "B6": (T0 + 3 * DAY, T0 + 3 * DAY),
        "B7": (T0 + 4 * DAY, T0 + 4 * DAY),
    }
    # The merged break keeps its own history; the cache follows the latest scan.
    assert len(break_history(store, "wall", "B4")) == 2
    assert len(break_history(store, "wall", "B3")) == 5
    np.testing.assert_allclose(known["B3"].centerline, c.centerline_m)
    (row,) = status(store)
    assert (row["breaks"], row["merged_breaks"]) == (6, 1)


def test_a_break_growing_longer_keeps_its_label(store: Store) -> None:
    # Its new centreline reaches far past the old one (mean distance 25 mm and
    # more), but covers all of it: the same break.
    assert scan(store, 0, [crack(0.0, 0.0, 0.1)]) == ["B1"]
    assert scan(store, 1, [crack(0.0005, 0.0, 0.2)]) == ["B1"]
    assert scan(store, 2, [crack(0.001, -0.05, 0.35)]) == ["B1"]
    # Seen only in part (a shadow over most of it), it is still the same break.
    assert scan(store, 3, [crack(0.0, 0.3, 0.34)]) == ["B1"]
    # A parallel break 10 mm away overlaps nothing within the 5 mm buffer.
    assert scan(store, 4, [crack(0.01, -0.05, 0.35)]) == ["B2"]


def test_matching_resolves_one_to_many_both_ways() -> None:
    long = crack(0.0, 0.0, 0.3).centerline_m
    left, right = crack(0.0, 0.0, 0.2).centerline_m, crack(0.0, 0.22, 0.3).centerline_m
    split = match_breaks([left, right], [0.002, 0.002], [long], [0.002])
    assert (split.continues, split.split_from, split.merged) == ((0, None), (None, 0), ())
    merge = match_breaks([long], [0.002], [right, left], [0.002, 0.002])
    assert (merge.continues, merge.split_from, merge.merged) == ((1,), (None,), ((0, 0),))
    # Far apart: nothing links; a single-point centreline still matches by distance.
    far = match_breaks([crack(0.5).centerline_m], [0.002], [long], [0.002])
    assert (far.continues, far.split_from) == ((None,), (None,))
    dot = np.array([[0.1, 0.001, 0.0]])
    assert match_breaks([dot], [0.002], [long], [0.002]).continues == (0,)
