"""Core statements run on the driver's cursor, compiled once, within SQLAlchemy's transaction.

The paths that run once a scan for years (recording a scan and its
measurements) execute prebuilt statements directly on the DB-API cursor:
SQLAlchemy's execution machinery processes every bind of every row, which
costs more than the statements themselves. `driver_execute` compiles a
statement once per dialect and runs it (execute for a dict, executemany for a
list); `bind_value` converts the few values the driver does not take as they
are (a time as UTC text on SQLite, JSON as text); `utc_of` reads a time back.

This module knows no tables.
"""

from __future__ import annotations

import datetime as dt
import operator
from collections.abc import Callable, Sequence
from typing import Any

from sqlalchemy import Column, Connection, Executable
from sqlalchemy.exc import DBAPIError

# Per (statement, dialect): its SQL, and what makes a row's driver parameters of a dict.
_COMPILED: dict[tuple[int, str], tuple[str, Callable[[dict[str, Any]], Any]]] = {}
_BIND_PROCESSORS: dict[tuple[Column[Any], str], Callable[[Any], Any] | None] = {}


def driver_execute(
    conn: Connection, statement: Executable, rows: dict[str, Any] | list[dict[str, Any]]
) -> Any:
    """Execute (a dict) or executemany (a list) on the driver's cursor, compiled once.

    Only for values the driver takes as they are (ints, floats, bytes, None,
    or a value its column type has converted already). The connection's
    transaction is SQLAlchemy's, begun before any statement runs
    (Store.connection, Session.connection); a driver error comes back as
    SQLAlchemy's DBAPIError, as from any other statement. Returns the driver's
    cursor, to fetch from.
    """
    key = (id(statement), conn.dialect.name)
    if key not in _COMPILED:
        compiled = statement.compile(dialect=conn.dialect)
        # Values fixed in the statement; a bind left to the rows must be in each row.
        fixed = {k: v for k, v in compiled.params.items() if not compiled.binds[k].required}
        if compiled.positional:
            _COMPILED[key] = (compiled.string, _positional(compiled.positiontup or [], fixed))
        else:
            _COMPILED[key] = (compiled.string, lambda row: fixed | row)
    sql, parameters = _COMPILED[key]
    cursor = conn.connection.cursor()
    dbapi_error = conn.dialect.loaded_dbapi.Error
    try:
        if isinstance(rows, dict):
            cursor.execute(sql, parameters(rows))
        else:
            cursor.executemany(sql, [parameters(row) for row in rows])
    except dbapi_error as exc:
        raise DBAPIError.instance(sql, rows, exc, dbapi_error) from exc
    return cursor


def _positional(
    names: Sequence[str], fixed: dict[str, Any]
) -> Callable[[dict[str, Any]], tuple[Any, ...]]:
    """The driver's parameter tuple, in `names` order, of a row over the fixed values."""
    if len(names) == 1:
        # itemgetter of one name gives the bare value, not a 1-tuple.
        (name,) = names
        return lambda row: ((fixed | row)[name],)
    pick = operator.itemgetter(*names)
    if not fixed:
        return pick
    return lambda row: pick(fixed | row)


def bind_value(conn: Connection, column: Column[Any], value: Any) -> Any:
    """`value` as the driver takes it for `column` (a time as UTC text on SQLite, JSON as text)."""
    key = (column, conn.dialect.name)
    if key not in _BIND_PROCESSORS:
        _BIND_PROCESSORS[key] = column.type.dialect_impl(conn.dialect).bind_processor(conn.dialect)
    process = _BIND_PROCESSORS[key]
    return value if process is None else process(value)


def utc_of(value: str | dt.datetime) -> dt.datetime:
    """A time as the driver returns it (UTC text on SQLite) as an aware UTC datetime."""
    if isinstance(value, str):
        return dt.datetime.fromisoformat(value).replace(tzinfo=dt.UTC)
    return value.astimezone(dt.UTC) if value.tzinfo else value.replace(tzinfo=dt.UTC)
