"""A small real store for the dashboard's tests: daily scans of a widening break, with alerts.

The daemon's own cycle (`run_cycle`) runs on the simulator with a clock that
steps a day per scan, so the store holds kept PTX files, reconstructions,
measurements, break identities and a raised alert, as on site.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

from crackwatch.daemon.pipeline import Processing, run_cycle
from crackwatch.daemon.store import AlertThresholds, Store
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.scene import default_scene

TARGET = "panel-a"
DAYS = 6
# B1 widens 1 mm a day: beyond the 7 mrad scans' noise (about 0.6 mm) within a few days.
RATE_M_PER_DAY = 1.0e-3
START = dt.datetime(2026, 12, 1, 10, 0, tzinfo=dt.UTC)


def fill_store(store: Store, state_dir: Path, *, days: int = DAYS, step_mrad: float = 7.0) -> None:
    """`days` daily cycles of TARGET, the first groove widening at RATE_M_PER_DAY."""
    scene = default_scene()
    grooves = list(scene.grooves)
    grooves[0] = dataclasses.replace(
        grooves[0], width_rate_m_per_s=RATE_M_PER_DAY / 86400, epoch=START
    )
    scene = dataclasses.replace(scene, grooves=tuple(grooves), epoch=START)
    times = iter(START + dt.timedelta(days=i) for i in range(days))
    scanner = SimScanner(scene=scene, step_mrad=step_mrad, clock=lambda: next(times))
    with scanner:
        for _ in range(days):
            run_cycle(
                store, state_dir, TARGET, scanner, Processing(alerts=AlertThresholds(change_mm=0.5))
            )
