"""Recovery on start: make the state directory and the store agree after a crash.

A cycle writes its raw scan atomically (temporary file, fsync, rename) and then
records it. A kill can land anywhere, which leaves at most:

- a temporary file of an unfinished write: removed (it never became a scan);
- a complete scan file that was not yet recorded: recorded now (it is kept),
  and given to the cycle that was acquiring it;
- a recorded scan that was not yet processed: processed by
  `pipeline.process_pending`;
- a scan kept for a target whose sharers (`scan_of`) had not all kept it yet:
  shared with them now (`share_missed_scans`), then adopted as their orphans.

Nothing here deletes a complete scan.
"""

from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

from sqlalchemy import select

from crackwatch.daemon.pipeline import SCAN_TIME_FORMAT, SCANS_DIR, sha256_of, share_kept_scan
from crackwatch.daemon.store import KeptScan, Store
from crackwatch.daemon.store.cycles import adopt_into_cycle
from crackwatch.daemon.store.models import ScanRecord, Target
from crackwatch.daemon.store.record import mark_scan, record_scan
from crackwatch.drivers.errors import CrackwatchError
from crackwatch.drivers.ptx import read_ptx_scans

log = logging.getLogger(__name__)


def remove_partial_writes(state_dir: Path, targets: Collection[str] | None = None) -> int:
    """Delete temporary files left by interrupted scan writes; count them.

    With `targets`, only in their folders: another daemon sharing the state
    directory may be writing in its own.
    """
    removed = 0
    scans = state_dir / SCANS_DIR
    for tmp in scans.glob("**/.*.tmp"):
        if targets is not None and tmp.parent.relative_to(scans).as_posix() not in targets:
            continue
        tmp.unlink(missing_ok=True)
        removed += 1
    return removed


def adopt_orphan_scans(
    store: Store, state_dir: Path, targets: Collection[str] | None = None
) -> int:
    """Record every complete scan file that the store does not know; count them.

    A scan's folder under scans/ is its target's name ("panel", or "site/panel"
    in a fleet). With `targets`, only their folders are adopted.
    """
    with store.session() as session:
        known = set(session.scalars(select(ScanRecord.path)))
    adopted = 0
    scans = state_dir / SCANS_DIR
    for path in sorted(scans.glob("**/*.ptx")):
        rel = str(path.relative_to(state_dir))
        if rel in known:
            continue
        target = path.parent.relative_to(scans).as_posix()
        if target == "." or (targets is not None and target not in targets):
            continue
        try:
            time = dt.datetime.strptime(path.stem, SCAN_TIME_FORMAT).replace(tzinfo=dt.UTC)
        except ValueError:
            log.warning("ignoring %s: not a scan file name this daemon writes", path)
            continue
        scan_id = record_scan(store, KeptScan(target, time, rel, sha256_of(path), 0, None))
        kept_at = dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC)
        adopt_into_cycle(store, target, scan_id, kept_at)
        try:
            read_ptx_scans(path)
        except CrackwatchError as exc:
            mark_scan(store, scan_id, "failed", error=str(exc))
        adopted += 1
    return adopted


def share_missed_scans(store: Store, state_dir: Path, sharers: Mapping[str, Sequence[str]]) -> int:
    """Share each owner's latest kept scan with those of its sharers that lack it; count them.

    `sharers` maps a target to the targets measured on its scans. A cycle keeps
    the owner's scan first and then each sharer's, before the scanner is told; a
    kill between the two leaves the scan kept for the owner alone, and a scanner
    that does not give it again (the simulator, an instrument that has moved on)
    never would. A sharer lacks the scan when its own latest scan is older than
    the owner's (or it has none). The shared file is an orphan of the sharer's
    folder, which `adopt_orphan_scans` then records into the sharer's cycle.
    """
    shared = 0
    for owner, names in sharers.items():
        latest = _latest_scan(store, owner)
        if latest is None:
            continue
        path, digest, time = latest
        kept = state_dir / path
        if not kept.is_file():
            log.warning("target %s: its latest scan %s is not on disk to share", owner, kept)
            continue
        for name in names:
            own = _latest_scan(store, name)
            if own is not None and own[2] >= time:
                continue
            share_kept_scan(kept, digest, state_dir, name)
            log.info("target %s: shared %s's scan %s kept before a stop", name, owner, path)
            shared += 1
    return shared


def _latest_scan(store: Store, target: str) -> tuple[str, str, dt.datetime] | None:
    """(path, sha256, time) of the target's latest recorded scan."""
    with store.session() as session:
        row = session.execute(
            select(ScanRecord.path, ScanRecord.sha256, ScanRecord.time)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == target)
            .order_by(ScanRecord.time.desc())
            .limit(1)
        ).first()
    return None if row is None else (row[0], row[1], row[2])
