"""Break growth over time: widths and lengths that grow linearly or with acceleration.

A break's nominal width and its length follow `value + rate * dt + accel * dt**2 / 2` from
the break's epoch (a constant acceleration makes the growth speed up, as a crack does that
approaches failure); a longer break extends its tip along its last segment. Everything is
a pure function of the parameters and the elapsed time, so a scan "taken at" a time is
reproducible without any state.

Not modelled: growth driven by load, moisture or temperature, new branches appearing over
time, depth growth, closing below zero (callers reject non-positive results).
"""

from __future__ import annotations

import numpy as np

from crackwatch.drivers.arrays import FloatArray


def grown(value: float, rate_per_s: float, accel_per_s2: float, elapsed_s: float) -> float:
    """`value` after `elapsed_s` seconds at `rate_per_s` with constant `accel_per_s2`."""
    return value + rate_per_s * elapsed_s + 0.5 * accel_per_s2 * elapsed_s * elapsed_s


def extend_tip(vertices_m: FloatArray, extension_m: float) -> FloatArray:
    """The polyline (k, 2) with its last vertex moved `extension_m` along the last segment
    (negative shortens it); the caller keeps the last segment longer than zero."""
    out = np.array(vertices_m, dtype=np.float64)
    if extension_m == 0.0:
        return out
    last = out[-1] - out[-2]
    out[-1] = out[-1] + last / np.linalg.norm(last) * extension_m
    return out
