"""The measurement tests' blank panel."""

from __future__ import annotations

import dataclasses

import pytest

from crackwatch.sim.scene import Scene


@pytest.fixture(scope="session")
def plain_scene(scene: Scene) -> Scene:
    """The default panel with no breaks."""
    return dataclasses.replace(scene, grooves=())
