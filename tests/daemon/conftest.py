"""The daemon's tests' own fixtures: the default scene simulated once per session, and the
state directory's own SQLite store."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from crackwatch.daemon.store import Store, open_store, upgrade
from crackwatch.drivers.scan import Scan
from crackwatch.sim.instrument import simulate_scan
from crackwatch.sim.scene import Scene
from crackwatch.sim.truth import Truth


@pytest.fixture(scope="session")
def fine_scan(scene: Scene) -> tuple[Scan, Truth]:
    """The default scene at 2 mrad (about 31k points)."""
    return simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=1)


@pytest.fixture
def sqlite_store(tmp_path: Path) -> Iterator[Store]:
    """An empty store in `tmp_path / "state"` (real SQLite file), for SQLite's own behaviour."""
    s = open_store(tmp_path / "state")
    upgrade(s)
    yield s
    s.close()
