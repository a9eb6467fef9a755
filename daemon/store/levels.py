"""A break's width level: its reference-scan width pooled over every scan of the break.

A single scan's width wanders along the flat valley of the section fit's misfit
(a narrower deeper section and a wider shallower one fit alike), by up to a
sigma from one scan to the next, while the change since the break's reference
scan, measured on the walls themselves (measure/change.py), does not: a
section model's error is the same in both scans and cancels. So each scan i
with a measured change c_i is also a measurement of the width the break had in
its reference scan, x_i = w_i - c_i, and the level L pools them all:

    L = sum(x_i / v_i) / sum(1 / v_i),   v_i = sigma_w,i^2 + sigma_c,i^2

A break's width in the history (history.py), its trend and its alerts are then
L + c_k for every scan k: the same level for all its scans, so the scan to
scan scatter is that of the changes alone, and the level improves as scans
come in (a history read later gives every scan the level of all scans so far;
the stored rows, each scan's own width among them, are never rewritten).

The level's sigma is the larger of two, both from the data:

- the scans' own: sqrt(n / sum(1 / v_i)), their typical width sigma, NOT
  divided by sqrt(n). The width sigma is the spread of the misfit's profile
  over the width, which is the section family's ambiguity on this break (how
  far the beams leave the width free at this footprint and noise); that
  ambiguity is the same in every scan of the break, and so is any error of the
  section model, so averaging scans does not remove it;
- the scatter's: the standard error of the weighted mean from the x_i's own
  weighted scatter (a Birge ratio), widened by Student's t for few scans to a
  95 % interval's half over 1.96: what the scans say where they disagree more
  than their sigmas.

The sums are order-free and add one scan at a time, so a scan recorded out of
order (recovery) or a method's scans measured again (reprocess: each method its
own level) need no re-reading of the history: `break_levels` keeps, per break
and method, n and the three weighted sums, and the level and sigma they give.

This module computes and writes the levels; it does not read histories (history.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from scipy import stats
from sqlalchemy import Connection, bindparam, insert, select, update

from crackwatch.daemon.store.driver import driver_execute
from crackwatch.daemon.store.models import BreakLevel

LEVELS = BreakLevel.__table__
_Z95 = float(stats.norm.ppf(0.975))


@dataclass(frozen=True)
class LevelSums:
    """A break's pooled sums under one method: n scans, sum(1/v) (1/m^2), sum(x/v)
    (1/m), sum(x^2/v) (dimensionless); x and v as in the module's docstring."""

    n: int
    inverse_sum: float
    weighted_sum: float
    square_sum: float

    @classmethod
    def of_scan(
        cls, width_m: float, width_sigma_m: float, change_m: float, change_sigma_m: float
    ) -> LevelSums | None:
        """One scan's contribution; None where its sigmas leave it without weight."""
        variance = width_sigma_m**2 + change_sigma_m**2
        x = width_m - change_m
        if not (math.isfinite(x) and math.isfinite(variance) and variance > 0):
            return None
        return cls(1, 1.0 / variance, x / variance, x * x / variance)

    def __add__(self, other: LevelSums) -> LevelSums:
        return LevelSums(
            self.n + other.n,
            self.inverse_sum + other.inverse_sum,
            self.weighted_sum + other.weighted_sum,
            self.square_sum + other.square_sum,
        )

    def level_m(self) -> float:
        """The weighted mean of the reference-scan widths the scans give."""
        return self.weighted_sum / self.inverse_sum

    def sigma_m(self) -> float:
        """The larger of the scans' typical sigma and the scatter's standard error."""
        own = math.sqrt(self.n / self.inverse_sum)
        if self.n < 2:
            return own
        level = self.level_m()
        spread = max(self.square_sum - level * self.weighted_sum, 0.0)
        se = math.sqrt(spread / ((self.n - 1) * self.inverse_sum))
        return max(own, se * float(stats.t.ppf(0.975, self.n - 1)) / _Z95)


_READ = select(
    LEVELS.c.break_id,
    LEVELS.c.n,
    LEVELS.c.inverse_sum,
    LEVELS.c.weighted_sum,
    LEVELS.c.square_sum,
).where(
    LEVELS.c.method == bindparam("method"),
    LEVELS.c.break_id.in_(bindparam("break_ids", expanding=True)),
)
_SUMS = {
    "n": bindparam("l_n"),
    "inverse_sum": bindparam("l_inverse"),
    "weighted_sum": bindparam("l_weighted"),
    "square_sum": bindparam("l_square"),
    "level_m": bindparam("l_level"),
    "level_sigma_m": bindparam("l_sigma"),
}
_UPDATE = (
    update(LEVELS)
    .where(LEVELS.c.break_id == bindparam("l_break"), LEVELS.c.method == bindparam("l_method"))
    .values(**_SUMS)
)
_INSERT = insert(LEVELS).values(
    break_id=bindparam("l_break"), method=bindparam("l_method"), **_SUMS
)


def add_to_levels(
    conn: Connection, method: str, contributions: Sequence[tuple[int, LevelSums]]
) -> None:
    """Add each (break id, one scan's sums) to that break's level under `method`,
    creating the level of a break's first scan; in the caller's transaction."""
    if not contributions:
        return
    added: dict[int, LevelSums] = {}
    for break_id, sums in contributions:
        added[break_id] = added[break_id] + sums if break_id in added else sums
    existing = {
        int(row[0]): LevelSums(int(row[1]), float(row[2]), float(row[3]), float(row[4]))
        for row in conn.execute(_READ, {"method": method, "break_ids": sorted(added)})
    }
    updates, inserts = [], []
    for break_id, sums in added.items():
        total = existing[break_id] + sums if break_id in existing else sums
        row = {
            "l_break": break_id,
            "l_method": method,
            "l_n": total.n,
            "l_inverse": total.inverse_sum,
            "l_weighted": total.weighted_sum,
            "l_square": total.square_sum,
            "l_level": total.level_m(),
            "l_sigma": total.sigma_m(),
        }
        (updates if break_id in existing else inserts).append(row)
    if updates:
        driver_execute(conn, _UPDATE, updates)
    if inserts:
        driver_execute(conn, _INSERT, inserts)
