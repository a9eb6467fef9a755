"""How a scan is looked at (`ScanView`: the scanner's position, the region), the local
frame it is measured in, and the checks on where its scanner stands.

Georeferenced coordinates sit hundreds or thousands of kilometres from the origin;
squared there (as a Delaunay in-sphere test or a cross product does), a float64 keeps
only millimetres. The scan is therefore measured in a local frame, its coordinates less
an offset near the points, and the offset is kept so that what is reported (the breaks'
centrelines, the mesh) goes back to the file's frame. Translating changes no distance,
angle or grid neighbour, so the measurement itself is the same.

It also refuses a scanner position the points cannot have been scanned from: a cloud
whose file gives no position (and none was given), and one whose points lie beyond any
terrestrial scanner's reach of it (a georeferenced cloud written with its scanner at the
origin, which would be measured as seen from the Earth's centre).

Geometry only: no files, no command line.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.region import Region
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan

# The longest-ranging terrestrial scanners reach about 6 km; points ten kilometres and
# more from the scanner position were not scanned from there.
LONGEST_RANGE_M = 10_000.0


@dataclass(frozen=True)
class ScanView:
    """How to look at a scan file's points.

    Attributes:
        scanner_position: (3,) metres in the file's frame, in place of the file's own
            (or where the file has none); None: the file's.
        source: what names the scan in errors (its file).
        region: the part of the scan to measure (file frame); None: the whole scan.
    """

    scanner_position: FloatArray | None = None
    source: str = "the scan"
    region: Region | None = None


@dataclass(frozen=True)
class LocalFrame:
    """File frame = local frame + `offset_m` (a translation only)."""

    offset_m: FloatArray

    def to_json(self) -> dict[str, list[float]]:
        return {"offset_m": [float(v) for v in self.offset_m]}

    def breaks_in_file_frame(self, breaks: Sequence[MeasuredBreak]) -> tuple[MeasuredBreak, ...]:
        """The breaks with their centrelines moved back to the file's frame."""
        return tuple(
            dataclasses.replace(b, centerline_m=b.centerline_m + self.offset_m) for b in breaks
        )


def with_scanner_position(scan: Scan, position: FloatArray | None, source: str) -> Scan:
    """`scan` seen from `position` (the file's frame) where given, else from its own.

    InputError where neither the file nor the caller gives a position."""
    if position is None:
        if not scan.position_known:
            raise InputError(
                f"{source}: the file stores no scanner position; give it with "
                "--scanner-position X,Y,Z (the file's frame) or in the target's configuration"
            )
        return scan
    position = np.asarray(position, dtype=np.float64)
    if position.shape != (3,) or not np.isfinite(position).all():
        raise InputError(f"{source}: the scanner position must be 3 finite numbers")
    return dataclasses.replace(scan, scanner_position=position, position_known=True)


def check_range(scan: Scan, source: str) -> None:
    """InputError where the points lie beyond any scanner's reach of its position."""
    points = scan.points
    if len(points) == 0:
        return
    ranges = np.linalg.norm(points - scan.scanner_position, axis=1)
    median = float(np.median(ranges))
    if median > LONGEST_RANGE_M:
        where = ", ".join(f"{v:g}" for v in scan.scanner_position)
        raise InputError(
            f"{source}: the points lie a median {median / 1e3:,.0f} km from the scanner "
            f"position ({where}) of the scan, beyond any terrestrial scanner's reach "
            f"({LONGEST_RANGE_M / 1e3:g} km): not where they were scanned from (georeferenced "
            "points written with the scanner at the origin?); give the scanner's position "
            "with --scanner-position X,Y,Z"
        )


def local_frame(scan: Scan) -> tuple[Scan, LocalFrame]:
    """`scan` translated so that its points lie about the origin, and the translation.

    The offset is the points' median rounded to whole metres: any nearby point would do,
    and a round one reads well in the result."""
    points = scan.points
    offset = np.round(np.median(points, axis=0)) if len(points) else np.zeros(3)
    offset = offset + 0.0  # no negative zeros in the result
    local = dataclasses.replace(
        scan, xyz=scan.xyz - offset, scanner_position=scan.scanner_position - offset
    )
    return local, LocalFrame(offset_m=offset)
