"""A scan as the pipeline looks at it: seen from its scanner, cropped to the target's region,
in a local frame, its panel found.

`detect_scan` is the first stage of `analyze` (pipeline.py), and what registration needs of a
reference scan read back from its file (registered.py): the points and which of them lie
in breaks, without the reconstruction. Nothing here reconstructs or measures a break.
"""

from __future__ import annotations

from dataclasses import dataclass

from crackwatch.daemon.beams import grid_cloud
from crackwatch.daemon.frame import (
    LocalFrame,
    ScanView,
    check_range,
    local_frame,
    with_scanner_position,
)
from crackwatch.daemon.measure.analysis import PanelDetection, detect_panel
from crackwatch.daemon.region import crop
from crackwatch.drivers.scan import Scan


@dataclass(frozen=True, eq=False)
class Detected:
    """`seen`: the scan in the file's frame as measured (positioned, cropped, gridded);
    `local`: the same less `frame`'s offset; `panel`: its panel, in the local frame;
    `whole`: the scan positioned, before the region cropped it (`seen` itself where no
    region was given): registration takes the region's surroundings too."""

    seen: Scan
    local: Scan
    frame: LocalFrame
    panel: PanelDetection
    whole: Scan


def detect_scan(scan: Scan, view: ScanView) -> Detected:
    """`scan` seen as `view` says, in its local frame, with its panel detected."""
    source = view.source
    seen = whole = with_scanner_position(scan, view.scanner_position, source)
    if view.region is not None:
        seen = crop(whole, view.region, source)
    check_range(seen, source)
    if seen.shape[0] == 1:
        # an unorganized cloud: its beams' grid from the scanner position
        seen = grid_cloud(seen, source)
    local, frame = local_frame(seen)
    whole = seen if view.region is None else whole
    return Detected(seen=seen, local=local, frame=frame, panel=detect_panel(local), whole=whole)
