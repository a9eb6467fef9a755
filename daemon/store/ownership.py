"""One daemon owns a target: the claim a daemon holds on its targets for as long as it runs.

`claim_targets(store, names, holder)` creates the targets that are new and
claims every one of them, or raises StoreError naming the target and who
holds it. A daemon owns its targets' cycles, recovery and scans; another
daemon (on another scanner host) configured with the same target name is
refused at start instead of numbering the same breaks behind its back.

- On PostgreSQL a claim is a session advisory lock per target (locks.py) on
  a connection the claim keeps open, named after its holder
  (`application_name`), so the refusal says who it is. The server drops the
  locks when that connection ends: a killed daemon's targets are free again
  as soon as the server notices (at once for a closed socket).
- On SQLite (one host) a claim is an flock on one file per target in a
  folder beside the database, holding the holder's name.

`Claim.check()` is run before each cycle: a claim whose connection was lost
may have been taken over, so the daemon must stop rather than go on.

This module decides who owns a target; it schedules nothing.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from sqlalchemy import Connection, insert, select
from sqlalchemy.exc import IntegrityError, SQLAlchemyError

from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.locks import lock_holder, release_target_lock, try_target_lock
from crackwatch.daemon.store.models import Target
from crackwatch.drivers.errors import StoreError

# PostgreSQL keeps the first 63 bytes of an application_name.
_NAME_BYTES = 63


def default_holder() -> str:
    """This process as a claim's holder: "crackwatch run on HOST pid N"."""
    return f"crackwatch run on {socket.gethostname()} pid {os.getpid()}"


def target_ids(store: Store, names: Iterable[str]) -> dict[str, int]:
    """The id of each target, the missing ones created (by whichever daemon comes first)."""
    ids: dict[str, int] = {}
    for name in names:
        for _ in range(2):
            with store.connection(write=True) as conn:
                found = conn.scalar(select(Target.id).where(Target.name == name))
            if found is not None:
                ids[name] = int(found)
                break
            # A second daemon creating the same target at the same moment loses the
            # insert to the unique name, and reads the winner's row on the next turn.
            with (
                store.translate_errors(),
                contextlib.suppress(IntegrityError),
                store.engine.begin() as conn,
            ):
                conn.execute(insert(Target).values(name=name))
        else:
            raise StoreError(f"{store.location}: cannot create target {name!r}")
    return ids


@dataclass(eq=False)
class Claim:
    """The targets a daemon owns, and what holds them (a connection, or lock files)."""

    store: Store
    holder: str
    targets: dict[str, int] = field(default_factory=dict)
    _conn: Connection | None = None
    _files: dict[str, IO[str]] = field(default_factory=dict)

    def claim(self, names: Iterable[str]) -> None:
        """Claim more targets: all of them, or none (StoreError naming the one held)."""
        wanted = [n for n in dict.fromkeys(names) if n not in self.targets]
        ids = target_ids(self.store, wanted)
        taken: list[str] = []
        try:
            for name in wanted:
                self._take(name, ids[name])
                taken.append(name)
                self.targets[name] = ids[name]
        except BaseException:
            self.release(taken)
            raise

    def _take(self, name: str, target_id: int) -> None:
        if self.store.shared:
            conn = self._connection()
            with self.store.translate_errors():
                if try_target_lock(conn, target_id):
                    return
                holder = lock_holder(conn, target_id)
        else:
            holder = self._take_file(name, target_id)
            if holder is None:
                return
        raise StoreError(
            f"{self.store.location}: target {name!r} is owned by another daemon "
            f"({holder or 'which has just let it go; try again'}); one daemon runs a target: "
            "give this scanner's targets their own names (e.g. site/panel) or stop the other"
        )

    def _connection(self) -> Connection:
        if self._conn is None:
            with self.store.translate_errors():
                conn = self.store.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
                name = self.holder.encode()[:_NAME_BYTES].decode(errors="ignore")
                conn.exec_driver_sql(
                    "SELECT set_config('application_name', %(n)s, false)", {"n": name}
                )
            self._conn = conn
        return self._conn

    def _take_file(self, name: str, target_id: int) -> str | None:
        """Lock the target's file; None when taken, else what the holder wrote in it."""
        folder = Path(str(self.store.engine.url.database)).with_suffix(".owners")
        try:
            folder.mkdir(exist_ok=True)
            handle = (folder / f"{target_id}.lock").open("a+", encoding="utf-8")
        except OSError as exc:
            raise StoreError(f"{folder}: cannot keep the targets' owners ({exc})") from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip()
            handle.close()
            return holder
        handle.seek(0)
        handle.truncate()
        handle.write(f"{self.holder} (target {name})\n")
        handle.flush()
        self._files[name] = handle
        return None

    def unowned(self, names: Iterable[str]) -> list[str]:
        """Those of `names` no daemon holds (each claimed for a moment to know, then let go)."""
        free = []
        for name in names:
            if name in self.targets:
                continue
            try:
                self.claim([name])
            except StoreError:
                continue
            self.release([name])
            free.append(name)
        return free

    def check(self) -> None:
        """Raise StoreError unless every claim is still held (its connection alive)."""
        if self._conn is None:
            return
        try:
            self._conn.exec_driver_sql("SELECT 1")
        except SQLAlchemyError as exc:
            raise StoreError(
                f"{self.store.location}: lost the connection that holds this daemon's targets "
                f"({', '.join(self.targets)}); another daemon may own them now: "
                f"{self.store.scrub(str(getattr(exc, 'orig', exc)))}"
            ) from None

    def release(self, names: Iterable[str] | None = None) -> None:
        """Let targets go (all of them by default); the connection closes with the last."""
        for name in list(self.targets if names is None else names):
            target_id = self.targets.pop(name, None)
            handle = self._files.pop(name, None)
            if handle is not None:
                handle.close()
            elif self._conn is not None and target_id is not None:
                with contextlib.suppress(SQLAlchemyError):
                    release_target_lock(self._conn, target_id)
        if not self.targets and self._conn is not None:
            with contextlib.suppress(SQLAlchemyError):
                self._conn.close()
            self._conn = None


def claim_targets(store: Store, names: Iterable[str], holder: str | None = None) -> Claim:
    """Create and claim `names` for this daemon (StoreError if another daemon holds one)."""
    claim = Claim(store, holder or default_holder())
    claim.claim(names)
    return claim
