"""One monitoring cycle: acquire -> keep -> reconstruct -> measure -> register -> record.

Each stage is a plain function; `run_cycle` strings them together for one
target. The raw scan is written (atomically) and recorded in the store before
any processing, so a crash or a processing error never loses a scan: the
daemon finishes kept scans on its next start (`process_pending`).

This module knows no scheduling and no command line.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import time
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from crackwatch.daemon import registration
from crackwatch.daemon.alpha import (
    TILED_ABOVE_POINTS,
    AlphaOptions,
    AlphaShape,
    alpha_shape,
    with_small_pages,
)
from crackwatch.daemon.detect import detect_scan
from crackwatch.daemon.frame import LocalFrame, ScanView
from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.measure.analysis import ScanMeasurement, measure_breaks
from crackwatch.daemon.region import Region
from crackwatch.daemon.registered import (
    Placement,
    place_scan,
    record_placement,
    registration_points,
    scales_of,
)
from crackwatch.daemon.store import KeptScan, ScanReconstruction, Store
from crackwatch.daemon.store.alerts import AlertThresholds, check_alerts, notify
from crackwatch.daemon.store.cycles import advance_cycle, fail_cycle, start_cycle
from crackwatch.daemon.store.db import retry_conflicts, use_session
from crackwatch.daemon.store.record import (
    mark_scan,
    record_measurements,
    record_reconstruction,
    record_scan,
    scan_labels,
    scan_status,
    scans_to_process,
)
from crackwatch.daemon.store.results import DepthMap, record_scan_result
from crackwatch.daemon.store.summaries import refresh_scan
from crackwatch.drivers.errors import CrackwatchError, InputError, StoreError
from crackwatch.drivers.ptx import read_ptx_scans, write_ptx
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import Scanner

log = logging.getLogger(__name__)

SCANS_DIR = "scans"
# Raw scans are named by their UTC time, so the name alone tells when a scan
# was taken (recovery reads it back).
SCAN_TIME_FORMAT = "%Y%m%dT%H%M%S.%fZ"


@dataclass(frozen=True, eq=False)
class Analysis:
    """The result of reconstructing and measuring one scan.

    The shape and the panel are in the local frame the scan was measured in
    (`frame.offset_m` less than the file's); the breaks' centrelines are in the file's.
    `scan` is the scan as measured (the region's beams); `whole` the scan before the
    region cropped it (None: `scan` itself), which registration takes."""

    scan: Scan
    shape: AlphaShape
    measurement: ScanMeasurement
    seconds: dict[str, float]
    frame: LocalFrame = field(default_factory=lambda: LocalFrame(offset_m=np.zeros(3)))
    region: Region | None = None
    whole: Scan | None = None

    def _region_json(self) -> dict[str, Any]:
        if self.region is not None:
            return self.region.to_json()
        # Without a region the panel is what detect_panel finds in the whole scan.
        return {"given": None, "surface": self.measurement.panel.surface_taken}

    def mesh_in_file_frame(self) -> trimesh.Trimesh:
        """The reconstructed surface with its vertices in the file's frame."""
        mesh = self.shape.mesh.copy()
        mesh.apply_translation(self.frame.offset_m)
        return mesh

    def to_json(self, source: str | None = None) -> dict[str, Any]:
        """The result JSON of `analyze` (docs/result.schema.json)."""
        mesh = self.shape.mesh
        rows, cols = self.scan.shape
        return {
            "scan": {
                "source": source,
                "time": self.scan.time.isoformat(),
                "rows": rows,
                "columns": cols,
                "points": len(self.scan.points),
                "settings": self.scan.settings.to_json(),
            },
            "alpha": self.shape.alpha,
            "interval": list(self.shape.interval),
            "mesh": {
                "vertices": int(np.unique(mesh.faces).size),
                "faces": len(mesh.faces),
                "watertight": bool(mesh.is_watertight),
                "nonmanifold_edges": int(self.shape.n_nonmanifold_edges),
                "backend": self.shape.backend,
                "kind": self.shape.kind,
                "orientation": self.shape.orientation,
            },
            "reference": self.measurement.to_json(),
            "frame": self.frame.to_json(),
            "region": self._region_json(),
            "timings_s": {k: round(v, 4) for k, v in self.seconds.items()},
            "breaks": [b.to_json(f"B{i + 1}") for i, b in enumerate(self.measurement.breaks)],
        }


@with_small_pages
def analyze(
    scan: Scan,
    alpha: float | str = "auto",
    backend: str = "auto",
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    view: ScanView | None = None,
) -> Analysis:
    """Find the panel in `scan`, reconstruct it with alpha shapes, measure its breaks.

    `view` says where the scanner stood where the file does not, and names the scan in
    errors. The scan is measured in a local frame (crackwatch.daemon.frame); the breaks'
    centrelines come back in the file's frame.

    `backend` is the Delaunay backend ("auto": CGAL when installed, else Qhull). The
    measurement wants every beam, a break's floor returns included, on the mesh, and a
    scan is a surface seen from the scanner: the reconstruction is the alpha complex's
    surface facing the scanner (`mode="surface"`; the result's mesh.kind says so). Tiles
    offer the solid only: when `workers` or `dask_address` is given or the panel has more
    than TILED_ABOVE_POINTS points, it is the solid, tiled (mesh.kind "solid").
    """
    t0 = time.perf_counter()
    view = view or ScanView()
    detected = detect_scan(scan, view)
    seen, local, frame, panel = detected.seen, detected.local, detected.frame, detected.panel
    t1 = time.perf_counter()
    points = local.points[panel.on_panel]
    tiled = workers is not None or dask_address is not None or len(points) > TILED_ABOVE_POINTS
    viewpoint = tuple(float(x) for x in local.scanner_position)
    shape = alpha_shape(
        points,
        alpha,
        mode="solid" if tiled else "surface",
        workers=workers,
        dask_address=dask_address,
        backend=backend,
        options=AlphaOptions(viewpoint_m=viewpoint),  # type: ignore[arg-type]
    )
    t2 = time.perf_counter()
    measured = measure_breaks(panel, shape.mesh)
    measurement = ScanMeasurement(panel, frame.breaks_in_file_frame(measured.breaks))
    t3 = time.perf_counter()
    return Analysis(
        scan=seen,
        shape=shape,
        measurement=measurement,
        seconds={"detect": t1 - t0, "reconstruct": t2 - t1, "measure": t3 - t2},
        frame=frame,
        region=view.region,
        whole=None if detected.whole is seen else detected.whole,
    )


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def keep_scan(scan: Scan, state_dir: Path, target: str) -> tuple[Path, str]:
    """Write the raw scan under the state directory; return its path and sha256.

    The name is the scan's UTC time, so a cycle that is re-run after a crash
    writes the same file rather than a second one.
    """
    folder = state_dir / SCANS_DIR / target
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot create the scan folder {folder}: {exc.strerror}") from None
    path = folder / f"{scan.time.strftime(SCAN_TIME_FORMAT)}.ptx"
    # A kept scan is never replaced: a file already there is this same scan
    # given again after a crash, or a different one taken at the same instant,
    # which is refused rather than written over the first.
    written = path if not path.exists() else path.with_name(f".{path.name}.again.tmp")
    try:
        write_ptx(written, scan)
    except (OSError, InputError) as exc:
        # The atomic write left nothing behind; what is missing is room or rights.
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise StoreError(f"cannot keep the scan in {folder}: {detail}") from None
    digest = sha256_of(written)
    if written != path:
        written.unlink()
        if digest != sha256_of(path):
            raise StoreError(
                f"{path}: already holds a different scan of target {target!r} taken at "
                f"{scan.time.isoformat()}; the new scan was not kept"
            )
    return path, digest


@dataclass(frozen=True)
class Processing:
    """How a target's kept scans are processed.

    Attributes:
        alpha: the alpha-shape radius in metres, or "auto".
        alerts: the alert thresholds checked after each scan (None: no alerts).
        view: the target's region and scanner position (None: the whole scan, the
            scanner at the origin).
        sharers: the targets measured on the same scans (one scanner, one scan a
            cycle), each with its own processing; each keeps the scan (a hard link of
            the first target's file where the file system allows).
    """

    alpha: float | str = "auto"
    alerts: AlertThresholds | None = None
    view: ScanView | None = None
    sharers: tuple[Sharer, ...] = ()


@dataclass(frozen=True)
class Sharer:
    """A target that takes its scans from another target's cycle."""

    target: str
    processing: Processing


def process_scan(
    store: Store,
    scan_id: int,
    scan: Scan,
    processing: Processing = Processing(),
    cycle_id: int | None = None,
    state_dir: Path | None = None,
) -> list[str]:
    """Reconstruct, measure, register and record a kept scan, then check the alert
    thresholds.

    With `state_dir` (where the reference scans are kept) the scan is registered to its
    target's reference scan (registered.py) and its breaks are recorded in the registered
    frame; a scan that does not register is kept, marked failed with why, and its breaks
    are not compared. A processing failure is recorded on the scan (and its cycle), not
    raised.
    """
    alerts = processing.alerts
    try:
        result = analyze(scan, processing.alpha, view=processing.view)
        placement = _place(store, state_dir, scan_id, result, processing.view)
    except CrackwatchError as exc:
        log.warning("scan %d failed: %s", scan_id, exc)
        mark_scan(store, scan_id, "failed", error=str(exc))
        if cycle_id is not None:
            fail_cycle(store, cycle_id, f"processing failed: {exc}", attempts=1)
        return []
    if placement is not None and placement.problem is not None:
        _unregistered(store, scan_id, placement, cycle_id)
        return []
    if cycle_id is not None:
        advance_cycle(store, cycle_id, "measured")
    record_reconstruction(
        store,
        scan_id,
        ScanReconstruction(
            result.shape.alpha,
            n_points=len(scan.points),
            n_vertices=int(np.unique(result.shape.mesh.faces).size),
            n_faces=len(result.shape.mesh.faces),
            seconds=result.seconds,
        ),
    )
    try:
        labels = retry_conflicts(
            lambda: _record_results(store, scan_id, result, cycle_id, placement)
        )
    except StoreError:
        raise
    except CrackwatchError as exc:
        # Measurements the store refuses must not make the scan a poison pill that
        # fails again at every start: the scan is kept and marked failed, with why.
        log.error("scan %d: measurements not recorded: %s", scan_id, exc)
        mark_scan(store, scan_id, "failed", error=f"measurements not recorded: {exc}")
        if cycle_id is not None:
            fail_cycle(store, cycle_id, f"measurements not recorded: {exc}", attempts=1)
        return []
    if alerts is not None:
        raised = retry_conflicts(lambda: check_alerts(store, scan_id, alerts))
        for alert in raised:
            log.warning(
                "alert %s %s (%s): %s", alert.target, alert.break_label, alert.level, alert.message
            )
        notify(raised, alerts)
    return labels


def _place(
    store: Store, state_dir: Path | None, scan_id: int, result: Analysis, view: ScanView | None
) -> Placement | None:
    """The scan registered to its target's reference (None: not registered)."""
    if state_dir is None:
        return None
    t0 = time.perf_counter()
    panel = result.measurement.panel
    # Without small_gicp nothing registers: the whole scan is not searched for the breaks.
    points = (
        registration_points(result.whole or result.scan, result.scan, panel)
        if registration.available()
        else np.zeros((0, 3))
    )
    placement = place_scan(store, state_dir, scan_id, points, scales_of(panel), view or ScanView())
    result.seconds["register"] = time.perf_counter() - t0
    return placement


def _unregistered(store: Store, scan_id: int, placement: Placement, cycle_id: int | None) -> None:
    """A scan that did not register: kept, its registration stored, marked failed."""
    error = f"not registered to its reference scan: {placement.problem}"
    log.warning("scan %d %s", scan_id, error)
    with use_session(store, write=True) as session:
        record_placement(session, scan_id, placement)
        mark_scan(session, scan_id, "failed", error=error)
    if cycle_id is not None:
        fail_cycle(store, cycle_id, error, attempts=1)


def _record_results(
    store: Store,
    scan_id: int,
    result: Analysis,
    cycle_id: int | None,
    placement: Placement | None,
) -> list[str]:
    """The scan's registration, measurements (in the registered frame), its breaks'
    summaries, what a dashboard shows of it and its cycle's end, in one transaction: a
    crash or a refusal between them leaves none of them, the scan kept."""
    panel = result.measurement.panel
    depth_map = DepthMap.of(result.scan.valid, panel.depth_m, panel.on_panel)
    breaks = result.measurement.breaks
    shown = result.to_json()
    with use_session(store, write=True) as session:
        if placement is not None:
            record_placement(session, scan_id, placement)
            breaks = placement.breaks(breaks)
            shown["registration"] = placement.to_json()
        labels = record_measurements(session, scan_id, breaks)
        refresh_scan(session, scan_id, METHOD_VERSION)
        record_scan_result(session, scan_id, shown, labels, depth_map)
        if cycle_id is not None:
            advance_cycle(session, cycle_id, "recorded")
    return labels


def run_cycle(
    store: Store,
    state_dir: Path,
    target: str,
    scanner: Scanner,
    processing: Processing = Processing(),
    cycle_id: int | None = None,
) -> tuple[int, list[str]]:
    """One monitoring cycle for `target`; returns the scan id and the break labels.

    With `cycle_id`, the cycle's state in the store follows each stage. The
    scanner is told once the scan is kept (`Scanner.acknowledge`); a scan it
    gives again after a crash, which recovery has already finished, is not
    processed twice. The targets that share `target`'s scans (`processing.sharers`)
    each keep the scan, in a cycle of their own, before the scanner is told, and
    are measured after `target`.
    """
    scan = scanner.scan()
    first = _keep(store, state_dir, _Keeping(target, scan, cycle_id))
    runs = [(first, processing)]
    for sharer in processing.sharers:
        keeping = _Keeping(sharer.target, scan, start_cycle(store, sharer.target), first.file)
        runs.append((_keep(store, state_dir, keeping), sharer.processing))
    scanner.acknowledge(scan)
    results = [_process_kept(store, state_dir, scan, kept, proc) for kept, proc in runs]
    return results[0]


def share_kept_scan(kept: Path, digest: str, state_dir: Path, target: str) -> Path:
    """Keep the scan file `kept` (of another target, sha256 `digest`) for `target` too.

    A hard link where the file system has them (no second copy on disk), else a copy;
    either appears under its final name in one rename, as `keep_scan`'s files do.
    """
    folder = state_dir / SCANS_DIR / target
    path = folder / kept.name
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if path.exists():
            if sha256_of(path) != digest:
                raise StoreError(
                    f"{path}: already holds a different scan of target {target!r}; "
                    "the shared scan was not kept"
                )
            return path
        tmp = folder / f".{kept.name}.share.tmp"
        tmp.unlink(missing_ok=True)
        try:
            os.link(kept, tmp)
        except OSError:
            shutil.copyfile(kept, tmp)
        os.replace(tmp, path)
        folder_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(folder_fd)
        finally:
            os.close(folder_fd)
    except OSError as exc:
        raise StoreError(f"cannot keep the scan in {folder}: {exc.strerror}") from None
    return path


@dataclass(frozen=True)
class _Keeping:
    """A scan to keep for a target: the cycle it is kept in, and the file of the target it
    shares the scan with (None: written anew)."""

    target: str
    scan: Scan
    cycle_id: int | None
    shared_file: tuple[Path, str] | None = None


@dataclass(frozen=True)
class _Kept:
    """A scan kept and recorded for a target: its record's id and status (and error)."""

    target: str
    scan_id: int
    status: str
    error: str | None
    cycle_id: int | None
    file: tuple[Path, str]


def _keep(store: Store, state_dir: Path, keeping: _Keeping) -> _Kept:
    """Keep the scan for its target (sharing the file where given) and record it."""
    target, scan = keeping.target, keeping.scan
    if keeping.shared_file is None:
        path, digest = keep_scan(scan, state_dir, target)
    else:
        digest = keeping.shared_file[1]
        path = share_kept_scan(*keeping.shared_file, state_dir, target)
    # One transaction: a kill lands either before it (an orphan file, which
    # recovery adopts into this cycle) or after it (a kept scan of a kept cycle).
    with use_session(store, write=True) as session:
        scan_id = record_scan(
            session,
            KeptScan(
                target,
                scan.time,
                str(path.relative_to(state_dir)),
                digest,
                len(scan.points),
                scan.settings.step_rad,
                scanner=scan.settings.scanner,
                settings=scan.settings.to_json(),
            ),
        )
        if keeping.cycle_id is not None:
            advance_cycle(session, keeping.cycle_id, "kept", scan_id=scan_id)
        status, error = scan_status(session, scan_id)
    return _Kept(target, scan_id, status, error, keeping.cycle_id, (path, digest))


def _process_kept(
    store: Store, state_dir: Path, scan: Scan, kept: _Kept, processing: Processing
) -> tuple[int, list[str]]:
    target, scan_id, cycle_id = kept.target, kept.scan_id, kept.cycle_id
    if kept.status != "kept":
        # A scan given again after a crash, which recovery has already finished.
        log.info("target %s scan %d: already %s on an earlier start", target, scan_id, kept.status)
        if cycle_id is not None:
            if kept.status == "processed":
                advance_cycle(store, cycle_id, "recorded")
            else:
                fail_cycle(store, cycle_id, f"processing failed: {kept.error}", attempts=1)
        return scan_id, scan_labels(store, scan_id)
    labels = process_scan(store, scan_id, scan, processing, cycle_id, state_dir)
    log.info("target %s scan %d: breaks %s", target, scan_id, ", ".join(labels) or "none")
    return scan_id, labels


def process_pending(
    store: Store,
    state_dir: Path,
    processing: Processing | Mapping[str, Processing] = Processing(),
    targets: Collection[str] | None = None,
) -> int:
    """Finish every scan that was kept but not processed (after a crash); count them.

    `processing` is one for all, or each target's by name (the defaults for a target
    not in it). With `targets`, only theirs: on a shared database the other targets'
    scans are other daemons' (their files on other hosts).
    """
    pending = [p for p in scans_to_process(store) if targets is None or p[1] in targets]
    for scan_id, target, rel_path in pending:
        path = state_dir / rel_path
        try:
            scans = read_ptx_scans(path)
        except CrackwatchError as exc:
            mark_scan(store, scan_id, "failed", error=str(exc))
            continue
        log.info("recovering kept scan %d of %s", scan_id, target)
        own = (
            processing.get(target, Processing()) if isinstance(processing, Mapping) else processing
        )
        process_scan(store, scan_id, scans[0], own, state_dir=state_dir)
    return len(pending)
