"""Idle cycles: a cycle whose scanner had nothing new (a watch folder with no new file).

Such a cycle is neither a failure nor a recorded scan, and it happens at every
interval for as long as the vendor's software exports nothing, so it is kept as
a tally per target (how many, the first and the latest) in `idle.json` in the
state directory rather than as a row per poll in the database. The daemon
adds to it (`note_idle`); `crackwatch status` and the dashboard read it
(`idle_tallies`). The file is rewritten atomically; a damaged one reads as
empty and is replaced on the next idle cycle.

This module does not decide what is idle: the scanner says so (NoNewScan).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from crackwatch.drivers.atomic import atomic_write_text

log = logging.getLogger(__name__)

IDLE_FILE = "idle.json"
_lock = threading.Lock()


@dataclass(frozen=True)
class IdleTally:
    """A target's idle cycles: how many, the first and the latest (UTC)."""

    cycles: int
    first: dt.datetime
    last: dt.datetime

    def to_json(self) -> dict[str, object]:
        return {
            "cycles": self.cycles,
            "first": self.first.isoformat(),
            "last": self.last.isoformat(),
        }


def idle_tallies(state_dir: Path) -> dict[str, IdleTally]:
    """Each target's idle tally; empty when there is none (or the file is unreadable)."""
    path = state_dir / IDLE_FILE
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        return {
            name: IdleTally(
                int(t["cycles"]),
                dt.datetime.fromisoformat(t["first"]),
                dt.datetime.fromisoformat(t["last"]),
            )
            for name, t in raw.items()
        }
    except FileNotFoundError:
        return {}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("%s: unreadable idle tally, starting it again: %s", path, exc)
        return {}


def note_idle(state_dir: Path, target: str, at: dt.datetime | None = None) -> IdleTally:
    """Add one idle cycle of `target` at `at` (default now); the new tally."""
    at = at or dt.datetime.now(dt.UTC)
    with _lock:
        tallies = idle_tallies(state_dir)
        old = tallies.get(target)
        tally = IdleTally((old.cycles if old else 0) + 1, old.first if old else at, at)
        tallies[target] = tally
        text = json.dumps({name: t.to_json() for name, t in sorted(tallies.items())}, indent=1)
        state_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(state_dir / IDLE_FILE, text + "\n")
    return tally
