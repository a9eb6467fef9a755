"""The dashboard tests' store: the session's filled one (tests/conftest.py), copied per test."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture
def state(filled: Path, tmp_path: Path) -> Path:
    """A copy of the filled store per test: acknowledging writes to it."""
    copy = tmp_path / "state"
    shutil.copytree(filled, copy)
    return copy
