"""The virtual HDS 7000: an organized grid of beams cast into a scene, with range noise.

`simulate_scan` lays beams at exactly `step_rad` in azimuth and elevation over a window
(by default the panel's angular extent plus a margin), casts them exactly, adds Gaussian
range noise along each beam and a simple intensity, and returns the `Scan` with the
`Truth` of the grooves at the scan time.

Not modelled yet: beam divergence and footprint, mixed pixels, range-dependent noise,
angular jitter, the instrument's scan pattern timing.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan, ScanSettings
from crackwatch.sim.raycast import Surface, cast_detailed
from crackwatch.sim.scene import Scene
from crackwatch.sim.truth import Truth, truth_at

FloatArray = npt.NDArray[np.float64]

SCANNER_NAME = "sim-hds7000"
MARGIN_STEPS = 3
MAX_BEAMS = 20_000_000
# Reflectance factors of the intensity model (intensity = factor * |cos incidence|).
WOOD_REFLECTANCE = 0.8
WALL_REFLECTANCE = 0.35
_UNIX_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)


def simulate_scan(
    scene: Scene,
    at: dt.datetime,
    *,
    step_rad: float = 7e-3,
    window_rad: tuple[float, float, float, float] | None = None,
    seed: int = 0,
) -> tuple[Scan, Truth]:
    """One simulated scan of `scene` at time `at` (timezone-aware).

    `window_rad` is (az_min, az_max, el_min, el_max); columns start at az_min and rows at
    el_max, stepping by exactly `step_rad` while inside the window. The noise comes from
    `seed` and the microsecond of `at`, so equal seed and time give identical scans.
    """
    if at.tzinfo is None:
        raise InputError("scan time must be timezone-aware (UTC)")
    if not (math.isfinite(step_rad) and step_rad > 0.0):
        raise InputError(f"step_rad must be positive, got {step_rad}")
    if window_rad is None:
        window_rad = default_window(scene, step_rad)
    azimuth_rad, elevation_rad = beam_grid(window_rad, step_rad)
    el, az = np.meshgrid(elevation_rad, azimuth_rad, indexing="ij")
    cos_el = np.cos(el)
    directions = np.stack([cos_el * np.sin(az), cos_el * np.cos(az), np.sin(el)], -1)
    rows, cols = el.shape

    hits = cast_detailed(directions.reshape(-1, 3), scene, at)
    valid = hits.surface != Surface.NONE
    rng = np.random.default_rng([seed % 2**64, _micros(at) % 2**64])
    noisy_range = hits.range_m + scene.range_noise_m * rng.standard_normal(hits.range_m.shape)
    xyz = directions.reshape(-1, 3) * noisy_range[:, None]
    xyz[~valid] = np.nan
    reflectance = np.where(hits.surface == Surface.BACKGROUND, WALL_REFLECTANCE, WOOD_REFLECTANCE)
    intensity = np.where(valid, np.clip(reflectance * hits.cos_incidence, 0.0, 1.0), 0.0)

    settings = ScanSettings(
        step_rad=step_rad,
        azimuth_window_rad=(float(azimuth_rad[0]), float(azimuth_rad[-1])),
        elevation_window_rad=(float(elevation_rad[-1]), float(elevation_rad[0])),
        scanner=SCANNER_NAME,
    )
    scan = Scan(
        xyz=xyz.reshape(rows, cols, 3),
        intensity=intensity.reshape(rows, cols),
        valid=valid.reshape(rows, cols),
        time=at,
        settings=settings,
    )
    return scan, truth_at(scene, at)


def default_window(scene: Scene, step_rad: float) -> tuple[float, float, float, float]:
    """The panel box's angular extent plus `MARGIN_STEPS` steps on every side."""
    corners = scene.panel.corners_m()
    az = np.arctan2(corners[:, 0], corners[:, 1])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    margin = MARGIN_STEPS * step_rad
    return (
        float(az.min() - margin),
        float(az.max() + margin),
        float(el.min() - margin),
        float(el.max() + margin),
    )


def beam_grid(
    window_rad: tuple[float, float, float, float], step_rad: float
) -> tuple[FloatArray, FloatArray]:
    """Azimuths (columns, increasing) and elevations (rows, decreasing) of the grid."""
    try:
        az_min, az_max, el_min, el_max = (float(v) for v in window_rad)
    except (TypeError, ValueError):
        raise InputError(f"window_rad must be four numbers, got {window_rad!r}") from None
    if not (az_min < az_max and az_max - az_min <= 2 * math.pi):
        raise InputError(f"azimuth window ({az_min}, {az_max}) must be increasing, at most 2 pi")
    if not (-math.pi / 2 <= el_min < el_max <= math.pi / 2):
        raise InputError(f"elevation window ({el_min}, {el_max}) must be increasing in ±pi/2")
    # The small tolerance keeps a window that is an exact multiple of the step inclusive.
    n_cols = math.floor((az_max - az_min) / step_rad + 1e-9) + 1
    n_rows = math.floor((el_max - el_min) / step_rad + 1e-9) + 1
    if n_cols * n_rows > MAX_BEAMS:
        raise InputError(
            f"window of {n_rows} x {n_cols} beams exceeds {MAX_BEAMS}; use a coarser step"
        )
    return az_min + step_rad * np.arange(n_cols), el_max - step_rad * np.arange(n_rows)


def _micros(at: dt.datetime) -> int:
    return (at - _UNIX_EPOCH) // dt.timedelta(microseconds=1)
