"""Pieces of one break in line across a stretch the grid does not see, joined into one path.

At a coarse step a groove narrower than the spacing that runs along a row or a column
can lie between two lines of beams for tens of millimetres: no beam there passes the
per-beam threshold nor the line filter's, and the groove comes out as two pieces in
line with a gap between them (45-65 mm at 7 mrad). Measured apart, each piece would be
a break of its own and, through a series, an identity of its own. Two path ends are
taken for one break across the gap when all three hold:

- each points at the other: the other end lies within the lateral tolerance of the end's
  line continued, the two pieces' reaches plus the gap times the angle the end's
  direction is known to (a spacing over the stretch it is read on);
- the gap is no longer than the shorter piece: a direction is not carried further than
  it was seen;
- the beams along the gap (within half a spacing of the straight line across it) are
  deeper than the face: their median depth exceeds the one-sided Gaussian quantile of
  `FALSE_BRIDGES` false joins among the candidates times the median's standard error
  (1.2533 sigma / sqrt(m), sigma the face's noise). A groove between two lines of beams
  still darkens the beams beside it by a fraction of a millimetre; the face between
  two breaks that merely line up reads zero.

The joined path runs straight across the gap, and the break is measured once along all
of it (`profile.measure_path`: stations over a gap take the beams there, so its width
profile shows what the grid saw of the gap). Loops over pairs of path ends (a
handful), never over points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

from crackwatch.drivers.arrays import FloatArray

# Expected number of false joins among a scan's candidate bridges.
FALSE_BRIDGES = 0.01
# An end's direction is read over this many spacings of its path (or all of it).
DIRECTION_SPACINGS = 12.0
# The median's standard error over the mean's, for Gaussian noise (sqrt(pi / 2)).
MEDIAN_EFFICIENCY = 1.2533
# Fewest beams along a gap that can say anything about it.
MIN_GAP_BEAMS = 3


@dataclass(frozen=True, eq=False)
class GapBeams:
    """What a gap is judged on: every panel beam's mouth on the plane (n, 2), its depth
    below the reference (n,), the face's noise sigma, and the point spacing (metres)."""

    uv: FloatArray
    depth_m: FloatArray
    noise_sigma_m: float
    spacing_m: float


@dataclass(frozen=True)
class _End:
    position: FloatArray
    direction: FloatArray
    read_over_m: float


def path_ends(path: FloatArray, spacing_m: float) -> tuple[_End, _End]:
    """Both ends of a (k, 2) path: position, outward unit direction and the length of
    path the direction was read over."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    over = min(DIRECTION_SPACINGS * spacing_m, float(arc[-1]))
    inner_first = path[int(np.searchsorted(arc, over))]
    inner_last = path[int(np.searchsorted(arc, arc[-1] - over))]
    ends = []
    for end, inner in ((path[0], inner_first), (path[-1], inner_last)):
        step = end - inner
        ends.append(_End(end, step / max(float(np.linalg.norm(step)), 1e-12), over))
    return ends[0], ends[1]


def _in_line(a: _End, b: _End, reaches_m: float, spacing_m: float) -> bool:
    """Whether ends `a` and `b` point at each other within the tolerance."""
    step = b.position - a.position
    gap = float(np.linalg.norm(step))
    for end, towards in ((a, step), (b, -step)):
        along = float(towards @ end.direction)
        if along <= 0:
            return False
        lateral = abs(float(towards[0] * end.direction[1] - towards[1] * end.direction[0]))
        if lateral > reaches_m + gap * spacing_m / max(end.read_over_m, spacing_m):
            return False
    return True


def gap_median_m(a: FloatArray, b: FloatArray, beams: GapBeams) -> tuple[float, int]:
    """The median depth of the beams within half a spacing of the segment a-b, strictly
    between its ends, and how many there are."""
    d = b - a
    length = float(np.linalg.norm(d))
    if length == 0:
        return 0.0, 0
    unit = d / length
    rel = beams.uv - a
    t = rel @ unit
    lateral = np.abs(rel[:, 0] * unit[1] - rel[:, 1] * unit[0])
    near = (t > 0) & (t < length) & (lateral <= beams.spacing_m / 2)
    if not near.any():
        return 0.0, 0
    return float(np.median(beams.depth_m[near])), int(near.sum())


def _length(path: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def bridged(
    paths: list[FloatArray], reaches_m: list[float], beams: GapBeams
) -> tuple[list[FloatArray], list[list[int]]]:
    """The paths with pieces of one break in line across a gap joined (shortest gaps
    first, each end joined once). Returns the paths and, per path, the indices of the
    input paths it was joined from."""
    spacing = beams.spacing_m
    ends = [path_ends(p, spacing) for p in paths]
    lengths = [_length(p) for p in paths]
    geometric = []
    for i in range(len(paths)):
        for j in range(i + 1, len(paths)):
            for ei, a in enumerate(ends[i]):
                for ej, b in enumerate(ends[j]):
                    gap = float(np.linalg.norm(b.position - a.position))
                    if gap > min(lengths[i], lengths[j]):
                        continue
                    if _in_line(a, b, reaches_m[i] + reaches_m[j], spacing):
                        geometric.append((gap, i, ei, j, ej))
    if not geometric:
        return list(paths), [[k] for k in range(len(paths))]
    k = float(-ndtri(FALSE_BRIDGES / len(geometric)))
    joins = []
    for gap, i, ei, j, ej in geometric:
        median, m = gap_median_m(ends[i][ei].position, ends[j][ej].position, beams)
        if m >= MIN_GAP_BEAMS and median > k * MEDIAN_EFFICIENCY * beams.noise_sigma_m / np.sqrt(m):
            joins.append((gap, i, ei, j, ej))
    return _joined(paths, sorted(joins))


def _joined(
    paths: list[FloatArray], joins: list[tuple[float, int, int, int, int]]
) -> tuple[list[FloatArray], list[list[int]]]:
    """The paths joined at the given (gap, path, end, path, end) pairs, in order, each end
    once and never into a loop."""
    chains: list[list[tuple[int, bool]] | None] = [[(k, False)] for k in range(len(paths))]
    owner = list(range(len(paths)))
    used: set[tuple[int, int]] = set()
    for _, i, ei, j, ej in joins:
        if (i, ei) in used or (j, ej) in used or owner[i] == owner[j]:
            continue
        used |= {(i, ei), (j, ej)}
        first, second = chains[owner[i]], chains[owner[j]]
        assert first is not None and second is not None
        # Orient the chains so that path i's end ei is the first's last end, and path
        # j's end ej the second's first.
        if _chain_end(first, i, ei) == "start":
            first = _reversed(first)
        if _chain_end(second, j, ej) == "end":
            second = _reversed(second)
        keep, gone = owner[i], owner[j]
        chains[keep], chains[gone] = first + second, None
        owner = [keep if o == gone else o for o in owner]
    out, groups = [], []
    for chain in chains:
        if chain is None:
            continue
        out.append(np.vstack([paths[k][::-1] if flipped else paths[k] for k, flipped in chain]))
        groups.append(sorted(k for k, _ in chain))
    return out, groups


def _reversed(chain: list[tuple[int, bool]]) -> list[tuple[int, bool]]:
    return [(k, not flipped) for k, flipped in reversed(chain)]


def _chain_end(chain: list[tuple[int, bool]], k: int, end: int) -> str:
    """Whether end `end` (0 first, 1 last) of path `k` is the chain's start or its end."""
    first_k, first_flipped = chain[0]
    if first_k == k and end == (1 if first_flipped else 0):
        return "start"
    return "end"
