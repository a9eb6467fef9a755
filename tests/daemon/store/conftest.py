"""The store tests' own fixture: SQLite alone, for what only SQLite does."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from crackwatch.daemon.store import Store, open_store, upgrade


@pytest.fixture
def sqlite_store(tmp_path: Path) -> Iterator[Store]:
    """An empty store in `tmp_path / "state"` (real SQLite file), for SQLite's own behaviour."""
    s = open_store(tmp_path / "state")
    upgrade(s)
    yield s
    s.close()
