"""Shared fixtures: simulated scans of the built-in scene (cached per session)."""

from __future__ import annotations

import dataclasses
import datetime as dt

import pytest

from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Scene, default_scene
from crackwatch.sim.truth import Truth


@pytest.fixture(scope="session")
def scene() -> Scene:
    return default_scene()


@pytest.fixture(scope="session")
def fine_scan(scene: Scene) -> tuple[Scan, Truth]:
    """The default scene at 2 mrad (about 31k points)."""
    return simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=1)


@pytest.fixture(scope="session")
def plain_scene(scene: Scene) -> Scene:
    """The default panel with no breaks."""
    return dataclasses.replace(scene, grooves=())


def at(scene: Scene, seconds: float) -> dt.datetime:
    return scene.epoch + dt.timedelta(seconds=seconds)
