"""A monitoring series whose scanner turns 5 mrad and shifts 10 mm after its fourth scan,
through the daemon's cycle: one identity per break, one "moved" alert, no width alert
the move caused, the rates of the same series taken by a scanner that stood still; and
scans that cannot register (the sky, a patch of flat face) failed with why while the
daemon goes on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bench_series import BREAKS, THRESHOLDS, DailyClock, scene

from crackwatch.daemon import registration
from crackwatch.daemon.cli import main
from crackwatch.daemon.pipeline import Processing, run_cycle
from crackwatch.daemon.store import break_series, open_alerts, open_store, upgrade
from crackwatch.daemon.store.health import HealthSettings, update_health
from crackwatch.daemon.store.models import ScanRecord
from crackwatch.daemon.store.registrations import registered_frame
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.moves import ScannerMove, with_room

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not registration.available(), reason="needs small_gicp"),
]

SCANS = 6
MOVE = ScannerMove(jump_after=4, jump_mrad=5.0, jump_mm=10.0)
TARGET = "panel"


def monitor(state: Path, move: ScannerMove, windows: dict[int, object] | None = None):
    """The series' cycles (each followed by the health check); the store."""
    store = open_store(state)
    upgrade(store)
    clock = DailyClock()
    with SimScanner(scene=with_room(scene()), step_mrad=2.0, clock=clock, seed=0) as scanner:
        scanner.configure(move=move)
        for i in range(SCANS + len(windows or {})):
            scanner.configure(window_rad=(windows or {}).get(i))
            run_cycle(store, state, TARGET, scanner, Processing(alerts=THRESHOLDS))
            update_health(store, TARGET, HealthSettings(), now=clock.now)
    return store


def rates(store) -> dict[str, tuple[float, float]]:
    found = {}
    for series in break_series(store, target=TARGET):
        trend = series.trend()
        found[series.break_label] = (trend.rate_mm_per_day, trend.rate_uncertainty_mm_per_day())
    return found


def test_a_moved_scanner_keeps_identities_rates_and_raises_one_moved_alert(
    tmp_path: Path,
) -> None:
    moved = monitor(tmp_path / "moved", MOVE)
    still = monitor(tmp_path / "still", ScannerMove())
    labels = {f"B{k + 1}" for k in range(len(BREAKS))}
    for store in (moved, still):
        found = break_series(store, target=TARGET)
        assert {s.break_label for s in found} == labels, "one identity per break"
        assert all(len(s) == SCANS for s in found), "every scan continues every break"
    alerts = open_alerts(moved)
    assert [a.kind for a in alerts if a.break_label is None] == ["moved"]
    (alert,) = [a for a in alerts if a.kind == "moved"]
    assert alert.message.startswith(f"{TARGET}: scanner moved 10.0 mm / 5.0 mrad")
    # No width alert the move caused: the same as the still scanner's.
    widths_moved = sorted((a.break_label, a.kind) for a in alerts if a.break_label)
    widths_still = sorted((a.break_label, a.kind) for a in open_alerts(still) if a.break_label)
    assert widths_moved == widths_still
    # The rates agree within their combined uncertainty.
    moved_rates, still_rates = rates(moved), rates(still)
    for label, (rate, sigma) in moved_rates.items():
        still_rate, still_sigma = still_rates[label]
        assert abs(rate - still_rate) <= 2 * np.hypot(sigma, still_sigma), label
    # The moved scans' breaks are stored in the reference's frame.
    with moved.session() as session:
        ids = session.scalars(select_scan_ids()).all()
    frames = [registered_frame(moved, i) for i in ids]
    assert all(np.allclose(f, np.eye(4), atol=1e-3) for f in frames[:4])
    assert all(np.linalg.norm(f[:3, 3]) == pytest.approx(10e-3, abs=1e-3) for f in frames[4:])


def select_scan_ids():
    from sqlalchemy import select

    return select(ScanRecord.id).order_by(ScanRecord.time)


def test_scans_that_cannot_register_fail_with_why_and_the_daemon_goes_on(
    tmp_path: Path,
) -> None:
    # Up and behind the scanner: no floor, wall or panel that way.
    sky = (1.9, 2.1, 1.2, 1.3)
    patch = (-0.02, 0.02, -0.02, 0.02)
    store = monitor(tmp_path / "state", ScannerMove(), windows={2: sky, 3: patch})
    with store.session() as session:
        rows = session.execute(
            select_scan_ids().add_columns(ScanRecord.status, ScanRecord.error)
        ).all()
    statuses = [r.status for r in rows]
    assert statuses == ["processed", "processed", "failed", "failed", *["processed"] * 4]
    assert "no valid points" in rows[2].error
    assert "not registered to its reference scan" in rows[3].error
    assert "does not fix the scanner's pose" in rows[3].error
    found = break_series(store, target=TARGET)
    assert {s.break_label for s in found} == {f"B{k + 1}" for k in range(len(BREAKS))}
    assert all(len(s) == SCANS for s in found), "the failed scans are not compared"


def test_a_rebase_after_a_reinstallation_carries_identities_and_clears_the_alert(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = tmp_path / "state"
    store = open_store(state)
    upgrade(store)
    clock = DailyClock()
    settings = HealthSettings()
    kinds = []
    move = ScannerMove(jump_after=2, jump_mrad=4.0, jump_mm=12.0)
    with SimScanner(scene=with_room(scene()), step_mrad=2.0, clock=clock, seed=0) as scanner:
        scanner.configure(move=move)
        for i in range(5):
            if i == 3:
                assert main(["target", "rebase", TARGET, "--state-dir", str(state)]) == 0
                assert "is the new reference scan" in capsys.readouterr().out
            run_cycle(store, state, TARGET, scanner, Processing(alerts=THRESHOLDS))
            raised, cleared = update_health(store, TARGET, settings, now=clock.now)
            kinds.append(([a.kind for a in raised], [a.kind for a in cleared]))
    # Raised at the jump, cleared by the first scan after the rebase (4 mrad, 12 mm
    # from the old reference, nothing from the new one).
    assert kinds[2] == (["moved"], []) and kinds[3] == ([], ["moved"])
    found = break_series(store, target=TARGET)
    assert {s.break_label for s in found} == {f"B{k + 1}" for k in range(len(BREAKS))}
    assert all(len(s) == 5 for s in found), "the same identities before and after the rebase"
    with store.session() as session:
        ids = session.scalars(select_scan_ids()).all()
    # The scans after the rebase are still placed in the first reference's frame.
    assert np.linalg.norm(registered_frame(store, ids[-1])[:3, 3]) == pytest.approx(12e-3, abs=1e-3)


def test_a_target_on_a_flat_region_registers_on_the_whole_scan(tmp_path: Path) -> None:
    """A region of the face alone cannot fix the scanner's pose; the room around it can:
    the target measured in its region is registered on the whole scan, and its move read."""
    from crackwatch.daemon.frame import ScanView
    from crackwatch.daemon.region import parse_region

    corners = scene().panel.corners_m()
    low, high = corners.min(axis=0), corners.max(axis=0)
    inset = np.array([0.02, -0.1, 0.02])  # inside the face's outline, the face's depth and more
    box = ",".join(f"{v:g}" for v in (*(low + inset), *(high - inset)))
    view = ScanView(region=parse_region(box))
    store = open_store(tmp_path)
    upgrade(store)
    jump = ScannerMove(jump_after=1, jump_mrad=5.0, jump_mm=10.0)
    with SimScanner(scene=with_room(scene()), step_mrad=2.0, clock=DailyClock(), seed=0) as sim:
        sim.configure(move=jump)
        for _ in range(2):
            run_cycle(store, tmp_path, TARGET, sim, Processing(view=view))
    with store.session() as session:
        ids = session.scalars(select_scan_ids()).all()
    frames = [registered_frame(store, i) for i in ids]
    assert frames[0] is not None and np.allclose(frames[0], np.eye(4))
    assert frames[1] is not None, "the moved scan registered"
    assert np.linalg.norm(frames[1][:3, 3]) == pytest.approx(10e-3, abs=1e-3)
