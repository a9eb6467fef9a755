"""Alembic's entry point: runs the revisions on the connection migrate.py hands in.

`crackwatch db upgrade` and the daemon call `migrate.upgrade`, which passes its
own connection (so SQLite's foreign-key switch and the write lock are its
business). Run from the `alembic` command line with `-c daemon/store/alembic.ini
-x url=...`, it opens that URL itself. Batch mode, because SQLite cannot alter
most of a table in place.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from crackwatch.daemon.store.models import Base

config = context.config


def _configure(**kwargs: object) -> None:
    context.configure(
        target_metadata=Base.metadata,
        render_as_batch=True,
        # SQLite runs DDL inside a transaction: a failed upgrade leaves the old schema.
        transactional_ddl=True,
        **kwargs,
    )


def run_offline() -> None:
    _configure(url=context.get_x_argument(as_dictionary=True).get("url"), literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _configure(connection=connection)
        with context.begin_transaction():
            context.run_migrations()
        return
    url = context.get_x_argument(as_dictionary=True).get("url")
    if not url:
        raise SystemExit("give the database with -x url=sqlite:////path/to/crackwatch.sqlite")
    with create_engine(url).connect() as conn:
        _configure(connection=conn)
        with context.begin_transaction():
            context.run_migrations()
        conn.commit()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
