"""The virtual HDS 7000: an organized grid of beams cast into a scene, with noise.

`simulate_scan` lays beams at exactly `step_rad` in azimuth and elevation over a window
(by default the panel's angular extent plus a margin) and returns the `Scan` with the
`Truth` of the breaks at the scan time. Two beam models:

- `beam=None`, the ideal instrument: one exact ray per beam, Gaussian range noise of the
  scene's constant sigma along the beam, intensity = reflectance x |cos incidence|.
- `beam=BeamProfile(...)` (e.g. `HDS7000.beam`): each beam is sampled by sub-rays over its
  Gaussian footprint (`crackwatch.sim.optics`), mixed into one power-weighted range, with
  range noise and dropouts that depend on the returned power (`crackwatch.sim.noise`),
  and the truth flags the mixed pixels.

`ScanOptions` varies the instrument: the range mixing of the footprint's sub-rays
(`crackwatch.sim.mixing`), the intensity transfer (`crackwatch.sim.intensity`) and the
scanner's pose, a small rotation of the scanner about its origin and a shift of that
origin (a series of scans from a tripod that settles or is bumped): beams keep their grid
directions in the scanner's frame, the scene stays put, and points and truth are given in
the moved scanner's frame. A scene with surroundings (a floor, a side wall) is scanned
over a window wide enough to see them.

The noise comes from `seed` and the microsecond of the scan time only, so equal seed and
time give identical scans; the work is split into chunks of beams, which changes nothing
in the result. Not modelled: the instrument's scan timing (every beam is taken at the
same instant), angular jitter within a scan, tilt compensation, the 360 degree panorama
(a window only).
"""

from __future__ import annotations

import datetime as dt
import math
import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan, ScanSettings
from crackwatch.sim.intensity import IntensityTransfer
from crackwatch.sim.mixing import Mixing
from crackwatch.sim.noise import dropout_probability, range_sigma_m
from crackwatch.sim.optics import BeamProfile, combine, reflectance_of, sub_rays
from crackwatch.sim.raycast import Surface, cast_detailed, cast_rays
from crackwatch.sim.scene import Scene
from crackwatch.sim.truth import Truth, truth_at

SCANNER_NAME = "sim-hds7000"
MARGIN_STEPS = 3
MAX_BEAMS = 20_000_000
# Sub-rays cast at once: bounds the memory (about 1 kB per sub-ray in temporaries).
CHUNK_SUB_RAYS = 1 << 17
MAX_THREADS = 4
# A scanner moved this far from the scene's origin is no longer "the same station".
MAX_POSITION_M = 0.2
# A scene with surroundings is scanned this much wider on every side, so that a floor
# and a side wall a few centimetres off the panel are in view, and stay in view when
# the scanner turns by a few milliradians.
SURROUNDINGS_MARGIN_RAD = 0.03
_UNIX_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)


@dataclass(frozen=True)
class InstrumentProfile:
    """A scanner model: its beam, its named angular steps and its field of view."""

    name: str
    beam: BeamProfile
    presets_rad: Mapping[str, float]
    default_preset: str
    elevation_limits_rad: tuple[float, float]

    def step_rad(self, preset: str | None = None) -> float:
        """The angular step of a preset (the default preset for None)."""
        name = self.default_preset if preset is None else preset
        try:
            return self.presets_rad[name]
        except KeyError:
            raise InputError(
                f"{self.name}: unknown resolution preset {name!r}; known: "
                f"{', '.join(self.presets_rad)}"
            ) from None

    def check_window(self, window_rad: tuple[float, float, float, float]) -> None:
        """Refuse a window (az_min, az_max, el_min, el_max) outside the field of view."""
        try:
            az_min, az_max, el_min, el_max = (float(v) for v in window_rad)
        except (TypeError, ValueError):
            raise InputError(f"window_rad must be four numbers, got {window_rad!r}") from None
        low, high = self.elevation_limits_rad
        if not (low <= el_min < el_max <= high):
            raise InputError(
                f"{self.name}: elevation window ({el_min:.4f}, {el_max:.4f}) rad must lie in "
                f"its field of view ({low:.4f}, {high:.4f}) rad"
            )
        if not (az_min < az_max and az_max - az_min <= 2 * math.pi):
            raise InputError(
                f"azimuth window ({az_min}, {az_max}) must be increasing, at most 2 pi"
            )


@dataclass(frozen=True)
class ScanOptions:
    """Variations of the instrument for one scan (the defaults are the plain simulator).

    Attributes:
        mixing: how a footprint's sub-ray returns mix into one (beam model only; the
            ideal single ray has nothing to mix).
        intensity: the intensity column as a function of returned power and range.
        pose_rad: rotation vector (3,) of the scanner about its origin, radians, in the
            scene's frame: world -> scanner is this rotation's inverse applied to
            directions cast, so a point's scanner coordinates turn by its inverse.
        position_m: the scanner's origin (3,) in the scene's frame, metres (within
            MAX_POSITION_M of the scene's origin).
        window_rad: (az_min, az_max, el_min, el_max) of the beams; columns start at
            az_min and rows at el_max, stepping by exactly the scan's step while inside
            the window. None: the panel's window (`default_window`).
    """

    mixing: Mixing = field(default_factory=Mixing)
    intensity: IntensityTransfer = field(default_factory=IntensityTransfer)
    pose_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    window_rad: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        try:
            pose = tuple(float(v) for v in self.pose_rad)
        except (TypeError, ValueError):
            raise InputError(f"pose_rad must be three numbers, got {self.pose_rad!r}") from None
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise InputError(f"pose_rad must be three finite numbers, got {self.pose_rad!r}")
        if math.hypot(*pose) > 0.05:
            raise InputError(f"pose_rad must be a small rotation (<= 0.05 rad), got {pose}")
        object.__setattr__(self, "pose_rad", pose)
        try:
            position = tuple(float(v) for v in self.position_m)
        except (TypeError, ValueError):
            raise InputError(f"position_m must be three numbers, got {self.position_m!r}") from None
        if len(position) != 3 or not all(math.isfinite(v) for v in position):
            raise InputError(f"position_m must be three finite numbers, got {self.position_m!r}")
        if math.hypot(*position) > MAX_POSITION_M:
            raise InputError(f"position_m must be within {MAX_POSITION_M} m, got {position}")
        object.__setattr__(self, "position_m", position)

    def world_to_scanner(self) -> FloatArray:
        """(3, 3) matrix taking scene-frame vectors to the scanner's frame."""
        return Rotation.from_rotvec(self.pose_rad).as_matrix().T


# The card's 7 mrad step and finer ones by halving; the names are the simulator's, not
# Leica's resolution table. The vertical field of view is the HDS 7000's 320 degrees
# (Leica datasheet): 70 degrees below the horizon up to the zenith.
HDS7000 = InstrumentProfile(
    name="hds7000",
    beam=BeamProfile(),
    presets_rad={
        "card": 7e-3,
        "middle": 3.5e-3,
        "high": 1.75e-3,
        "super": 0.875e-3,
        "ultra": 0.4375e-3,
    },
    default_preset="card",
    elevation_limits_rad=(-math.radians(70.0), math.radians(90.0)),
)


def simulate_scan(
    scene: Scene,
    at: dt.datetime,
    *,
    step_rad: float = 7e-3,
    seed: int = 0,
    beam: BeamProfile | None = None,
    options: ScanOptions | None = None,
) -> tuple[Scan, Truth]:
    """One simulated scan of `scene` at time `at` (timezone-aware).

    `beam` None is the ideal single-ray instrument, a `BeamProfile` the footprint model;
    `options` the instrument's variations and the scan's window (None: the defaults).
    """
    options = options or ScanOptions()
    if at.tzinfo is None:
        raise InputError("scan time must be timezone-aware (UTC)")
    if not (math.isfinite(step_rad) and step_rad > 0.0):
        raise InputError(f"step_rad must be positive, got {step_rad}")
    window_rad = options.window_rad
    if window_rad is None:
        window_rad = default_window(scene, step_rad)
    azimuth_rad, elevation_rad = beam_grid(window_rad, step_rad)
    el, az = np.meshgrid(elevation_rad, azimuth_rad, indexing="ij")
    cos_el = np.cos(el)
    directions = np.stack([cos_el * np.sin(az), cos_el * np.cos(az), np.sin(el)], -1)
    directions = directions.reshape(-1, 3)
    to_scanner = options.world_to_scanner()
    # Row vectors: scanner-frame directions d_s cast along to_scanner.T @ d_s in the scene.
    cast_along = directions @ to_scanner
    rows, cols = el.shape
    rng = np.random.default_rng([seed % 2**64, _micros(at) % 2**64])

    position = np.asarray(options.position_m)
    if beam is None:
        hits = cast_detailed(cast_along, scene, at, origin_m=position)
        valid = hits.surface != Surface.NONE
        noisy_range = hits.range_m + scene.range_noise_m * rng.standard_normal(rows * cols)
        power = reflectance_of(hits, scene) * hits.cos_incidence
        intensity = options.intensity(power, hits.range_m)
        mixed = np.zeros(rows * cols, dtype=bool)
    else:
        range_m, power, mixed = _beam_returns(cast_along, position, scene, at, beam, options)
        # Both draws cover every beam, so a beam's noise does not depend on the others.
        gauss = rng.standard_normal(rows * cols)
        uniform = rng.random(rows * cols)
        returned = power > 0.0
        safe_power = np.where(returned, power, 1.0)
        valid = returned & (uniform >= dropout_probability(safe_power, beam))
        noisy_range = range_m + range_sigma_m(safe_power, scene.range_noise_m, beam) * gauss
        intensity = options.intensity(power, range_m)
        mixed &= valid
    xyz = directions * noisy_range[:, None]
    xyz[~valid] = np.nan
    intensity = np.where(valid, intensity, 0.0)

    settings = ScanSettings(
        step_rad=step_rad,
        quality="ideal" if beam is None else f"footprint-{beam.sub_rays}",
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
    truth = rotated_truth(truth_at(scene, at), to_scanner, position)
    truth = replace(truth, mixed=mixed.reshape(rows, cols))
    return scan, truth


def rotated_truth(
    truth: Truth, to_scanner: FloatArray, position_m: FloatArray | None = None
) -> Truth:
    """`truth` in the frame of a scanner at `position_m` (3,) (None: the origin) turned by
    `to_scanner` (3, 3): its points shifted, then points and normal turned."""
    shift = np.zeros(3) if position_m is None else np.asarray(position_m, dtype=np.float64)
    if np.array_equal(to_scanner, np.eye(3)) and not shift.any():
        return truth
    grooves = tuple(
        replace(
            g,
            start_m=to_scanner @ (g.start_m - shift),
            end_m=to_scanner @ (g.end_m - shift),
            centerline_m=None
            if g.centerline_m is None
            else (g.centerline_m - shift) @ to_scanner.T,
        )
        for g in truth.grooves
    )
    return replace(
        truth,
        grooves=grooves,
        face_center_m=to_scanner @ (truth.face_center_m - shift),
        face_normal=to_scanner @ truth.face_normal,
    )


def _beam_returns(
    directions: FloatArray,
    position_m: FloatArray,
    scene: Scene,
    at: dt.datetime,
    beam: BeamProfile,
    options: ScanOptions,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    """Mixed range, power and mixed flag of each beam, in chunks of beams."""
    n = directions.shape[0]
    range_m = np.empty(n)
    power = np.empty(n)
    mixed = np.empty(n, dtype=bool)
    per_chunk = max(1, CHUNK_SUB_RAYS // beam.sub_rays)

    def run(start: int) -> None:
        part = slice(start, min(n, start + per_chunk))
        origins, rays = sub_rays(directions[part], beam)
        hits = cast_rays(origins + position_m, rays, scene, at)
        returns = combine(hits, reflectance_of(hits, scene), beam, options.mixing)
        range_m[part] = returns.range_m
        power[part] = returns.power
        mixed[part] = returns.mixed

    # numpy releases the GIL in its loops, so threads share the cores; every chunk
    # writes its own slice, so the result does not depend on the order they finish in.
    with ThreadPoolExecutor(max_workers=min(MAX_THREADS, os.cpu_count() or 1)) as pool:
        list(pool.map(run, range(0, n, per_chunk)))
    return range_m, power, mixed


def default_window(scene: Scene, step_rad: float) -> tuple[float, float, float, float]:
    """The panel box's angular extent plus `MARGIN_STEPS` steps on every side (and
    SURROUNDINGS_MARGIN_RAD more when the scene has surroundings)."""
    corners = scene.panel.corners_m()
    az = np.arctan2(corners[:, 0], corners[:, 1])
    el = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    margin = MARGIN_STEPS * step_rad + (SURROUNDINGS_MARGIN_RAD if scene.surroundings else 0.0)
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
