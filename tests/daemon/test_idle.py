"""Idle cycles: a watch folder with nothing new is idle, not failed; status tells them apart."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

from crackwatch.daemon.cli import main
from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.idle import IDLE_FILE, idle_tallies, note_idle
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import Store
from crackwatch.daemon.store.cycles import cycle_counts
from crackwatch.drivers.errors import NoNewScan, ScannerTimeout
from crackwatch.drivers.folder import FolderScanner, FolderSettings
from crackwatch.drivers.ptx import write_ptx
from crackwatch.sim.backend import SimScanner


def _daemon(store: Store, state: Path, watch: Path, cycles: int) -> Daemon:
    target = TargetConfig(
        "wall", "folder", interval_s=0.2, scanner={"folder": str(watch), "stable_s": 0}
    )
    return Daemon(Config(targets=(target,)), state, store, max_cycles=cycles)


def test_an_empty_folder_is_idle_not_failed(
    tmp_path: Path, sqlite_store: Store, scene, capsys
) -> None:
    store = sqlite_store
    watch, state = tmp_path / "watch", tmp_path / "state"
    watch.mkdir()
    daemon = _daemon(store, state, watch, 3)
    daemon.run()
    assert daemon.failures == {"wall": 0} and daemon.cycles == {"wall": 3}
    assert cycle_counts(store) == {}, "no failed (or any) cycle rows for idle polls"
    assert idle_tallies(state)["wall"].cycles == 3

    with SimScanner(scene=scene, step_mrad=6.0) as sim:
        write_ptx(watch / "export.ptx", sim.scan())
    daemon = _daemon(store, state, watch, 1)
    daemon.run()
    assert cycle_counts(store) == {"wall": {"recorded": 1}}
    assert idle_tallies(state)["wall"].cycles == 3

    assert main(["status", "--state-dir", str(state)]) == 0
    out = capsys.readouterr().out
    assert "cycles: 1 recorded" in out and "failed" not in out.split("cycles:")[1].split("\n")[0]
    assert "idle cycles: 3 (nothing new from the scanner)" in out


def test_no_new_scan_is_a_timeout_for_older_callers(tmp_path: Path) -> None:
    scanner = FolderScanner(FolderSettings(tmp_path, stable_s=0))
    try:
        scanner.scan()
    except NoNewScan as exc:
        assert isinstance(exc, ScannerTimeout)
    else:
        raise AssertionError("an empty folder gave a scan")


def test_a_damaged_tally_starts_again(tmp_path: Path) -> None:
    (tmp_path / IDLE_FILE).write_text("{not json")
    assert idle_tallies(tmp_path) == {}
    at = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
    assert note_idle(tmp_path, "wall", at).cycles == 1
    assert note_idle(tmp_path, "wall", at + dt.timedelta(hours=1)).cycles == 2
    tally = idle_tallies(tmp_path)["wall"]
    assert (tally.cycles, tally.first, tally.last) == (2, at, at + dt.timedelta(hours=1))


def test_status_warns_when_scans_stop_even_without_the_daemon(
    tmp_path: Path, sqlite_store: Store, scene, capsys
) -> None:
    from crackwatch.daemon.pipeline import run_cycle

    store = sqlite_store
    state = tmp_path / "state"
    old = dt.datetime.now(dt.UTC) - dt.timedelta(hours=5)
    with SimScanner(scene=scene, step_mrad=6.0, clock=lambda: old) as sim:
        run_cycle(store, state, "wall", sim)
    config = tmp_path / "c.toml"
    config.write_text('[[target]]\nname = "wall"\nbackend = "sim"\ninterval_s = 3600\n')
    assert main(["status", "--state-dir", str(state), "--config", str(config)]) == 0
    out = capsys.readouterr().out
    assert "WARNING: no scan for 5.0 intervals" in out
    config.write_text('[[target]]\nname = "wall"\nbackend = "sim"\ninterval_s = 86400\n')
    assert main(["status", "--state-dir", str(state), "--config", str(config)]) == 0
    assert "WARNING" not in capsys.readouterr().out
