"""Schema migrations: bring a store's database to the newest revision with Alembic.

`upgrade(store)` is what the daemon runs on start and `crackwatch db upgrade`
runs by hand; `downgrade(store, revision)` goes back, for an older
crackwatch. `upgrade` handles three kinds of database:

- empty: the tables are created from the models and stamped with the newest
  revision (the tests check that the revisions build the same schema);
- made by the first release (tables, no alembic_version): stamped 0001, then
  upgraded;
- at a known revision: upgraded.

The whole upgrade is one transaction that takes the write lock up front (on
PostgreSQL the schema's advisory lock, locks.py), so a second process
upgrading at the same time waits and then finds nothing to do, and a failed
revision leaves the old schema. `require_current` is what everything else
runs on a shared database: it migrates nothing and says what to run when the
schema is not this version's. On SQLite, foreign keys are off
during the upgrade (batch mode copies tables, which would trip them) and
checked afterwards.

This module defines no tables (models.py, migrations/versions/).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from alembic.util.exc import CommandError
from sqlalchemy import Connection, inspect

from crackwatch.daemon.store.db import BEGIN_OPTION, Store
from crackwatch.daemon.store.locks import schema_lock
from crackwatch.daemon.store.models import Base
from crackwatch.drivers.errors import StoreError

MIGRATIONS_DIR = Path(__file__).with_name("migrations")
FIRST_REVISION = "0001"
# The tables the first release created; their presence without alembic_version marks it.
_FIRST_SCHEMA_TABLES = {"targets", "scans", "breaks", "measurements"}


def _config(connection: Connection | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    if connection is not None:
        cfg.attributes["connection"] = connection
    return cfg


def head_revision() -> str:
    """The newest revision this version of crackwatch knows."""
    head = ScriptDirectory.from_config(_config()).get_current_head()
    assert head is not None, "the migrations folder has no revisions"
    return head


def current_revision(store: Store) -> str | None:
    """The database's revision; None for an empty database or one from the first release."""
    with store.translate_errors(), store.engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def require_current(store: Store) -> None:
    """Raise StoreError, saying what to run, unless the schema is this version's newest."""
    known = current_revision(store)
    head = head_revision()
    if known == head:
        return
    if known is None:
        state = "has no crackwatch schema"
    elif known in _known_revisions():
        state = f"is at schema revision {known}, older than this crackwatch's {head}"
    else:
        raise StoreError(
            f"{store.location}: schema revision {known} is not one this crackwatch knows "
            "(a newer crackwatch wrote it); upgrade crackwatch"
        )
    raise StoreError(
        f"{store.location}: the database {state}; run `crackwatch db upgrade` against it "
        "(one process migrates, under a lock) before anything else uses it"
    )


def _known_revisions() -> set[str]:
    return {s.revision for s in ScriptDirectory.from_config(_config()).walk_revisions()}


def upgrade(store: Store, revision: str = "head") -> str:
    """Upgrade the database to `revision` (default the newest); return the revision now in it.

    Raises StoreError naming the database when the upgrade fails or the
    database is at a revision this version does not know (a newer crackwatch
    wrote it).
    """
    return _migrate(store, lambda conn: _upgrade_in_transaction(store, conn, revision))


def downgrade(store: Store, revision: str) -> str:
    """Take the database back to `revision` (with its data converted); the revision now in it.

    For going back to an older crackwatch; each revision's downgrade undoes
    its upgrade. Same transaction and foreign-key handling as `upgrade`.
    """

    def run(conn: Connection) -> None:
        try:
            command.downgrade(_config(conn), revision)
        except CommandError as exc:
            raise StoreError(f"{store.location}: cannot downgrade to {revision} ({exc})") from exc

    return _migrate(store, run)


def _migrate(store: Store, run: Callable[[Connection], None]) -> str:
    """`run` the revisions in one write transaction, foreign keys off and checked after."""
    with store.translate_errors(), store.engine.connect() as conn:
        sqlite = conn.dialect.name == "sqlite"
        if sqlite:
            # Must precede BEGIN: SQLite ignores this pragma inside a transaction.
            _pragma(conn, "foreign_keys = OFF")
        try:
            conn = conn.execution_options(**{BEGIN_OPTION: "IMMEDIATE"})
            with conn.begin():
                if not sqlite:
                    schema_lock(conn)
                run(conn)
                if sqlite:
                    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise StoreError(
                            f"{store.location}: migration left broken foreign keys, rolled "
                            f"back: {broken[:5]}"
                        )
                now = MigrationContext.configure(conn).get_current_revision()
        finally:
            if sqlite:
                _pragma(conn, "foreign_keys = ON")
    assert now is not None
    return now


def _upgrade_in_transaction(store: Store, conn: Connection, revision: str) -> None:
    cfg = _config(conn)
    tables = set(inspect(conn).get_table_names())
    known = MigrationContext.configure(conn).get_current_revision()
    try:
        if known is None and not tables - {"alembic_version"}:
            if revision == "head":
                Base.metadata.create_all(conn)
                command.stamp(cfg, "head")
                return
        elif known is None:
            missing = _FIRST_SCHEMA_TABLES - tables
            if missing:
                raise StoreError(
                    f"{store.location}: not a crackwatch database "
                    f"(no alembic_version, and no table {', '.join(sorted(missing))})"
                )
            command.stamp(cfg, FIRST_REVISION)
        command.upgrade(cfg, revision)
    except CommandError as exc:
        raise StoreError(
            f"{store.location}: cannot upgrade from revision {known} to {revision} ({exc}); "
            "a database written by a newer crackwatch needs that version"
        ) from exc


def _pragma(conn: Connection, pragma: str) -> None:
    dbapi_connection: Any = conn.connection.dbapi_connection
    dbapi_connection.execute(f"PRAGMA {pragma}")
