"""A target's reference scans and each scan's registration to them, in the store.

The current reference of a target is its newest `target_references` row; its `frame`
maps the reference scan's scanner frame onto the target's registered frame (the first
reference's), where identity and history are kept. `record_registration` writes a
scan's registration (and, for a target's first registered scan, makes it the first
reference); `rebase` makes a registered scan the new reference after a deliberate
re-installation, its frame composed with the old one so that identities carry over;
`latest_registration` is what the "moved" health alert reads.

Transforms are 4 x 4 numpy arrays here and 16 numbers (row-major) in the database. No
geometry is computed here (daemon/registration.py does it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import (
    ScanRecord,
    ScanRegistration,
    Target,
    TargetReference,
)
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError


@dataclass(frozen=True)
class ReferenceScan:
    """A target's current reference: its row, its scan (and the scan's kept file,
    relative to the state directory) and its frame in the registered frame."""

    reference_id: int
    scan_id: int
    path: str
    frame: FloatArray


@dataclass(frozen=True)
class RegistrationRow:
    """What is stored of a scan's registration (`problem` None: it registered)."""

    transform: FloatArray | None
    residual_m: float | None = None
    overlap: float | None = None
    spread_m: float | None = None
    problem: str | None = None


@dataclass(frozen=True)
class LatestRegistration:
    """A target's newest registered scan and how far its scanner moved since its reference."""

    scan_id: int
    scanner_id: int | None
    translation_m: float
    rotation_rad: float


def matrix(values: list[float] | None) -> FloatArray | None:
    return None if values is None else np.asarray(values, dtype=np.float64).reshape(4, 4)


def _numbers(transform: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(transform, dtype=np.float64).reshape(16)]


def _size(transform: FloatArray) -> tuple[float, float]:
    cos = (np.trace(transform[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(transform[:3, 3])), float(np.arccos(np.clip(cos, -1.0, 1.0)))


def current_reference(store: Store | Session, target_id: int) -> ReferenceScan | None:
    """The target's current reference scan (None: it has none yet)."""
    with use_session(store, write=False) as session:
        row = session.execute(
            select(TargetReference.id, TargetReference.scan_id, ScanRecord.path,
                   TargetReference.frame)
            .join(ScanRecord, ScanRecord.id == TargetReference.scan_id)
            .where(TargetReference.target_id == target_id)
            .order_by(TargetReference.id.desc())
            .limit(1)
        ).first()  # fmt: skip
    if row is None:
        return None
    return ReferenceScan(int(row[0]), int(row[1]), str(row[2]), matrix(row[3]))  # type: ignore[arg-type]


def target_of_scan(store: Store | Session, scan_id: int) -> int:
    with use_session(store, write=False) as session:
        target_id = session.scalar(select(ScanRecord.target_id).where(ScanRecord.id == scan_id))
    if target_id is None:
        raise InputError(f"no scan with id {scan_id} in the store")
    return int(target_id)


def add_reference(session: Session, target_id: int, scan_id: int, frame: FloatArray) -> int:
    """A new current reference of the target: `scan_id`, whose frame is `frame`."""
    reference_id = session.scalar(
        insert(TargetReference)
        .values(target_id=target_id, scan_id=scan_id, frame=_numbers(frame))
        .returning(TargetReference.id)
    )
    assert reference_id is not None
    return int(reference_id)


def record_registration(
    session: Session, scan_id: int, reference_id: int, row: RegistrationRow
) -> None:
    """Store a scan's registration to the reference `reference_id`, over an earlier one."""
    values: dict[str, object] = {
        "reference_id": reference_id,
        "transform": None if row.transform is None else _numbers(row.transform),
        "residual_m": row.residual_m,
        "overlap": row.overlap,
        "spread_m": row.spread_m,
        "problem": row.problem,
        "translation_m": None,
        "rotation_rad": None,
    }
    if row.transform is not None:
        values["translation_m"], values["rotation_rad"] = _size(row.transform)
    existing = session.scalar(select(ScanRegistration).where(ScanRegistration.scan_id == scan_id))
    if existing is not None:
        for key, value in values.items():
            setattr(existing, key, value)
        session.flush()
        return
    session.execute(insert(ScanRegistration).values(scan_id=scan_id, **values))


def latest_registration(session: Session, target: str) -> LatestRegistration | None:
    """The target's newest scan (by time) that registered, with its move since its
    reference (none when it is the current reference itself)."""
    row = session.execute(
        select(ScanRecord.id, ScanRecord.scanner_id, ScanRegistration.translation_m,
               ScanRegistration.rotation_rad)
        .join(ScanRegistration, ScanRegistration.scan_id == ScanRecord.id)
        .join(Target, Target.id == ScanRecord.target_id)
        .where(Target.name == target, ScanRegistration.problem.is_(None))
        .order_by(ScanRecord.time.desc(), ScanRecord.id.desc())
        .limit(1)
    ).first()  # fmt: skip
    if row is None or row[2] is None:
        return None
    current = session.scalar(
        select(TargetReference.scan_id)
        .join(Target, Target.id == TargetReference.target_id)
        .where(Target.name == target)
        .order_by(TargetReference.id.desc())
        .limit(1)
    )
    if current == row[0]:
        return LatestRegistration(int(row[0]), row[1], 0.0, 0.0)
    return LatestRegistration(int(row[0]), row[1], float(row[2]), float(row[3]))


def registered_frame(store: Store | Session, scan_id: int) -> FloatArray | None:
    """The transform of a registered scan onto its target's registered frame (None: the
    scan has no registration, or did not register)."""
    with use_session(store, write=False) as session:
        row = session.execute(
            select(ScanRegistration.transform, TargetReference.frame)
            .join(TargetReference, TargetReference.id == ScanRegistration.reference_id)
            .where(ScanRegistration.scan_id == scan_id, ScanRegistration.problem.is_(None))
        ).first()
    if row is None or row[0] is None:
        return None
    return matrix(row[1]) @ matrix(row[0])  # type: ignore[operator]


def registration_problem(store: Store | Session, scan_id: int) -> str | None:
    """Why the scan did not register (None: it did, or it has no registration)."""
    with use_session(store, write=False) as session:
        return session.scalar(
            select(ScanRegistration.problem).where(ScanRegistration.scan_id == scan_id)
        )


def rebase(store: Store | Session, target: str, scan_id: int | None = None) -> int:
    """Make a registered scan of `target` (its newest one by default) the new reference;
    returns its scan id. Its frame is its registration composed with its reference's, so
    the breaks known in the registered frame are matched as before."""
    with use_session(store, write=True) as session:
        target_id = session.scalar(select(Target.id).where(Target.name == target))
        if target_id is None:
            raise InputError(f"no target named {target!r} in the store")
        query = (
            select(ScanRecord.id)
            .join(ScanRegistration, ScanRegistration.scan_id == ScanRecord.id)
            .where(ScanRecord.target_id == target_id, ScanRegistration.problem.is_(None))
            .where(ScanRecord.status == "processed")
        )
        if scan_id is not None:
            query = query.where(ScanRecord.id == scan_id)
        chosen = session.scalar(query.order_by(ScanRecord.time.desc()).limit(1))
        if chosen is None:
            what = f"scan {scan_id}" if scan_id is not None else "no scan"
            raise InputError(
                f"target {target!r}: {what} registered to its reference scan and was "
                "measured; a new reference must be one (a scan that did not register "
                "cannot carry the breaks' identities over)"
            )
        frame = registered_frame(session, int(chosen))
        assert frame is not None
        add_reference(session, int(target_id), int(chosen), frame)
        return int(chosen)
