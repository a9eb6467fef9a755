"""Copying a store to another database (`crackwatch db copy --to URL`), verified row by row.

For an installation that outgrows its SQLite file: every table of the
source is copied, ids and all, into an empty database at the same schema
revision, then both are read back in id order and compared row by row,
column by column (the values as the models give them: times, JSON, packed
centrelines). The copy is one transaction on the destination: a failure or
a difference leaves it as empty as it was. On PostgreSQL the id sequences
are moved past the copied ids, so the daemon's next rows do not collide.

A table the database keeps by triggers (the scans' counts, scancounts.py) is
not copied: the destination's triggers fill it from the copied rows, and its
counts are compared with the source's. The raw scans are not copied: they
stay in the state directory, whose paths the scans table keeps. This module
migrates neither database beyond making the destination's schema the newest
(`migrate.upgrade`, under its lock).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Column, Connection, Table, bindparam, func, select, text, update

from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.migrate import current_revision, head_revision, upgrade
from crackwatch.daemon.store.models import Base
from crackwatch.daemon.store.scancounts import DERIVED, counted
from crackwatch.drivers.errors import StoreError

BATCH_ROWS = 5000


@dataclass(frozen=True)
class CopyReport:
    """Rows copied and verified, per table, in copying order."""

    rows: dict[str, int]
    revision: str


def copy_store(source: Store, destination: Store) -> CopyReport:
    """Copy every row of `source` into the empty `destination`; verify; return the counts.

    Both must be at this crackwatch's newest schema (the destination is brought
    there if empty). Raises StoreError naming the database and table when the
    destination already holds data, or the table and id of the first row that
    differs after the copy (nothing is then kept).
    """
    head = head_revision()
    if current_revision(source) != head:
        raise StoreError(
            f"{source.location}: at schema revision {current_revision(source)}, not {head}; "
            "run `crackwatch db upgrade` on it first"
        )
    upgrade(destination)
    tables = Base.metadata.sorted_tables
    counts: dict[str, int] = {}
    with (
        source.translate_errors(),
        source.engine.connect() as src,
        destination.connection(write=True) as dst,
    ):
        for table in tables:
            held = dst.scalar(select(func.count()).select_from(table))
            if held:
                raise StoreError(
                    f"{destination.location}: table {table.name} already holds {held} "
                    "row(s); copy into an empty database"
                )
        for table in tables:
            # A derived table is the destination's own triggers' (scancounts.py): verified.
            if not table.info.get(DERIVED):
                counts[table.name] = _copy_table(src, dst, table)
        if destination.shared:
            for table in tables:
                _move_sequence(dst, table)
        for table in tables:
            if not table.info.get(DERIVED):
                _verify_table(src, dst, table, source.location, destination.location)
        if counted(src) != counted(dst):
            raise StoreError(
                f"{destination.location}: the scans' counts differ from {source.location} "
                "after the copy"
            )
    return CopyReport(rows=counts, revision=head)


def _self_references(table: Table) -> list[Column[Any]]:
    """Columns referring to the same table (a break merged into another): set after."""
    return [c for c in table.columns if any(fk.column.table is table for fk in c.foreign_keys)]


def _batches(conn: Connection, table: Table) -> Iterator[list[dict[str, Any]]]:
    query = select(table).order_by(*table.primary_key.columns)
    result = conn.execution_options(yield_per=BATCH_ROWS).execute(query)
    for batch in result.mappings().partitions(BATCH_ROWS):
        yield [dict(row) for row in batch]


def _copy_table(src: Connection, dst: Connection, table: Table) -> int:
    later = _self_references(table)
    (key,) = table.primary_key.columns
    n = 0
    for rows in _batches(src, table):
        deferred = [{c.name: row[c.name] for c in later} | {"_key": row[key.name]} for row in rows]
        for row in rows:
            for column in later:
                row[column.name] = None
        dst.execute(table.insert(), rows)
        pending = [row for row in deferred if any(row[c.name] is not None for c in later)]
        if pending:
            dst.execute(
                update(table)
                .where(key == bindparam("_key"))
                .values({c.name: bindparam(c.name) for c in later}),
                pending,
            )
        n += len(rows)
    return n


def _move_sequence(dst: Connection, table: Table) -> None:
    (key,) = table.primary_key.columns
    dst.execute(
        text(
            f"SELECT setval(pg_get_serial_sequence('{table.name}', '{key.name}'), "
            f"COALESCE((SELECT max({key.name}) FROM {table.name}), 0) + 1, false)"
        )
    )


def _verify_table(
    src: Connection, dst: Connection, table: Table, source: str, destination: str
) -> None:
    """Every row of `table` in both, equal column by column, in id order."""
    (key,) = table.primary_key.columns
    rows = itertools.chain.from_iterable(_batches(src, table))
    copied = itertools.chain.from_iterable(_batches(dst, table))
    for row, other in itertools.zip_longest(rows, copied):
        if other is None:
            raise StoreError(
                f"{destination}: {table.name} id {row[key.name]} missing after the copy"
            )
        if row is None:
            raise StoreError(f"{destination}: {table.name} id {other[key.name]} is not in {source}")
        if not _same_row(row, other):
            column = next(c for c in row if not _same_value(row[c], other.get(c)))
            raise StoreError(
                f"{destination}: {table.name} id {row[key.name]} differs from {source} "
                f"in {column} after the copy ({other.get(column)!r}, not {row[column]!r})"
            )


def _same_row(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return a.keys() == b.keys() and all(_same_value(a[k], b[k]) for k in a)


def _same_value(a: Any, b: Any) -> bool:
    # Packed arrays come back as numpy arrays: equal element by element and in shape.
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    return bool(a == b)
