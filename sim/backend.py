"""The `sim` scanner backend: the virtual HDS 7000 behind the `Scanner` interface.

Importing this module registers the backend as "sim". Each `scan()` simulates the scene
at the time the clock gives, so a fake clock makes a growing groove grow; the truth of
the last scan is kept in `last_truth`. The `beam` option picks the beam model: "ideal"
(one exact ray per beam, the default) or "hds7000" (the card's Gaussian footprint with
64 sub-rays, mixed pixels, power-dependent noise and dropouts). No serial link, no timing
of a real scan (the virtual instrument on a pty or TCP port is another module). The `move`
setting moves the scanner between its scans (`crackwatch.sim.moves`).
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
from crackwatch.sim.instrument import HDS7000, ScanOptions, simulate_scan
from crackwatch.sim.moves import ScannerMove
from crackwatch.sim.optics import BeamProfile
from crackwatch.sim.scene import Scene, default_scene, load_scene
from crackwatch.sim.truth import Truth

IDENTITY = "crackwatch simulated Leica HDS 7000"
# Beam models by name; None is the ideal single ray.
BEAMS: dict[str, BeamProfile | None] = {"ideal": None, "hds7000": HDS7000.beam}


def _utc_now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class SimScanner(Scanner):
    """A simulated HDS 7000.

    Options: `scene` (a Scene, a TOML path or built-in scene name, or None for the default
    scene), `step_mrad` (angular step) or `preset` (a named step of the HDS 7000 profile,
    which wins), `seed` (noise; combined with each scan's time), `clock` (returns the
    current timezone-aware UTC time), `beam` ("ideal", "hds7000" or a `BeamProfile`),
    and through `configure`, `move` (where the scanner stands at each of its scans).
    """

    def __init__(
        self,
        scene: Scene | str | Path | None = None,
        step_mrad: float = 7.0,
        seed: int = 0,
        clock: Callable[[], dt.datetime] = _utc_now,
        beam: str | BeamProfile | None = "ideal",
        preset: str | None = None,
    ) -> None:
        if scene is None:
            scene = default_scene()
        elif not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        self.seed = int(seed)
        self.clock = clock
        self.window_rad: tuple[float, float, float, float] | None = None
        self.step_rad = HDS7000.step_rad(preset) if preset is not None else _step_rad(step_mrad)
        self.beam = _beam(beam)
        self.last_truth: Truth | None = None
        self.move = ScannerMove()
        self.scans_taken = 0
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    def identify(self) -> str:
        return IDENTITY

    def status(self) -> dict[str, Any]:
        return {"ready": self._connected, "simulated": True}

    def configure(self, **settings: Any) -> None:
        """Accepts `step_mrad`, `preset`, `window_rad` (az_min, az_max, el_min, el_max
        or None; within the HDS 7000's field of view) and `move` (a `ScannerMove`, counted
        from the next scan)."""
        unknown = set(settings) - {"step_mrad", "preset", "window_rad", "move"}
        if unknown:
            raise InputError(f"sim scanner: unknown setting(s) {', '.join(sorted(unknown))}")
        if "step_mrad" in settings:
            self.step_rad = _step_rad(settings["step_mrad"])
        if "preset" in settings:
            self.step_rad = HDS7000.step_rad(settings["preset"])
        if "window_rad" in settings:
            window = settings["window_rad"]
            if window is not None:
                HDS7000.check_window(window)
            self.window_rad = window
        if "move" in settings:
            move = settings["move"]
            if not isinstance(move, ScannerMove):
                raise InputError(f"sim scanner: move must be a ScannerMove, got {move!r}")
            self.move, self.scans_taken = move, 0

    def scan(self) -> Scan:
        if not self._connected:
            raise ScannerError("sim scanner: scan() before connect()")
        at = self.clock()
        if not isinstance(at, dt.datetime) or at.tzinfo is None:
            raise ScannerError(f"sim scanner: clock returned {at!r}, not an aware datetime")
        pose_rad, position_m = self.move.pose(self.scans_taken, self.seed)
        scan, self.last_truth = simulate_scan(
            self.scene,
            at,
            step_rad=self.step_rad,
            seed=self.seed,
            beam=self.beam,
            options=ScanOptions(
                pose_rad=pose_rad, position_m=position_m, window_rad=self.window_rad
            ),
        )
        self.scans_taken += 1
        return scan

    def close(self) -> None:
        self._connected = False


def _step_rad(step_mrad: Any) -> float:
    if isinstance(step_mrad, bool) or not isinstance(step_mrad, int | float):
        raise InputError(f"sim scanner: step_mrad must be a number, got {step_mrad!r}")
    if not (math.isfinite(step_mrad) and step_mrad > 0):
        raise InputError(f"sim scanner: step_mrad must be positive, got {step_mrad}")
    return float(step_mrad) * 1e-3


def _beam(beam: Any) -> BeamProfile | None:
    if beam is None or isinstance(beam, BeamProfile):
        return beam
    try:
        return BEAMS[beam]
    except (KeyError, TypeError):
        raise InputError(f"sim scanner: unknown beam {beam!r}; known: {', '.join(BEAMS)}") from None


register_backend("sim", SimScanner)
