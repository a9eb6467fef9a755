"""A target's reference scans and its scans' registrations in the store: revision 0012 over
0011's data, the registered frame through a rebase, and the "moved" health alert."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sqlalchemy import insert, inspect, select

from crackwatch.daemon.cli import main
from crackwatch.daemon.store import KeptScan, Store, mark_scan, open_store, record_scan, upgrade
from crackwatch.daemon.store.health import HealthSettings, parse_health, update_health
from crackwatch.daemon.store.migrate import current_revision, downgrade, head_revision
from crackwatch.daemon.store.models import Alert, Target
from crackwatch.daemon.store.registrations import (
    RegistrationRow,
    add_reference,
    current_reference,
    latest_registration,
    rebase,
    record_registration,
    registered_frame,
    target_of_scan,
)
from crackwatch.drivers.errors import InputError

T0 = dt.datetime(2027, 3, 1, tzinfo=dt.UTC)


def transform(rotvec_mrad: tuple[float, float, float], shift_mm: tuple[float, float, float]):
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_mrad) * 1e-3).as_matrix()
    t[:3, 3] = np.asarray(shift_mm) * 1e-3
    return t


def kept(store: Store, day: int, target: str = "wall") -> int:
    when = T0 + dt.timedelta(days=day)
    return record_scan(
        store, KeptScan(target, when, f"scans/{day}.ptx", "0" * 64, 1000, 0.002, scanner="s1")
    )


def processed(store: Store, day: int, reference_id: int, row: RegistrationRow) -> int:
    scan_id = kept(store, day)
    with store.session(write=True) as session:
        record_registration(session, scan_id, reference_id, row)
    mark_scan(store, scan_id, "processed")
    return scan_id


def test_revision_0012_over_0011_with_data_and_back(tmp_path: Path) -> None:
    store = open_store(tmp_path / "state")
    assert upgrade(store, "0011") == "0011"
    scan_id = kept(store, 0)
    with store.session(write=True) as session:
        target_id = session.scalar(select(Target.id))
        session.execute(
            insert(Alert).values(target_id=target_id, kind="fit_failed", level="alarm",
                                 value=1, uncertainty=0, threshold=1, message="x")
        )  # fmt: skip
    # One head, and the upgrade keeps the older rows.
    assert upgrade(store) == head_revision() == current_revision(store)
    tables = set(inspect(store.engine).get_table_names())
    assert {"target_references", "scan_registrations"} <= tables
    with store.session(write=True) as session:
        assert [a.kind for a in session.scalars(select(Alert))] == ["fit_failed"]
        reference_id = add_reference(session, target_id, scan_id, np.eye(4))
        record_registration(session, scan_id, reference_id, RegistrationRow(np.eye(4)))
        session.execute(
            insert(Alert).values(target_id=target_id, kind="moved", level="alarm",
                                 value=12, uncertainty=0, threshold=2, message="moved")
        )  # fmt: skip
    assert downgrade(store, "0011") == "0011"
    tables = set(inspect(store.engine).get_table_names())
    assert not {"target_references", "scan_registrations"} & tables
    with store.session() as session:
        assert [a.kind for a in session.scalars(select(Alert))] == ["fit_failed"]
    store.close()


def test_the_registered_frame_through_a_rebase(store: Store) -> None:
    first = kept(store, 0)
    target_id = target_of_scan(store, first)
    with store.session(write=True) as session:
        reference_id = add_reference(session, target_id, first, np.eye(4))
        record_registration(session, first, reference_id, RegistrationRow(np.eye(4)))
    moved = transform((0.0, 5.0, 0.0), (10.0, 0.0, 0.0))
    second = processed(store, 1, reference_id, RegistrationRow(moved, 0.3e-3, 0.97, 1e-7))
    failed = processed(store, 2, reference_id, RegistrationRow(moved, 9e-3, 0.2, 1e-7, "far"))
    np.testing.assert_allclose(registered_frame(store, second), moved)
    assert registered_frame(store, failed) is None, "a scan that did not register has none"
    with store.session() as session:
        latest = latest_registration(session, "wall")
    assert latest is not None and latest.scan_id == second
    assert latest.translation_m == pytest.approx(10e-3)
    assert latest.rotation_rad == pytest.approx(5e-3)

    assert rebase(store, "wall") == second
    reference = current_reference(store, target_id)
    assert reference is not None and reference.scan_id == second
    np.testing.assert_allclose(reference.frame, moved)
    # A scan after the rebase registers to the new reference: its frame composes both.
    small = transform((0.1, 0.0, 0.0), (0.0, 0.2, 0.0))
    third = processed(store, 3, reference.reference_id, RegistrationRow(small, 3e-4, 0.98, 0.0))
    np.testing.assert_allclose(registered_frame(store, third), moved @ small)
    with store.session() as session:
        after = latest_registration(session, "wall")
    assert after is not None and after.translation_m == pytest.approx(0.2e-3)


def test_rebase_refuses_what_cannot_carry_identities(store: Store) -> None:
    with pytest.raises(InputError, match="no target named 'nowhere'"):
        rebase(store, "nowhere")
    first = kept(store, 0)
    with pytest.raises(InputError, match="no scan registered"):
        rebase(store, "wall")
    with pytest.raises(InputError, match=f"scan {first + 5} registered"):
        rebase(store, "wall", first + 5)


def test_moved_alert_raised_beyond_the_tolerance_and_cleared_by_a_rebase(store: Store) -> None:
    first = kept(store, 0)
    with store.session(write=True) as session:
        reference_id = add_reference(session, target_of_scan(session, first), first, np.eye(4))
        record_registration(session, first, reference_id, RegistrationRow(np.eye(4)))
    settings = HealthSettings()
    processed(store, 1, reference_id, RegistrationRow(transform((0.0, 0.0, 0.9), (1.5, 0, 0))))
    assert update_health(store, "wall", settings, T0 + dt.timedelta(days=1)) == ([], [])
    bumped = transform((0.0, 4.0, 0.0), (12.0, 0.0, 0.0))
    processed(store, 2, reference_id, RegistrationRow(bumped))
    (alert,), _ = update_health(store, "wall", settings, T0 + dt.timedelta(days=2))
    assert alert.kind == "moved" and alert.break_label is None
    assert "scanner moved 12.0 mm / 4.0 mrad since its reference scan" in alert.message
    processed(store, 3, reference_id, RegistrationRow(bumped))
    assert update_health(store, "wall", settings, T0 + dt.timedelta(days=3)) == ([], [])
    rebase(store, "wall")
    _, (cleared,) = update_health(store, "wall", settings, T0 + dt.timedelta(days=3))
    assert cleared.kind == "moved"


def test_move_tolerances_in_the_health_table() -> None:
    parsed = parse_health({"move_tolerance_mm": 5, "move_tolerance_mrad": 0.5}, "c.toml")
    assert (parsed.move_tolerance_mm, parsed.move_tolerance_mrad) == (5.0, 0.5)
    with pytest.raises(InputError, match=r"c\.toml: health\.move_tolerance_mm: must be within"):
        parse_health({"move_tolerance_mm": -1}, "c.toml")


def test_cli_target_rebase(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    state = tmp_path / "state"
    store = open_store(state)
    upgrade(store)
    first = kept(store, 0)
    with store.session(write=True) as session:
        reference_id = add_reference(session, target_of_scan(session, first), first, np.eye(4))
    second = processed(store, 1, reference_id, RegistrationRow(np.eye(4)))
    store.close()
    assert main(["target", "rebase", "wall", "--state-dir", str(state)]) == 0
    assert f"scan {second} is the new reference scan" in capsys.readouterr().out
    assert main(["target", "rebase", "roof", "--state-dir", str(state)]) == 2
    assert "no target named 'roof'" in capsys.readouterr().err
