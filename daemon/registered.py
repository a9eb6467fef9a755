"""Each scan placed in its target's registered frame before its breaks are recorded.

`place_scan` registers a measured scan (its points outside the breaks, in the file's
frame) to its target's current reference scan
(daemon/registration.py) and gives a `Placement`: the transform onto the registered
frame, or why the scan did not register. A target's first scan becomes its first
reference (the identity). The reference's prepared clouds are kept in memory, so a
reference is read back from its kept file and detected again only once per process (or
after a rebase). A target's region is measured, but the whole scan (its breaks left out)
is registered. `record_placement` writes the placement in the caller's transaction;
`Placement.breaks` moves the breaks' centrelines into the registered frame, where
identity matching (store/identity.py) compares them.

Without small_gicp (the `registration` extra) scans are not registered and their breaks
are compared in the scanner's frame, as a scanner that never moves would have them; the
log says so once. Registration needs the surroundings in the scan (the panel's sides, a
floor, a wall): a flat face alone does not fix the scanner's pose. A target whose
reference scan does not fix one is not registered either (the log says so once per
reference and process); a scan that does not register to a reference that does is
kept, marked failed with why, and not compared.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from sqlalchemy.orm import Session

from crackwatch.daemon import registration
from crackwatch.daemon.detect import detect_scan
from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.measure.analysis import PanelDetection
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.registration import Reference, Registration, Scales
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.registrations import (
    RegistrationRow,
    add_reference,
    current_reference,
    record_registration,
    target_of_scan,
)
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import CrackwatchError, GeometryError
from crackwatch.drivers.ptx import read_ptx_scans
from crackwatch.drivers.scan import Scan

log = logging.getLogger(__name__)

# Prepared references kept in memory: one per target a daemon monitors, a few at most.
CACHED_REFERENCES = 16
_prepared: OrderedDict[tuple[str, int], Reference] = OrderedDict()
_warned: list[bool] = []


@dataclass(frozen=True, eq=False)
class Placement:
    """Where a scan lies in its target's registered frame.

    Attributes:
        target_id: the scan's target.
        reference_id: the reference it was registered to (None: it is the target's
            first scan and becomes its first reference).
        row: what is stored of the registration.
        frame: (4, 4) onto the registered frame; None when the scan did not register.
        registration: the registration itself (None for a first reference).
    """

    target_id: int
    reference_id: int | None
    row: RegistrationRow
    frame: FloatArray | None
    registration: Registration | None = None

    @property
    def problem(self) -> str | None:
        return self.row.problem

    def breaks(self, breaks: Sequence[MeasuredBreak]) -> tuple[MeasuredBreak, ...]:
        """The breaks with their centrelines in the registered frame."""
        assert self.frame is not None, "a scan that did not register has no frame"
        return in_frame(breaks, self.frame)

    def to_json(self) -> dict[str, Any]:
        """The result JSON's "registration"."""
        found = self.registration
        return {
            "registered": self.frame is not None,
            "first_reference": self.reference_id is None,
            "problem": self.problem,
            "transform": None if self.row.transform is None else self.row.transform.tolist(),
            "moved_mm": None if found is None else round(found.translation_m * 1e3, 3),
            "rotated_mrad": None if found is None else round(found.rotation_rad * 1e3, 4),
            "residual_mm": None if found is None else round(found.residual_m * 1e3, 4),
            "overlap": None if found is None else round(found.overlap, 4),
        }


def in_frame(breaks: Sequence[MeasuredBreak], frame: FloatArray) -> tuple[MeasuredBreak, ...]:
    """The breaks with their centrelines moved by `frame` (4, 4)."""
    rotation, shift = frame[:3, :3], frame[:3, 3]
    return tuple(
        dataclasses.replace(b, centerline_m=b.centerline_m @ rotation.T + shift) for b in breaks
    )


def registration_points(whole: Scan, seen: Scan, panel: PanelDetection) -> FloatArray:
    """The scan's points (file frame) that take part: the whole scan, but the breaks.

    `seen` is the scan as measured (the target's region of `whole`, or `whole` itself)
    and `panel` its detection; the points in its breaks are left out of `whole`. A
    region's surroundings take part: a flat region alone does not fix the pose, the
    room around it does, and every target of one scanner moves with it.

    Mixed pixels stay: off the panel most are a footprint spread over one surface seen
    at a grazing angle (a floor), the very points that fix the pose; the few blends of
    two surfaces at an edge have no plane near them and drop out of the residual."""
    in_break = panel.on_panel & (panel.depth_m > panel.detection_m)
    if whole is seen:
        return seen.points[~in_break]
    broken = seen.points[in_break]
    if len(broken) == 0:
        return whole.points
    # The region's points are the whole scan's own values, copied: equal, not near.
    distance, _ = cKDTree(broken).query(whole.points, distance_upper_bound=1e-12)
    return whole.points[~(distance == 0.0)]


def scales_of(panel: PanelDetection) -> Scales:
    return Scales(panel.mouths.spacing_m, panel.plane.noise_sigma_m)


def place_scan(
    store: Store, state_dir: Path, scan_id: int, points: FloatArray, scales: Scales, view: ScanView
) -> Placement | None:
    """Register the scan `scan_id` to its target's reference: `points` (n, 3), file frame,
    are its points that take part (`registration_points`), `scales` its panel's
    (`scales_of`), `view` how the target's scans are seen (its reference's too).

    None without small_gicp, or when the reference's geometry does not fix a pose (its
    scans are then compared in the scanner's frame, as before registration). Raises
    GeometryError (naming the reference scan) when the scan has too few points to
    register, and a CrackwatchError when the reference scan's file cannot be read back.
    """
    if not registration.available():
        if not _warned:
            _warned.append(True)
            log.warning(
                "scans are not registered (small_gicp is not installed: pip install "
                "'crackwatch[registration]'): a moved scanner is neither told nor corrected"
            )
        return None
    target_id = target_of_scan(store, scan_id)
    reference = current_reference(store, target_id)
    if reference is None:
        try:
            prepared = registration.prepare(points, scales)
        except GeometryError as exc:
            # Too small to be a reference: the next scan is offered as the first one.
            log.warning("scan %d is not a reference scan: %s", scan_id, exc)
            return None
        _remember(store, scan_id, prepared)
        return Placement(target_id, None, RegistrationRow(np.eye(4)), np.eye(4))
    prepared = _prepared_reference(store, state_dir, reference.scan_id, reference.path, view)
    if prepared.problem is not None:
        return None
    try:
        found = registration.register(prepared, points, scales)
    except GeometryError as exc:
        raise GeometryError(f"registration to reference scan {reference.scan_id}: {exc}") from None
    problem = found.problem()
    row = RegistrationRow(found.transform, found.residual_m, found.overlap, found.spread_m, problem)
    frame = None if problem is not None else reference.frame @ found.transform
    return Placement(target_id, reference.reference_id, row, frame, found)


def record_placement(session: Session, scan_id: int, placement: Placement) -> None:
    """Store the placement (a first reference becomes the target's reference)."""
    reference_id = placement.reference_id
    if reference_id is None:
        reference_id = add_reference(session, placement.target_id, scan_id, np.eye(4))
    record_registration(session, scan_id, reference_id, placement.row)


def _prepared_reference(
    store: Store, state_dir: Path, scan_id: int, path: str, view: ScanView
) -> Reference:
    key = (store.location, scan_id)
    if key in _prepared:
        _prepared.move_to_end(key)
        return _prepared[key]
    try:
        scan = read_ptx_scans(state_dir / path)[0]
        detected = detect_scan(scan, view)
    except CrackwatchError as exc:
        raise type(exc)(f"reference scan {scan_id} ({path}): {exc}") from None
    prepared = registration.prepare(
        registration_points(detected.whole, detected.seen, detected.panel),
        scales_of(detected.panel),
    )
    _remember(store, scan_id, prepared)
    return prepared


def _remember(store: Store, scan_id: int, prepared: Reference) -> None:
    if prepared.problem is not None:
        log.warning(
            "reference scan %d: %s; the target's scans are compared in the scanner's frame, "
            "a moved scanner is neither told nor corrected",
            scan_id,
            prepared.problem,
        )
    _prepared[(store.location, scan_id)] = prepared
    while len(_prepared) > CACHED_REFERENCES:
        _prepared.popitem(last=False)
