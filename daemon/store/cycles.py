"""Monitoring cycles in the store: each one a recorded state machine.

The daemon opens a cycle when its job fires (`start_cycle`, state
"acquiring"), moves it along as the scan is kept, reconstructed, measured and
recorded (`advance_cycle`), or fails it with the reason and the number of
acquisition attempts (`fail_cycle`). On start, recovery gives a scan file
that was written but not recorded to the cycle that wrote it
(`adopt_into_cycle`); then `settle_interrupted_cycles` fails the cycles a crash
left acquiring (their scan never reached the disk) and closes the ones whose
kept scan recovery has since finished.

This module does not schedule anything; scheduler.py does.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Collection

from sqlalchemy import delete, func, select, true, update
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import CYCLE_STATES, Cycle, ScanRecord, Target, utc_now
from crackwatch.daemon.store.record import get_or_create
from crackwatch.drivers.errors import InputError

INTERRUPTED = "interrupted by a restart while acquiring"


def start_cycle(store: Store | Session, target: str) -> int:
    """Open a cycle of `target` in state "acquiring"; its id."""
    with use_session(store, write=True) as session:
        target_id = get_or_create(session, Target, target)
        cycle = Cycle(target_id=target_id, state="acquiring", attempts=0)
        session.add(cycle)
        session.flush()
        return int(cycle.id)


def advance_cycle(
    store: Store | Session,
    cycle_id: int,
    state: str,
    *,
    scan_id: int | None = None,
    attempts: int | None = None,
) -> None:
    """Move a cycle to `state` (one of CYCLE_STATES other than "failed")."""
    if state not in CYCLE_STATES or state == "failed":
        raise InputError(f"cycle {cycle_id}: {state!r} is not a cycle state to advance to")
    values: dict[str, object] = {"state": state, "updated_at": utc_now()}
    if scan_id is not None:
        values["scan_id"] = scan_id
    if attempts is not None:
        values["attempts"] = attempts
    with use_session(store, write=True) as session:
        session.execute(update(Cycle).where(Cycle.id == cycle_id).values(**values))


def fail_cycle(store: Store | Session, cycle_id: int, error: str, *, attempts: int) -> None:
    """Record that a cycle failed, why, and after how many acquisition attempts."""
    with use_session(store, write=True) as session:
        session.execute(
            update(Cycle)
            .where(Cycle.id == cycle_id)
            .values(state="failed", error=error, attempts=attempts, updated_at=utc_now())
        )


def discard_cycle(store: Store | Session, cycle_id: int) -> None:
    """Remove a cycle that acquired nothing because the scanner had nothing new (idle).

    Idle cycles are tallied outside the database (daemon/idle.py); a cycle that
    has kept a scan is never removed.
    """
    with use_session(store, write=True) as session:
        session.execute(delete(Cycle).where(Cycle.id == cycle_id, Cycle.scan_id.is_(None)))


def adopt_into_cycle(
    store: Store | Session, target: str, scan_id: int, kept_at: dt.datetime
) -> int | None:
    """Give an adopted orphan scan to the cycle a crash left acquiring it; that cycle's id.

    The scan file was written by the latest cycle of `target` still "acquiring"
    that started no later than the file (`kept_at`, the host's clock, as the
    cycle's start is): that cycle moves to "kept" with the scan, so recovery
    finishes it instead of failing it. None when no such cycle exists (a scan
    from before cycles were recorded, or copied in by hand).
    """
    with use_session(store, write=True) as session:
        cycle_id = session.scalar(
            select(Cycle.id)
            .join(Target, Target.id == Cycle.target_id)
            .where(Target.name == target, Cycle.state == "acquiring")
            .where(Cycle.started_at <= kept_at)
            .order_by(Cycle.started_at.desc(), Cycle.id.desc())
            .limit(1)
        )
        if cycle_id is None:
            return None
        advance_cycle(session, cycle_id, "kept", scan_id=scan_id)
        return int(cycle_id)


def settle_interrupted_cycles(
    store: Store | Session, targets: Collection[str] | None = None
) -> int:
    """After a crash: fail cycles left acquiring, close those whose scan is done; count.

    With `targets`, only their cycles: on a shared database the others are other
    daemons' cycles, running now.
    """
    with use_session(store, write=True) as session:
        now = utc_now()
        mine = Cycle.target_id.in_(
            select(Target.id).where(true() if targets is None else Target.name.in_(targets))
        )
        failed = session.execute(
            update(Cycle)
            .where(Cycle.state == "acquiring", mine)
            .values(state="failed", error=INTERRUPTED, updated_at=now)
        ).rowcount
        unfinished = session.execute(
            select(Cycle.id, ScanRecord.status)
            .join(ScanRecord, ScanRecord.id == Cycle.scan_id)
            .where(Cycle.state.in_(("kept", "reconstructed", "measured")), mine)
            .where(ScanRecord.status != "kept")
        ).all()
        for cycle_id, scan_status in unfinished:
            state = "recorded" if scan_status == "processed" else "failed"
            session.execute(
                update(Cycle)
                .where(Cycle.id == cycle_id)
                .values(
                    state=state,
                    error=None if state == "recorded" else "processing failed",
                    updated_at=now,
                )
            )
    return int(failed or 0) + len(unfinished)


def targets_with_open_cycles(store: Store | Session) -> list[str]:
    """The targets with a cycle not yet recorded or failed (a crash's, or running now)."""
    query = (
        select(Target.name)
        .join(Cycle, Cycle.target_id == Target.id)
        .where(Cycle.state.not_in(("recorded", "failed")))
        .distinct()
    )
    with use_session(store, write=False) as session:
        return sorted(session.scalars(query))


def cycle_counts(store: Store | Session) -> dict[str, dict[str, int]]:
    """Per target, how many cycles are in each state."""
    query = (
        select(Target.name, Cycle.state, func.count(Cycle.id))
        .join(Cycle, Cycle.target_id == Target.id)
        .group_by(Target.name, Cycle.state)
    )
    counts: dict[str, dict[str, int]] = {}
    with use_session(store, write=False) as session:
        for name, state, n in session.execute(query):
            counts.setdefault(name, {})[state] = int(n)
    return counts
