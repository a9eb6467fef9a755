"""The `sim` scanner backend: the virtual HDS 7000 behind the `Scanner` interface.

Importing this module registers the backend as "sim". Each `scan()` simulates the scene
at the time the clock gives, so a fake clock makes a growing groove grow; the truth of
the last scan is kept in `last_truth`. No serial link, no timing of a real scan.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from crackwatch.drivers.errors import InputError, ScannerError
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import Scanner, register_backend
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Scene, default_scene, load_scene
from crackwatch.sim.truth import Truth

IDENTITY = "crackwatch simulated Leica HDS 7000"


def _utc_now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class SimScanner(Scanner):
    """A simulated HDS 7000.

    Options: `scene` (a Scene, a TOML path, or None for the default scene), `step_mrad`
    (angular step), `seed` (noise; combined with each scan's time), `clock` (returns the
    current timezone-aware UTC time).
    """

    def __init__(
        self,
        scene: Scene | str | Path | None = None,
        step_mrad: float = 7.0,
        seed: int = 0,
        clock: Callable[[], dt.datetime] = _utc_now,
    ) -> None:
        if scene is None:
            scene = default_scene()
        elif not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        self.seed = int(seed)
        self.clock = clock
        self.window_rad: tuple[float, float, float, float] | None = None
        self.step_rad = _step_rad(step_mrad)
        self.last_truth: Truth | None = None
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    def identify(self) -> str:
        return IDENTITY

    def status(self) -> dict[str, Any]:
        return {"ready": self._connected, "simulated": True}

    def configure(self, **settings: Any) -> None:
        """Accepts `step_mrad` and `window_rad` (az_min, az_max, el_min, el_max or None)."""
        unknown = set(settings) - {"step_mrad", "window_rad"}
        if unknown:
            raise InputError(f"sim scanner: unknown setting(s) {', '.join(sorted(unknown))}")
        if "step_mrad" in settings:
            self.step_rad = _step_rad(settings["step_mrad"])
        if "window_rad" in settings:
            self.window_rad = settings["window_rad"]

    def scan(self) -> Scan:
        if not self._connected:
            raise ScannerError("sim scanner: scan() before connect()")
        at = self.clock()
        if not isinstance(at, dt.datetime) or at.tzinfo is None:
            raise ScannerError(f"sim scanner: clock returned {at!r}, not an aware datetime")
        scan, self.last_truth = simulate_scan(
            self.scene, at, step_rad=self.step_rad, window_rad=self.window_rad, seed=self.seed
        )
        return scan

    def close(self) -> None:
        self._connected = False


def _step_rad(step_mrad: Any) -> float:
    if isinstance(step_mrad, bool) or not isinstance(step_mrad, int | float):
        raise InputError(f"sim scanner: step_mrad must be a number, got {step_mrad!r}")
    if not (math.isfinite(step_mrad) and step_mrad > 0):
        raise InputError(f"sim scanner: step_mrad must be positive, got {step_mrad}")
    return float(step_mrad) * 1e-3


register_backend("sim", SimScanner)
