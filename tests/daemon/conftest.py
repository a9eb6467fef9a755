"""Scans the daemon's tests measure: the default scene simulated once per session."""

from __future__ import annotations

import pytest

from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Scene
from crackwatch.sim.truth import Truth


@pytest.fixture(scope="session")
def fine_scan(scene: Scene) -> tuple[Scan, Truth]:
    """The default scene at 2 mrad (about 31k points)."""
    return simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=1)
