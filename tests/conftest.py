"""Shared fixtures: simulated scans of the built-in scene (cached per session)."""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Iterator
from pathlib import Path

import pytest

from crackwatch.daemon.store import Store, open_store
from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Scene, default_scene
from crackwatch.sim.truth import Truth


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    """An empty store in a fresh state directory (real SQLite file)."""
    s = open_store(tmp_path / "state")
    s.create_all()
    yield s
    s.close()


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
