"""Which measurement method's rows a target's history, trends and alerts read.

A scan may be measured by several method versions (`crackwatch reprocess`
adds a newer method's rows beside the old ones); figures from two methods are
never mixed. Each target reads one method: the newest that has measured
every scan of the target that any method measured. Where none has (a newer
method measured only the latest scans, or reprocessing covered only some),
the one that measured the most scans, the newest of those on a tie; the
coverage says how far it reaches, so `status` can say what reprocessing
would fill in. Newest means first used latest (its earliest row's id).

Read-only; knows no formatting.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import Target, TargetMethod


@dataclass(frozen=True)
class MethodCoverage:
    """The method a target reads, and how many of its measured scans that method measured."""

    target: str
    method: str
    scans: int
    measured_scans: int
    methods: tuple[str, ...]

    @property
    def complete(self) -> bool:
        return self.scans == self.measured_scans


def active_methods(
    store: Store | Session, targets: Sequence[str] | None = None
) -> dict[str, MethodCoverage]:
    """Per target name (all targets with measurements, or those named), its method; one
    SELECT of the counts record_measurements keeps (TargetMethod), never of the rows."""
    query = select(
        Target.name,
        TargetMethod.method,
        TargetMethod.scans,
        TargetMethod.first_measurement_id,
        Target.measured_scans,
    ).join(Target, Target.id == TargetMethod.target_id)
    if targets is not None:
        query = query.where(Target.name.in_(list(targets)))
    with use_session(store, write=False) as session:
        rows = session.execute(query).all()
    by_target: dict[str, list[tuple[str, int, int]]] = {}
    totals_of: dict[str, int] = {}
    for name, method, scans, first_id, total in rows:
        by_target.setdefault(name, []).append((method, int(scans), int(first_id)))
        totals_of[name] = int(total)
    chosen = {}
    for name, methods in by_target.items():
        method, scans, _ = max(methods, key=lambda m: (m[1], m[2]))
        newest_first = tuple(m[0] for m in sorted(methods, key=lambda m: -m[2]))
        chosen[name] = MethodCoverage(name, method, scans, totals_of[name], newest_first)
    return chosen
