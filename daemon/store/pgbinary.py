"""A query's columns as numpy arrays on PostgreSQL, each packed by the server into one bytea.

A long series (one break's 17,520 hourly measurements over two years) read
row by row costs a Python tuple and an object per value, several times what
the server takes to find the rows (binary COPY is no better: the driver
hands over one message per row). `packed(column, kind)` is the aggregate
`string_agg(<send>(column), '')`: the column's values over the query's rows in
PostgreSQL's binary form (big-endian float8 or int8; timestamptz as int8
microseconds since 2000-01-01), one bytea; `unpacked` turns a row of such
aggregates into arrays with `np.frombuffer`; `fetch_binary` fetches them as bytes.

All the aggregates of one query see the rows in the same order, which is no
particular order: sort the arrays afterwards. A NULL value would be skipped by
the aggregate and misalign its column, so the columns must not hold NULL
(coalesce floats to NaN); `unpacked` refuses columns of different lengths.

PostgreSQL only; this module knows no table.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import BigInteger, LargeBinary, cast, func, literal_column
from sqlalchemy.orm import Session
from sqlalchemy.sql import ColumnElement, Executable

from crackwatch.drivers.errors import StoreError

# Microseconds from 1970-01-01 to PostgreSQL's epoch, 2000-01-01.
PG_EPOCH_US = 946_684_800 * 1_000_000
KINDS = ("float", "int", "time")
_EMPTY = cast(literal_column("''"), LargeBinary)


def packed(column: ColumnElement[Any], kind: str) -> ColumnElement[bytes]:
    """The aggregate of `column` over the rows as one bytea of binary values: "float"
    (float8), "int" (cast to int8) or "time" (timestamptz)."""
    if kind == "float":
        sent = func.float8send(column)
    elif kind == "int":
        sent = func.int8send(cast(column, BigInteger))
    elif kind == "time":
        sent = func.timestamptz_send(column)
    else:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    return func.string_agg(sent, _EMPTY, type_=LargeBinary)


def unpacked(values: Sequence[bytes | None], kinds: Sequence[str]) -> list[np.ndarray]:
    """The arrays of one row of `packed` aggregates (None: the query had no rows):
    float64, int64, or datetime64[us] in UTC."""
    if len(values) != len(kinds):
        raise StoreError(f"packed columns: {len(values)} value(s) for {len(kinds)} kind(s)")
    sizes = {0 if v is None else len(v) for v in values}
    if len(sizes) != 1 or next(iter(sizes)) % 8:
        raise StoreError(
            "packed columns: lengths differ or are not whole 8-byte values "
            f"({sorted(sizes)} bytes): a NULL in a column?"
        )
    columns = []
    for value, kind in zip(values, kinds, strict=True):
        raw = np.frombuffer(value or b"", dtype=">f8" if kind == "float" else ">i8")
        if kind == "time":
            columns.append((raw.astype(np.int64) + PG_EPOCH_US).astype("datetime64[us]"))
        elif kind == "int":
            columns.append(raw.astype(np.int64))
        else:
            columns.append(raw.astype(np.float64))
    return columns


def fetch_binary(session: Session, query: Executable) -> list[tuple[Any, ...]]:
    """The rows of `query` fetched in PostgreSQL's binary format: a bytea arrives as its
    bytes, not as hex text twice its size for the driver to decode (psycopg 3)."""
    connection = session.connection()
    compiled = query.compile(dialect=connection.dialect)
    raw = connection.connection.driver_connection
    if raw is None:
        raise StoreError("packed columns: the session has no database connection")
    with raw.cursor(binary=True) as cursor:
        cursor.execute(str(compiled), compiled.params)
        return [tuple(row) for row in cursor.fetchall()]
