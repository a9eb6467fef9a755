"""The history's times as numpy reads them: SQLite's zone-less UTC text, text with an
offset (rows written by hand), and the datetimes PostgreSQL's driver gives."""

from __future__ import annotations

import datetime as dt
import warnings

import numpy as np
import pytest

from crackwatch.daemon.store.history import series_of_rows

UTC_NOON = np.datetime64("2026-12-01T12:00:00.000000", "us")


def _row(time: object) -> tuple[object, ...]:
    return (time, 1, 0.002, 1e-4, 0.2, 0.004, None, None, "4", 0.002, 1e-4)


@pytest.mark.parametrize(
    "time",
    [
        "2026-12-01 12:00:00.000000",
        "2026-12-01 12:00:00.000000+00:00",
        "2026-12-01 14:00:00.000000+02:00",
        "2026-12-01 07:00:00-05:00",
        dt.datetime(2026, 12, 1, 12, tzinfo=dt.UTC),
        dt.datetime(2026, 12, 1, 13, tzinfo=dt.timezone(dt.timedelta(hours=1))),
        dt.datetime(2026, 12, 1, 12),
    ],
)
def test_each_form_of_a_time_reads_as_the_same_utc_instant(time: object) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        series = series_of_rows("t", "B1", [_row(time)], "4")
    assert series.time.tolist() == [UTC_NOON.astype(object)]
