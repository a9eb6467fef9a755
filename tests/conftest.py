"""Shared fixtures: the store on SQLite and on a throw-away PostgreSQL server, the default scene,
the dashboard's filled state directory.

`store` (and `database`, what it is opened from) runs each test that takes it
twice: on a SQLite file in a fresh state directory and on an empty database
of a PostgreSQL server started for the session (pg_server.py). Where no
server can be started the PostgreSQL half skips with the reason, except in
CI (CI=true), where that is a failure.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pg_server import PgServer, ServerUnavailable
from webstore import fill_store

from crackwatch.daemon.blas import one_blas_thread
from crackwatch.daemon.store import Store, open_store, upgrade
from crackwatch.sim.scene import Scene, default_scene

BACKENDS = ("sqlite", "postgresql")


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread() -> Iterator[None]:
    """The tests run the product's code as its commands do: one BLAS thread."""
    with one_blas_thread():
        yield


def _unavailable(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI needs the PostgreSQL tests: {reason}")
    pytest.skip(f"no PostgreSQL server: {reason}")


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PgServer | str]:
    """The session's PostgreSQL server, or why there is none."""
    try:
        server = PgServer.start()
    except ServerUnavailable as exc:
        yield str(exc)
        return
    yield server
    server.stop()


@pytest.fixture
def pg_database(pg_server: PgServer | str) -> Iterator[Callable[[], str]]:
    """Makes empty PostgreSQL databases (their URLs), dropped after the test."""
    if isinstance(pg_server, str):
        _unavailable(pg_server)
    assert isinstance(pg_server, PgServer)
    made: list[str] = []

    def new() -> str:
        made.append(pg_server.new_database())
        return made[-1]

    yield new
    for url in made:
        pg_server.drop_database(url)


@pytest.fixture(params=BACKENDS)
def new_database(request: pytest.FixtureRequest, tmp_path: Path) -> Callable[[], str | Path]:
    """Makes empty databases of the test's backend: state directories, or PostgreSQL URLs."""
    if request.param == "postgresql":
        return request.getfixturevalue("pg_database")
    # The first is tmp_path / "state", where the SQLite tests look for the file.
    names = (f"state{i or ''}" for i in range(1_000_000))
    return lambda: tmp_path / next(names)


@pytest.fixture
def database(new_database: Callable[[], str | Path]) -> str | Path:
    """What `store` is opened from: a state directory (SQLite) or a PostgreSQL URL."""
    return new_database()


@pytest.fixture
def store(database: str | Path) -> Iterator[Store]:
    """An empty store at the newest schema, on each backend."""
    s = open_store(database)
    upgrade(s)
    yield s
    s.close()


@pytest.fixture(scope="session")
def scene() -> Scene:
    """The default scene (sim/scenes/default.toml)."""
    return default_scene()


@pytest.fixture(scope="session")
def filled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A state directory of daily scans of a widening break with its alert (webstore.py),
    for the dashboard and the exports; tests that write copy it."""
    state = tmp_path_factory.mktemp("web") / "state"
    store = open_store(state)
    upgrade(store)
    fill_store(store, state)
    store.close()
    return state
