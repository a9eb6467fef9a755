"""Health events worth a message: a scanner unreachable for N cycles, a scan with few points.

- unreachable: the target's cycles failed `unreachable_cycles` times in a row
  (the scanner's errors after its retries); one event per streak, and one when a
  cycle succeeds again;
- few points: the newest scan has less than `min_points_share` of the median point
  count of the target's previous scans (at least three of them): fog, an
  obstruction, a wrong window. One event per such scan.

Events carry a key (see outbox.Notifier.post), a title and a body. "No scan for
N intervals" is not an event here: it is read from the store by `status` and the
dashboard, which work while the daemon is down, when no message could be sent.

Reads the store's scan rows; keeps the streaks in memory.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from sqlalchemy import select

from crackwatch.daemon.store.db import Store, use_session
from crackwatch.daemon.store.models import ScanRecord, Target

USUAL_SCANS = 10
MIN_USUAL = 3


@dataclass(frozen=True)
class Event:
    key: str
    title: str
    body: str


class HealthWatch:
    """Follows each target's cycles and scans; returns the events to send."""

    def __init__(self, unreachable_cycles: int, min_points_share: float) -> None:
        self.unreachable_cycles = unreachable_cycles
        self.min_points_share = min_points_share
        self._streaks: dict[str, int] = {}
        self._outage: dict[str, int] = {}

    def cycle_failed(self, target: str, error: str) -> Event | None:
        n = self._streaks.get(target, 0) + 1
        self._streaks[target] = n
        if n != self.unreachable_cycles:
            return None
        number = self._outage.get(target, 0) + 1
        self._outage[target] = number
        return Event(
            f"unreachable:{target}:{number}",
            f"crackwatch: {target} scanner unreachable",
            f"{target}: {n} cycles in a row failed; the last: {error}",
        )

    def cycle_ok(self, target: str) -> Event | None:
        was = self._streaks.pop(target, 0)
        if was < self.unreachable_cycles:
            return None
        return Event(
            f"reachable:{target}:{self._outage[target]}",
            f"crackwatch: {target} scanner back",
            f"{target}: a cycle succeeded again after {was} failed ones",
        )

    def few_points(self, store: Store, target: str) -> Event | None:
        """An event when the target's newest scan has far fewer points than usual."""
        query = (
            select(ScanRecord.id, ScanRecord.n_points)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == target)
            .order_by(ScanRecord.time.desc())
            .limit(USUAL_SCANS + 1)
        )
        with use_session(store, write=False) as session:
            rows = session.execute(query).all()
        if len(rows) < MIN_USUAL + 1:
            return None
        (scan_id, newest), earlier = rows[0], [n for _, n in rows[1:]]
        usual = statistics.median(earlier)
        if newest >= self.min_points_share * usual:
            return None
        return Event(
            f"points:{target}:{scan_id}",
            f"crackwatch: {target} scan with few points",
            f"{target}: scan {scan_id} has {newest} points, {newest / usual:.0%} of the usual "
            f"{usual:.0f} (median of the {len(earlier)} before it): fog, an obstruction or a "
            "changed window?",
        )
