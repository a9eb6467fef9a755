"""Break identity through a simulated sequence of scans, on a real SQLite file."""

from __future__ import annotations

import datetime as dt
import functools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import select

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    KeptScan,
    Store,
    break_history,
    identity,
    record_measurements,
    record_scan,
)
from crackwatch.daemon.store.identity import (
    MAX_MATCH_POINTS,
    MIN_MATCH_BUFFER_M,
    MIN_OVERLAP,
    Matching,
    match_breaks,
)
from crackwatch.daemon.store.models import Break
from crackwatch.daemon.store.packing import pack_centrelines, unpack_centrelines
from crackwatch.daemon.store.status import status
from crackwatch.drivers.arrays import FloatArray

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
    scan_id = record_scan(
        store, KeptScan("wall", T0 + day * DAY, f"s{day}.ptx", f"{day:064}", 10, None)
    )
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


def piece(
    rng: np.random.Generator, crack_m: FloatArray, a: float, b: float, noise_m: float
) -> FloatArray:
    """The part [a, b] (fractions) of a crack's polyline, resampled and scattered by noise."""
    k = int(rng.integers(1, 60))
    t = np.linspace(a, b, k) * (len(crack_m) - 1)
    i = np.minimum(t.astype(int), len(crack_m) - 2)
    line = crack_m[i] + (t - i)[:, None] * (crack_m[i + 1] - crack_m[i])
    line = line + rng.normal(0.0, noise_m, line.shape)
    # The measurement may run along a break either way.
    return line[::-1] if rng.random() < 0.3 else line


def random_crack(rng: np.random.Generator, panel_m: float) -> FloatArray:
    """A bent crack 20-300 mm long somewhere on a square panel (a small one: some cross)."""
    steps = rng.normal(0.0, 1.0, (int(rng.integers(2, 8)), 3)) * [1.0, 1.0, 0.05]
    steps = steps / np.linalg.norm(steps, axis=1).sum() * rng.uniform(0.02, 0.3)
    start = rng.uniform(0.0, panel_m, 3) * [1.0, 1.0, 0.0]
    return start + np.vstack([[0.0, 0.0, 0.0], steps.cumsum(0)])


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_cracks=st.integers(1, 25),
    panel_m=st.floats(0.2, 5.0),
    noise_mm=st.floats(0.05, 5.0),
)
def test_fast_matching_equals_the_reference_through_random_sequences(
    seed: int, n_cracks: int, panel_m: float, noise_mm: float
) -> None:
    # Cracks are seen in pieces that appear, vanish for a scan, split and merge
    # again, each scan scattered by noise (up to about the buffer, so coverage
    # is often near the threshold); the known breaks are what the store keeps
    # (the latest centrelines, packed to micrometres, and those not seen).
    rng = np.random.default_rng(seed)
    cracks = [random_crack(rng, panel_m) for _ in range(n_cracks)]
    pieces = [[(0.0, 1.0)] for _ in cracks]
    known: list[FloatArray] = []
    known_w: list[float] = []
    for _ in range(6):
        new: list[FloatArray] = []
        for c, parts in enumerate(pieces):
            roll = rng.random()
            if roll < 0.15 and len(parts) == 1:
                cut = rng.uniform(0.2, 0.8)
                pieces[c] = [(0.0, cut - 0.05), (cut + 0.05, 1.0)]
            elif roll < 0.3 and len(parts) > 1:
                pieces[c] = [(0.0, 1.0)]
            if rng.random() < 0.1:
                continue
            new += [piece(rng, cracks[c], a, b, noise_mm * 1e-3) for a, b in pieces[c]]
        if rng.random() < 0.3:
            cracks.append(random_crack(rng, panel_m))
            pieces.append([(0.0, 1.0)])
        new_w = rng.uniform(0.0, 0.008, len(new)).tolist()
        got = match_breaks(new, new_w, known, known_w)
        assert got == reference_match_breaks(new, new_w, known, known_w)
        # As the store goes on: the new centrelines, and the known breaks not seen.
        gone = {*got.continues, *(j for j, _ in got.merged)}
        kept = [j for j in range(len(known)) if j not in gone]
        known = [known[j] for j in kept] + unpack_centrelines(pack_centrelines(new))
        known_w = [known_w[j] for j in kept] + new_w


def test_breaks_measured_again_match_without_exact_distances(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The monitoring case: every break seen again a little moved, one new far away.
    rng = np.random.default_rng(3)
    known = [crack(0.02 * b).centerline_m for b in range(20)]
    new = [c + rng.normal(0.0, 3e-4, c.shape) for c in known][::-1]
    new.append(crack(0.9).centerline_m)

    def refuse(*args: object) -> None:
        raise AssertionError("exact distances computed")

    monkeypatch.setattr(identity, "_distances", refuse)
    m = match_breaks(new, [0.002] * 21, known, [0.002] * 20)
    assert m == Matching(continues=(*range(19, -1, -1), None), split_from=(None,) * 21, merged=())


def reference_match_breaks(
    new_centrelines: Sequence[FloatArray],
    new_widths_m: Sequence[float],
    known_centrelines: Sequence[FloatArray],
    known_widths_m: Sequence[float],
    *,
    min_buffer_m: float = MIN_MATCH_BUFFER_M,
    min_overlap: float = MIN_OVERLAP,
) -> Matching:
    """The matcher before its bounded fast path, kept verbatim as the oracle."""
    n_new, n_known = len(new_centrelines), len(known_centrelines)
    none: tuple[None, ...] = (None,) * n_new
    if n_new == 0 or n_known == 0:
        return Matching(continues=none, split_from=none, merged=())
    buffer = np.maximum(
        np.maximum.outer(
            np.asarray(new_widths_m, dtype=np.float64),
            np.asarray(known_widths_m, dtype=np.float64),
        ),
        min_buffer_m,
    )
    # All lines padded to one length (with their last point, which changes neither
    # box nor length), so both directions of every pair go through one _distances.
    pts, mask = _ref_thin_and_pad([*new_centrelines, *known_centrelines])
    lo, hi = pts.min(axis=1), pts.max(axis=1)
    new_lo, new_hi, known_lo, known_hi = lo[:n_new], hi[:n_new], lo[n_new:], hi[n_new:]
    # Boxes further apart than the buffer share no point within it: skip those pairs.
    gap = np.maximum(
        0.0, np.maximum(known_lo[None] - new_hi[:, None], new_lo[:, None] - known_hi[None])
    )
    pi, pj = np.nonzero(np.sqrt(np.einsum("ijk,ijk->ij", gap, gap)) < buffer)
    if len(pi) == 0:
        return Matching(continues=none, split_from=none, merged=())

    starts, vectors, len2 = _ref_segments(pts)
    # Distances of every point of one centreline of a pair to the other's polyline:
    # the first len(pi) rows new to known, the rest known to new.
    lines = np.concatenate([pi, pj + n_new])
    other = np.concatenate([pj + n_new, pi])
    d = _ref_distances(pts[lines], starts[other], vectors[other], len2[other])
    m = mask[lines]
    count = m.sum(1)
    cov = ((d <= np.tile(buffer[pi, pj], 2)[:, None]) & m).sum(1) / count
    p = len(pi)
    cov_new, cov_known = cov[:p], cov[p:]
    mean_new = np.where(m[:p], d[:p], 0.0).sum(1) / count[:p]
    length = np.sqrt(len2).sum(axis=1)[lines]
    shared = 0.5 * (cov_new * length[:p] + cov_known * length[p:])

    linked = (cov_new >= min_overlap) | (cov_known >= min_overlap)
    pi, pj, shared, mean_new = pi[linked], pj[linked], shared[linked], mean_new[linked]
    order = np.lexsort((mean_new, -shared))
    links = list(zip(pi[order].tolist(), pj[order].tolist(), strict=True))

    continues: list[int | None] = [None] * n_new
    continued_by: dict[int, int] = {}
    for i, j in links:
        if continues[i] is None and j not in continued_by:
            continues[i] = j
            continued_by[j] = i
    split_from: list[int | None] = [None] * n_new
    merged: list[tuple[int, int]] = []
    absorbed: set[int] = set()
    # Links come strongest first, so the first hit is the largest shared length.
    for i, j in links:
        if continues[i] is None and split_from[i] is None:
            split_from[i] = j
        elif j not in continued_by and j not in absorbed:
            merged.append((j, i))
            absorbed.add(j)
    return Matching(continues=tuple(continues), split_from=tuple(split_from), merged=tuple(merged))


def _ref_distances(
    points: FloatArray, starts: FloatArray, vectors: FloatArray, len2: FloatArray
) -> FloatArray:
    """(p, k) distance of each of p sets of k points to the matching one of p polylines.

    `starts`, `vectors` (p, s, 3) and `len2` (p, s) describe each polyline's
    segments; zero-length segments (padding, repeated points) count as points.
    """
    # Relative to each polyline's first point, so the squares below stay small.
    origin = starts[:, :1, :]
    p, s = points - origin, starts - origin
    # (p, k, s) products by batched matmul: no (p, k, s, 3) array is ever built.
    along = p @ vectors.transpose(0, 2, 1) - np.einsum("psj,psj->ps", s, vectors)[:, None, :]
    rel2 = (
        np.einsum("pkj,pkj->pk", p, p)[:, :, None]
        - 2.0 * (p @ s.transpose(0, 2, 1))
        + np.einsum("psj,psj->ps", s, s)[:, None, :]
    )
    inverse = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0)[:, None, :]
    t = np.clip(along * inverse, 0.0, 1.0)
    # |rel - t v|^2 = |rel|^2 - 2 t (rel . v) + t^2 |v|^2. It cancels to ~1e-17 m^2
    # on a line's scale, nanometres against a millimetre buffer.
    d2 = rel2 + t * (t * len2[:, None, :] - 2.0 * along)
    return np.sqrt(np.maximum(d2.min(axis=2), 0.0))


def _ref_segments(points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Segment starts and vectors (n, S, 3) and squared lengths (n, S) of padded polylines.

    A one-point line is one zero-length segment; the padding of shorter lines
    gives zero-length segments at their last point, which add no nearer point.
    """
    if points.shape[1] == 1:
        starts, vectors = points, np.zeros_like(points)
    else:
        starts, vectors = points[:, :-1], np.diff(points, axis=1)
    return starts, vectors, np.einsum("nsj,nsj->ns", vectors, vectors)


def _ref_thin_and_pad(lines: Sequence[FloatArray]) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Each line thinned to MAX_MATCH_POINTS evenly picked vertices, padded with its last one.

    (n, K, 3) points and the (n, K) real-point mask, for all lines in one pass.
    The picks are those of np.linspace(0, length - 1, MAX_MATCH_POINTS).round().
    """
    lengths = [len(c) for c in lines]
    width = min(max(lengths), MAX_MATCH_POINTS)
    index = np.array([_ref_pick(k, width) for k in lengths])
    offsets = np.cumsum(lengths) - lengths
    mask = np.arange(width)[None, :] < np.minimum(lengths, MAX_MATCH_POINTS)[:, None]
    return np.concatenate(lines)[offsets[:, None] + index], mask


@functools.cache
def _ref_pick(length: int, width: int) -> npt.NDArray[np.intp]:
    """The `width` vertices of a line of `length` that matching keeps: thinned, then padded."""
    if length > MAX_MATCH_POINTS:
        return np.linspace(0, length - 1, MAX_MATCH_POINTS).round().astype(np.intp)
    return np.minimum(np.arange(width), length - 1)
