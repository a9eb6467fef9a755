"""One break's measurements by one method as numpy arrays: the `BreakSeries` the store reads.

`history.break_history` and `history.break_series` return it (packedhistory.py
fills it on PostgreSQL); its `trend()` is the break's growth rate and changes
(trends.py). No database here.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.store.trends import Trend, fit_trend
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError

IntArray = npt.NDArray[np.int64]
TimeArray = npt.NDArray[np.datetime64]

_US_PER_DAY = 86400e6


@dataclass(frozen=True, eq=False)
class BreakSeries:
    """One break's measurements by one method, oldest first, as (n,) arrays.

    `time` is datetime64[us] in UTC (numpy keeps no zone); lengths in mm.
    `change_mm` and `change_sigma_mm` are NaN where no change was measured;
    `width_mm` is the break's width level plus each change (the scan's own width where
    no change was measured, history.py); `reference_width_mm` the level each change is
    from (the reference scan's width where the break has no level).
    """

    target: str
    break_label: str
    time: TimeArray
    scan_id: IntArray
    width_mm: FloatArray
    width_sigma_mm: FloatArray
    length_mm: FloatArray
    depth_mm: FloatArray
    change_mm: FloatArray
    change_sigma_mm: FloatArray
    reference_width_mm: FloatArray
    method: str | None = None

    def __len__(self) -> int:
        return len(self.time)

    def days(self) -> FloatArray:
        """Days since the first measurement."""
        if len(self.time) == 0:
            return np.zeros(0)
        return (self.time - self.time[0]).astype(np.float64) / _US_PER_DAY

    def datetimes(self) -> list[dt.datetime]:
        """The times as aware UTC datetimes."""
        return [t.replace(tzinfo=dt.UTC) for t in self.time.astype("datetime64[us]").tolist()]

    def trend_widths(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(days, width, sigma) the trend reads: the width level plus each change, with
        the change's sigma; the raw widths where no change was measured after the
        reference (which is its own, of nought): a trend of one point is none."""
        measured = np.isfinite(self.change_mm)
        if np.count_nonzero(measured) < 2:
            return self.days(), self.width_mm, self.width_sigma_mm
        return (
            self.days()[measured],
            self.reference_width_mm[measured] + self.change_mm[measured],
            self.change_sigma_mm[measured],
        )

    def trend(self) -> Trend:
        """Growth rate and changes over this series (trends.py); needs one measurement."""
        if len(self) == 0:
            raise InputError(f"{self.target} {self.break_label}: no measurements in the range")
        return fit_trend(*self.trend_widths())
