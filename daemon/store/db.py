"""Opening the store: engine, SQLite settings, sessions, and database errors as StoreError.

`open_store(state_dir)` puts `crackwatch.sqlite` in the state directory; a
database URL (`postgresql+psycopg://...`) is used as given. On SQLite every
connection gets WAL (readers never wait for the writer), a busy timeout
(writers queue instead of failing), foreign keys and synchronous=NORMAL (safe
with WAL, and far fewer fsyncs per scan). Write transactions start with
BEGIN IMMEDIATE so a read-then-write unit takes the write lock up front and
waits on the busy timeout, instead of failing when it tries to upgrade.

A URL's password never leaves this module: the store's `location` (what
errors, logs and `status` name) is the URL with the password masked, and a
driver's message is scrubbed of it before it becomes a StoreError.

This module does not define tables (models.py), queries (record.py,
history.py) nor migrations (migrate.py, which brings the schema up to date).
"""

from __future__ import annotations

import random
import re
import sqlite3
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TypeVar

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from crackwatch.drivers.errors import StoreError

DB_FILENAME = "crackwatch.sqlite"
BUSY_TIMEOUT_MS = 5000
BEGIN_OPTION = "crackwatch_sqlite_begin"
MASK = "***"
# The password of a URL that does not parse: scheme://user:PASSWORD@host...
_URL_PASSWORD = re.compile(r"(?P<head>://[^/:@\s]*:)(?P<password>[^@\s]*)(?=@)")


class Store:
    """An engine and its sessions, with every database failure reported as StoreError.

    Use `with store.session() as s:` for reading and `store.session(write=True)`
    for a unit that writes; each is one transaction, committed on success.
    `store.connection(...)` is the same without the ORM, for the Core
    statements of the paths that run once a scan for years.
    """

    def __init__(self, engine: Engine, location: str, secret: str | None = None) -> None:
        self.engine = engine
        self.location = location
        self._secret = secret
        self._read_sessions = sessionmaker(engine, expire_on_commit=False)
        self._write_engine = engine.execution_options(**{BEGIN_OPTION: "IMMEDIATE"})
        self._write_sessions = sessionmaker(self._write_engine, expire_on_commit=False)

    @contextmanager
    def session(self, *, write: bool = False) -> Iterator[Session]:
        maker = self._write_sessions if write else self._read_sessions
        with self.translate_errors(), maker.begin() as session:
            yield session

    @contextmanager
    def connection(self, *, write: bool = False) -> Iterator[Connection]:
        engine = self._write_engine if write else self.engine
        with self.translate_errors(), engine.begin() as connection:
            yield connection

    @contextmanager
    def translate_errors(self) -> Iterator[None]:
        """Database failures, whatever the driver, as a StoreError naming the database."""
        try:
            yield
        except (SQLAlchemyError, sqlite3.Error) as exc:
            detail = exc.orig if isinstance(exc, DBAPIError) else exc
            raise StoreError(f"{self.location}: {self.scrub(str(detail))}") from exc

    @property
    def shared(self) -> bool:
        """A database server several daemons may write to (anything but a SQLite file)."""
        return self.engine.dialect.name != "sqlite"

    def scrub(self, text: str) -> str:
        """`text` with the URL's password, wherever it appears, masked."""
        if self._secret:
            text = text.replace(self._secret, MASK)
        return mask_password(text)

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# PostgreSQL's serialization failure and deadlock: the transaction lost a race and
# was rolled back whole; running it again is safe.
RETRY_SQLSTATES = frozenset({"40001", "40P01"})
RETRY_ATTEMPTS = 5
T = TypeVar("T")


def is_conflict(exc: BaseException) -> bool:
    """A StoreError (or database error) of a transaction rolled back by a lost race."""
    for cause in (exc, exc.__cause__, getattr(exc.__cause__, "orig", None)):
        if getattr(cause, "sqlstate", None) in RETRY_SQLSTATES:
            return True
    return False


def retry_conflicts(unit: Callable[[], T], *, attempts: int = RETRY_ATTEMPTS) -> T:
    """Run `unit` (one whole transaction) again while it fails by a lost race.

    Backs off a little more each time; the last failure is raised as it came.
    """
    for attempt in range(1, attempts + 1):
        try:
            return unit()
        except StoreError as exc:
            if attempt == attempts or not is_conflict(exc):
                raise
            time.sleep(0.01 * 2**attempt * random.random())
    raise AssertionError("unreachable")


@contextmanager
def use_session(store_or_session: Store | Session, *, write: bool) -> Iterator[Session]:
    """A session for one unit of work; a caller's own session is used as is, uncommitted."""
    if isinstance(store_or_session, Session):
        yield store_or_session
    else:
        with store_or_session.session(write=write) as session:
            yield session


@contextmanager
def use_connection(store_or_session: Store | Session, *, write: bool) -> Iterator[Connection]:
    """A Core connection for one unit of work; in a caller's session, that session's own."""
    if isinstance(store_or_session, Session):
        yield store_or_session.connection()
    else:
        with store_or_session.connection(write=write) as connection:
            yield connection


def mask_password(text: str) -> str:
    """`text` with the password of every `scheme://user:password@` in it masked."""
    return _URL_PASSWORD.sub(lambda m: m["head"] + MASK, text)


def is_url(url_or_path: str | Path) -> bool:
    return isinstance(url_or_path, str) and "://" in url_or_path


def open_store(url_or_path: str | Path) -> Store:
    """Open (and check) the store in a state directory, or at a database URL.

    A string with "://" is a URL (`postgresql+psycopg://user:password@host/db`,
    or `postgresql+psycopg:///db?host=/run/postgresql` for a unix socket);
    anything else is a state directory, created if missing. Raises StoreError
    naming the database (the password masked) when the directory cannot be
    created or the database cannot be opened or read.
    """
    secret = None
    if is_url(url_or_path):
        assert isinstance(url_or_path, str)
        try:
            url = make_url(url_or_path)
        except (ArgumentError, ValueError):
            raise StoreError(f"{mask_password(url_or_path)}: not a database URL") from None
        location = url.render_as_string(hide_password=True)
        secret = url.password
    else:
        state_dir = Path(url_or_path).expanduser()
        try:
            state_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{state_dir}: cannot create the state directory ({exc})") from exc
        db_path = (state_dir / DB_FILENAME).resolve()
        url = URL.create("sqlite", database=str(db_path))
        location = str(db_path)

    try:
        engine = create_engine(url, hide_parameters=True)
    except (SQLAlchemyError, ImportError) as exc:
        detail = str(exc).replace(secret, MASK) if secret else str(exc)
        hint = " (pip install 'crackwatch[postgres]')" if isinstance(exc, ImportError) else ""
        raise StoreError(
            f"{location}: cannot open the database ({mask_password(detail)}){hint}"
        ) from None
    if engine.dialect.name == "sqlite":
        _configure_sqlite(engine)
    store = Store(engine, location, None if secret is None else str(secret))
    # Connecting reads the file header, so a corrupt or unreadable file fails here,
    # at open, rather than in the middle of a monitoring cycle.
    with store.translate_errors(), engine.connect() as conn:
        conn.execute(text("SELECT 1"))
    return store


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Let SQLAlchemy emit BEGIN itself (below): pysqlite's own implicit
        # transactions start late and break SAVEPOINT and BEGIN IMMEDIATE.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute("PRAGMA foreign_keys = ON")
            cursor.execute("PRAGMA synchronous = NORMAL")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = conn.get_execution_options().get(BEGIN_OPTION, "")
        # Straight to the driver: this runs for every transaction, and a full
        # SQLAlchemy execution of it cost as much as a scan's statements.
        conn.connection.driver_connection.execute(f"BEGIN {mode}".strip())
