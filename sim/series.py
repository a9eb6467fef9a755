"""A monitoring series: N scans of one panel a day apart, its breaks growing, the tripod settling.

`Series` says how: the number of scans, the growth of each break (mm/day, one value for
all or one per break; it replaces the scene's own width rates), the pose jitter of the
scanner between scans (a rotation about its origin whose rotation vector is drawn
uniformly in the ball of radius `jitter_pose_mrad`, afresh for each scan from the seed
and the scan's index; the first scan is at the nominal pose), the scanner's moves
(`crackwatch.sim.moves`: a jump before some scan and a drift between every two, in
rotation and translation, turned after the jitter) and the interval between scans.
Every scan draws fresh noise (the simulator's noise follows the scan time).
`simulate_series` returns the scans with the truth of each, in its own scanner frame.

Not modelled: growth other than the width's, drift within a scan, seasons (temperature,
moisture).
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.moves import ScannerMove
from crackwatch.sim.optics import BeamProfile
from crackwatch.sim.scene import Scene
from crackwatch.sim.truth import Truth
from crackwatch.sim.variations import Variation

MAX_SCANS = 1000
MAX_JITTER_MRAD = 0.2
_DAY_S = 86400.0


@dataclass(frozen=True)
class Series:
    """How a series is taken (see the module docstring)."""

    scans: int
    growth_mm_per_day: tuple[float, ...] = (0.0,)
    jitter_pose_mrad: float = 0.0
    interval_s: float = _DAY_S
    move: ScannerMove = ScannerMove()  # noqa: RUF009 - frozen, immutable

    def __post_init__(self) -> None:
        if isinstance(self.scans, bool) or not isinstance(self.scans, int):
            raise InputError(f"series scans must be an integer, got {self.scans!r}")
        if not 1 <= self.scans <= MAX_SCANS:
            raise InputError(f"series scans must be in [1, {MAX_SCANS}], got {self.scans}")
        growth = tuple(float(g) for g in self.growth_mm_per_day)
        if not growth or not all(math.isfinite(g) for g in growth):
            raise InputError(f"series growth_mm_per_day must be finite numbers, got {growth}")
        object.__setattr__(self, "growth_mm_per_day", growth)
        j = self.jitter_pose_mrad
        if not (math.isfinite(j) and 0.0 <= j <= MAX_JITTER_MRAD):
            raise InputError(f"series jitter_pose_mrad must be in [0, {MAX_JITTER_MRAD}], got {j}")
        if not (math.isfinite(self.interval_s) and self.interval_s > 0.0):
            raise InputError(f"series interval_s must be positive, got {self.interval_s}")

    def growth_for(self, n_breaks: int) -> tuple[float, ...]:
        """Growth (mm/day) of each of `n_breaks` breaks."""
        if len(self.growth_mm_per_day) == 1:
            return self.growth_mm_per_day * n_breaks
        if len(self.growth_mm_per_day) != n_breaks:
            raise InputError(
                f"series growth_mm_per_day has {len(self.growth_mm_per_day)} values for "
                f"{n_breaks} breaks (give one, or one per break)"
            )
        return self.growth_mm_per_day

    def pose_rad(self, index: int, seed: int) -> tuple[float, float, float]:
        """The scanner's rotation vector for scan `index` (0: the nominal pose)."""
        if index == 0 or self.jitter_pose_mrad == 0.0:
            return (0.0, 0.0, 0.0)
        rng = np.random.default_rng([seed, index, 0x7057])
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        radius = self.jitter_pose_mrad * 1e-3 * rng.random() ** (1.0 / 3.0)
        return tuple(float(v) for v in direction * radius)  # type: ignore[return-value]

    def scanner_pose(
        self, index: int, seed: int
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(rotation vector rad, origin m) of the scanner at scan `index`: the jitter,
        then the move."""
        jitter = self.pose_rad(index, seed)
        if self.move.still:
            return jitter, (0.0, 0.0, 0.0)
        turn, origin = self.move.pose(index, seed)
        rotvec = (Rotation.from_rotvec(turn) * Rotation.from_rotvec(jitter)).as_rotvec()
        return (float(rotvec[0]), float(rotvec[1]), float(rotvec[2])), origin


def growing_scene(scene: Scene, growth_mm_per_day: Sequence[float]) -> Scene:
    """`scene` with break k widening at growth_mm_per_day[k] (no acceleration)."""
    grooves = tuple(
        replace(g, width_rate_m_per_s=rate * 1e-3 / _DAY_S, width_accel_m_per_s2=0.0)
        for g, rate in zip(scene.grooves, growth_mm_per_day, strict=True)
    )
    return replace(scene, grooves=grooves)


def simulate_series(
    scene: Scene,
    series: Series,
    *,
    variation: Variation | None = None,
    seed: int = 0,
    beam: BeamProfile | None = None,
    start: dt.datetime | None = None,
) -> Iterator[tuple[Scan, Truth]]:
    """The scans of a series (lazily, one at a time) with the truth of each."""
    variation = variation or Variation()
    varied = growing_scene(variation.apply(scene), series.growth_for(len(scene.grooves)))
    t0 = start or varied.epoch
    if t0.tzinfo is None:
        raise InputError("series start must be timezone-aware (UTC)")
    # One validation of the last scan's geometry before any scan is taken.
    varied.validate_at(t0 + dt.timedelta(seconds=series.interval_s * (series.scans - 1)))
    for i in range(series.scans):
        at = t0 + dt.timedelta(seconds=series.interval_s * i)
        yield simulate_scan(
            varied,
            at,
            step_rad=variation.step_rad(2.0),
            seed=seed,
            beam=beam,
            options=variation.scan_options(*series.scanner_pose(i, seed)),
        )
