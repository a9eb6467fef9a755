"""The dashboard tests' store: filled once per session (webstore.py), copied per test."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from webstore import fill_store

from crackwatch.daemon.store import open_store, upgrade


@pytest.fixture(scope="session")
def filled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Daily scans of a widening break with its alert; the tests only read it."""
    state = tmp_path_factory.mktemp("web") / "state"
    store = open_store(state)
    upgrade(store)
    fill_store(store, state)
    store.close()
    return state


@pytest.fixture
def state(filled: Path, tmp_path: Path) -> Path:
    """A copy of the filled store per test: acknowledging writes to it."""
    copy = tmp_path / "state"
    shutil.copytree(filled, copy)
    return copy
