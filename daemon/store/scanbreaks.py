"""A scan's measured breaks checked and turned into measurement rows, all at once.

`ScanBreaks.of` checks the breaks a scan's measurement handed over (shapes,
finite values, no negative width) and computes their width figures (median,
mean, max of each profile) in one numpy pass over all of them; `rows` gives
the binds of the measurement insert. On bad input the first bad break is
named, with its scan.

This module runs no statement and knows no identity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store.packing import pack_profiles, pack_sections
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError


@dataclass(frozen=True, eq=False)
class ScanBreaks:
    """A scan's breaks checked, with their width figures computed for all of them at once."""

    breaks: Sequence[MeasuredBreak]
    centrelines: list[FloatArray]
    profiles: list[FloatArray]
    median_m: FloatArray
    mean_m: FloatArray
    max_m: FloatArray
    sigma_m: FloatArray

    @classmethod
    def of(cls, breaks: Sequence[MeasuredBreak], scan_id: int) -> ScanBreaks:
        centrelines = [np.asarray(b.centerline_m, dtype=np.float64) for b in breaks]
        profiles = [np.asarray(b.width_profile_m, dtype=np.float64).reshape(-1) for b in breaks]
        shaped = all(
            c.ndim == 2 and c.shape[1] == 3 and len(c) > 0 and p.size > 0
            for c, p in zip(centrelines, profiles, strict=True)
        )
        if not breaks:
            empty = np.zeros(0)
            return cls(breaks, [], [], empty, empty, empty, empty)
        scalars = np.array(
            [(b.width_sigma_m, b.length_m, b.depth_m) for b in breaks], dtype=np.float64
        )
        flat = np.concatenate(profiles) if shaped else np.zeros(0)
        if not (
            shaped
            and np.isfinite(np.concatenate(centrelines)).all()
            and np.isfinite(flat).all()
            and np.isfinite(scalars).all()
            and flat.min() >= 0
            and scalars[:, 0].min() >= 0
        ):
            # Only on bad input: find the first bad break, for the message.
            for i, b in enumerate(breaks):
                check_break(b, i, scan_id)
        counts = np.array([p.size for p in profiles])
        starts = np.cumsum(counts) - counts
        # Sorted within each break (the break index as the primary key): medians by index.
        ordered = flat[np.lexsort((flat, np.repeat(np.arange(len(profiles)), counts)))]
        median = 0.5 * (ordered[starts + (counts - 1) // 2] + ordered[starts + counts // 2])
        return cls(
            breaks,
            centrelines,
            profiles,
            median,
            np.add.reduceat(flat, starts) / counts,
            np.maximum.reduceat(flat, starts),
            scalars[:, 0],
        )

    def rows(self, scan_id: int, written: MeasurementLinks, time: Any) -> list[dict[str, Any]]:
        """The measurement rows (binds of measurements.INSERT_MEASUREMENT); `time` is the
        scan's, as the driver takes it."""
        columns = {
            "m_break": written.break_ids,
            "m_median": self.median_m.tolist(),
            "m_mean": self.mean_m.tolist(),
            "m_max": self.max_m.tolist(),
            "m_sigma": self.sigma_m.tolist(),
            "m_length": [float(b.length_m) for b in self.breaks],
            "m_depth": [float(b.depth_m) for b in self.breaks],
            "m_points": [int(b.n_points) for b in self.breaks],
            "m_line": written.lines,
            "m_profile": pack_profiles(self.profiles),
            "m_section": pack_sections([b.cross_section for b in self.breaks]),
            "m_change": [None if c is None else c[0] for c in written.changes],
            "m_change_sigma": [None if c is None else c[1] for c in written.changes],
            "m_reference": written.references,
        }
        fixed = {"m_scan": scan_id, "m_method": written.method, "m_time": time}
        names = list(columns)
        return [
            fixed | dict(zip(names, values, strict=True))
            for values in zip(*columns.values(), strict=True)
        ]


@dataclass(frozen=True)
class MeasurementLinks:
    """What ties a scan's measurements to the store: per break (in the scan's order) the
    break it continues, its packed centreline, its change and the change's sigma since
    the break's reference measurement (metres; None where not measured) and that
    reference (None for the reference itself), and the method."""

    method: str
    break_ids: Sequence[int]
    lines: Sequence[bytes]
    changes: Sequence[tuple[float, float] | None]
    references: Sequence[int | None]


def check_break(b: MeasuredBreak, index: int, scan_id: int) -> None:
    """InputError naming break `index` of the scan when its figures cannot be stored."""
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
    if float(b.width_sigma_m) < 0 or float(np.min(profile)) < 0:
        raise InputError(f"{where}: widths and width_sigma_m must not be negative")
