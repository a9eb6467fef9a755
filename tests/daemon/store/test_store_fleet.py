"""Several daemons on one database: one owner a target, break numbering safe under concurrency.

Each test runs on SQLite and on PostgreSQL (the `database` fixture).
"""

from __future__ import annotations

import datetime as dt
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select
from test_store import crack

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import KeptScan, open_store, record_measurements, record_scan, upgrade
from crackwatch.daemon.store.cycles import advance_cycle, start_cycle
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.models import Break, Cycle, Measurement
from crackwatch.daemon.store.ownership import claim_targets
from crackwatch.drivers.errors import StoreError

T0 = dt.datetime(2026, 12, 12, 10, 0, tzinfo=dt.UTC)


def test_a_target_has_one_owner(store: Store) -> None:
    first = claim_targets(store, ["site/a", "site/b"], holder="daemon one")
    with pytest.raises(StoreError, match=r"'site/b' is owned by another daemon \(.*daemon one"):
        claim_targets(store, ["site/c", "site/b"], holder="daemon two")
    # All or nothing: site/c was let go again with the refusal.
    third = claim_targets(store, ["site/c"], holder="daemon three")
    first.release()
    second = claim_targets(store, ["site/a", "site/b"], holder="daemon two")
    assert set(second.targets) == {"site/a", "site/b"}
    assert second.unowned(["site/a", "site/c", "site/d"]) == ["site/d"]
    second.release()
    third.release()


@pytest.mark.slow
def test_a_killed_owner_lets_its_targets_go(database: str | Path, tmp_path: Path) -> None:
    store = open_store(database)
    upgrade(store)
    ready = tmp_path / "ready"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import pathlib, time
                from crackwatch.daemon.store import open_store
                from crackwatch.daemon.store.ownership import claim_targets
                claim = claim_targets(open_store({str(database)!r}), ["site/a"], "killed one")
                pathlib.Path({str(ready)!r}).touch()
                time.sleep(600)
                """
            ),
        ]
    )
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert holder.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        with pytest.raises(StoreError, match="killed one"):
            claim_targets(store, ["site/a"], holder="next one")
    finally:
        holder.kill()
        holder.wait()
    # The server (or the kernel, for the lock file) drops the dead process's claim.
    deadline = time.monotonic() + 10
    while True:
        try:
            claim = claim_targets(store, ["site/a"], holder="next one")
            break
        except StoreError:
            assert time.monotonic() < deadline, "the killed owner's claim was never dropped"
            time.sleep(0.1)
    claim.release()
    store.close()


def test_a_second_daemon_on_a_target_stops_with_who_owns_it(store: Store, tmp_path: Path) -> None:
    other = claim_targets(store, ["site/a"], holder="crackwatch run on host-b pid 42")
    busy = start_cycle(store, "site/a")
    advance_cycle(store, busy, "acquiring", attempts=1)
    config = Config(targets=(TargetConfig("site/a", "sim", interval_s=3600),))
    daemon = Daemon(config, tmp_path / "a", store, max_cycles=1)
    with pytest.raises(StoreError, match=r"'site/a' is owned by another daemon.*host-b pid 42"):
        daemon.start()
    # Recovery never ran for a target it does not own: the other daemon's cycle goes on.
    with store.session() as s:
        assert s.scalar(select(Cycle.state).where(Cycle.id == busy)) == "acquiring"
    other.release()


def test_recovery_leaves_other_daemons_cycles_alone(store: Store, tmp_path: Path) -> None:
    other = claim_targets(store, ["site/b"], holder="daemon b")
    theirs = start_cycle(store, "site/b")
    advance_cycle(store, theirs, "acquiring", attempts=1)
    gone = start_cycle(store, "site/removed")
    advance_cycle(store, gone, "acquiring", attempts=1)
    mine = start_cycle(store, "site/a")
    advance_cycle(store, mine, "acquiring", attempts=1)
    config = Config(targets=(TargetConfig("site/a", "sim", interval_s=3600),))
    daemon = Daemon(config, tmp_path / "a", store, max_cycles=1)
    daemon.start()
    daemon.stop()
    daemon.wait()
    with store.session() as s:
        states = dict(s.execute(select(Cycle.id, Cycle.state)).all())
    # Mine and the one of a target nobody runs are settled; the other daemon's is not.
    assert states[mine] == "failed" and states[gone] == "failed"
    assert states[theirs] == "acquiring"
    other.release()


def _record_concurrently(database: str | Path, offsets_m: list[float], rounds: int) -> list:
    """`len(offsets_m)` writers, each recording `rounds` scans of one target at once."""
    stores = [open_store(database) for _ in offsets_m]
    barrier = threading.Barrier(len(stores))
    labels: list[list[str]] = [[] for _ in stores]
    errors: list[BaseException] = []

    def writer(i: int) -> None:
        try:
            for r in range(rounds):
                when = T0 + dt.timedelta(hours=i + r * len(stores))
                scan = record_scan(
                    stores[i], KeptScan("site/a", when, f"{i}-{r}", "0" * 64, 1, None)
                )
                barrier.wait()
                labels[i] += record_measurements(stores[i], scan, [crack(offsets_m[i])])
        except BaseException as exc:  # reported by the test thread
            errors.append(exc)
            barrier.abort()

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(len(stores))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for s in stores:
        s.close()
    assert errors == []
    return labels


def test_concurrent_writers_of_one_target_number_breaks_once(store: Store, database) -> None:
    # Four writers, each its own far break, recording at the same instant: four
    # numbers, each break one label throughout.
    labels = _record_concurrently(database, [0.0, 0.05, 0.10, 0.15], rounds=5)
    assert all(len(set(mine)) == 1 for mine in labels)
    assert sorted(mine[0] for mine in labels) == ["B1", "B2", "B3", "B4"]
    with store.session() as s:
        numbers = s.scalars(select(Break.number).order_by(Break.number)).all()
    assert numbers == [1, 2, 3, 4]


def test_concurrent_writers_of_one_break_match_it(store: Store, database) -> None:
    # The same crack recorded by four writers at once is one break, not four.
    labels = _record_concurrently(database, [0.0, 0.0, 0.0, 0.0], rounds=3)
    assert {label for mine in labels for label in mine} == {"B1"}
    with store.session() as s:
        assert s.scalar(select(func.count()).select_from(Break)) == 1
        assert s.scalar(select(func.count()).select_from(Measurement)) == 12


def test_a_transaction_that_lost_a_race_is_run_again() -> None:
    errors = pytest.importorskip("psycopg.errors")
    from sqlalchemy.exc import OperationalError

    from crackwatch.daemon.store.db import retry_conflicts

    calls: list[int] = []

    def lost(sqlstate_error: type[Exception], times: int):
        def unit() -> str:
            calls.append(1)
            if len(calls) <= times:
                cause = OperationalError("UPDATE breaks", {}, sqlstate_error("lost"))
                raise StoreError("db: lost") from cause
            return "done"

        return unit

    assert retry_conflicts(lost(errors.SerializationFailure, 2)) == "done"
    assert len(calls) == 3
    calls.clear()
    assert retry_conflicts(lost(errors.DeadlockDetected, 1)) == "done"
    calls.clear()
    with pytest.raises(StoreError):
        retry_conflicts(lost(errors.SerializationFailure, 10), attempts=3)
    assert len(calls) == 3
    calls.clear()
    # Any other failure is not a race: raised at once.
    with pytest.raises(StoreError):
        retry_conflicts(lost(errors.UniqueViolation, 1))
    assert len(calls) == 1
