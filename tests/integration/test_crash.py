"""Crash safety: the daemon killed with SIGKILL at random moments loses nothing.

The daemon runs as a real process with a fast schedule, on the simulator and on a
watch folder; it is killed at random moments across many cycles (bounded in count
and time) and restarted each time. Afterwards every scan file is complete and
recorded, every recorded scan is processed and measured once, every cycle is
recorded with its scan or failed with a reason, no cycle was recorded twice and
the database passes PRAGMA integrity_check. On the watch folder, every exported
file was kept exactly once or is still waiting, never lost.
"""

from __future__ import annotations

import datetime as dt
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from crackwatch.daemon.pipeline import SCAN_TIME_FORMAT, sha256_of
from crackwatch.drivers.ptx import read_ptx_scans, write_ptx
from crackwatch.sim.backend import SimScanner

SIM_CONFIG = """
[[target]]
name = "panel"
backend = "sim"
interval_s = 0.4
[target.scanner]
step_mrad = 5.0
"""
FOLDER_CONFIG = """
[[target]]
name = "panel"
backend = "folder"
interval_s = 0.4
[target.scanner]
folder = "{folder}"
stable_s = 0
"""


def _start(config: Path, state: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "crackwatch.daemon.cli", "run", "--config", str(config),
         "--state-dir", str(state)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )  # fmt: skip


def _start_and_wait_for_a_scan(config: Path, state: Path) -> subprocess.Popen[bytes]:
    """Start the daemon and return once it is cycling: it has kept a new scan.

    Start-up (imports, recovery) takes seconds on a loaded machine; a signal
    sent before the daemon installs its handlers would only test Python's.
    """
    folder = state / "scans" / "panel"
    before = len(list(folder.glob("*.ptx")))
    proc = _start(config, state)
    deadline = time.monotonic() + 60
    while len(list(folder.glob("*.ptx"))) <= before:
        assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
        assert time.monotonic() < deadline, "the daemon kept no scan within 60 s"
        time.sleep(0.02)
    return proc


def _kill_repeatedly(config: Path, state: Path, kills: int, seed: int) -> sqlite3.Connection:
    """Start and SIGKILL the daemon `kills` times, then one clean run; the database."""
    rng = random.Random(seed)
    for _ in range(kills):
        proc = _start_and_wait_for_a_scan(config, state)
        time.sleep(rng.uniform(0.0, 1.2))  # a random moment within the next few cycles
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    # A last, clean run: recovery, a few cycles, then SIGTERM.
    proc = _start_and_wait_for_a_scan(config, state)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()[-2000:]
    db = sqlite3.connect(state / "crackwatch.sqlite")
    assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    return db


def _check_nothing_lost(db: sqlite3.Connection, state: Path, kills: int) -> None:
    folder = state / "scans" / "panel"
    rows = db.execute("SELECT path, sha256, status, time, id FROM scans").fetchall()
    files = sorted(folder.glob("*.ptx"))
    assert len(files) >= kills, "the daemon took scans between kills"
    assert {str(f.relative_to(state)) for f in files} == {r[0] for r in rows}
    assert not list(folder.glob(".*.tmp")), "no unfinished write left"
    for path, digest, status, *_ in rows:
        assert sha256_of(state / path) == digest, f"{path} changed or truncated"
        assert read_ptx_scans(state / path)[0].points.size > 0
        assert status == "processed", f"{path}: {status}"
    times = [r[3] for r in rows]
    assert len(times) == len(set(times)), "no scan recorded twice"
    measured = db.execute(
        "SELECT scan_id, COUNT(*) FROM measurements GROUP BY scan_id, break_id"
    ).fetchall()
    assert {scan_id for scan_id, _ in measured} == {r[4] for r in rows}, "every scan measured"
    assert all(n == 1 for _, n in measured), "no scan measured twice"
    cycles = db.execute(
        "SELECT c.state, c.error, c.scan_id, s.status FROM cycles c "
        "LEFT JOIN scans s ON s.id = c.scan_id"
    ).fetchall()
    assert cycles and {state for state, *_ in cycles} <= {"recorded", "failed"}
    for state_, error, _, scan_status in cycles:
        if state_ == "recorded":
            assert scan_status == "processed"
        else:
            assert error, "a failed cycle says why"
    # A scan written just before a kill is given to the cycle that wrote it.
    recorded = [scan_id for state_, _, scan_id, _ in cycles if state_ == "recorded"]
    assert len(recorded) == len(set(recorded)) == len(rows), "each scan: one recorded cycle"


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_no_scan(tmp_path: Path):
    config = tmp_path / "c.toml"
    config.write_text(SIM_CONFIG)
    state = tmp_path / "state"
    db = _kill_repeatedly(config, state, kills=8, seed=7)
    _check_nothing_lost(db, state, kills=8)
    os.sync()


@pytest.mark.slow
def test_sigkill_on_a_watch_folder_keeps_every_exported_file_once(tmp_path: Path, scene):
    watch = tmp_path / "watch"
    watch.mkdir()
    with SimScanner(scene=scene, step_mrad=6.0) as sim:
        exported = [sim.scan() for _ in range(3)]
    names = [f"export-{i:02d}.ptx" for i in range(60)]
    for i, name in enumerate(names):  # oldest first, a minute apart
        write_ptx(watch / name, exported[i % 3])
        then = time.time() - 3600 + 60 * i
        os.utime(watch / name, (then, then))
    config = tmp_path / "c.toml"
    config.write_text(FOLDER_CONFIG.format(folder=watch))
    state = tmp_path / "state"
    db = _kill_repeatedly(config, state, kills=5, seed=11)
    _check_nothing_lost(db, state, kills=5)
    taken = sorted(p.name for p in (watch / "processed").glob("*.ptx"))
    waiting = sorted(p.name for p in watch.glob("*.ptx"))
    assert sorted(taken + waiting) == names, "every exported file taken or waiting"
    assert taken == names[: len(taken)], "oldest first"
    kept = sorted((state / "scans" / "panel").glob("*.ptx"))
    assert len(kept) == len(taken), "each taken file kept exactly once"
    for name, path in zip(taken, kept, strict=True):
        source = watch / "processed" / name
        exported_at = dt.datetime.fromtimestamp(source.stat().st_mtime, dt.UTC)
        assert path.name == f"{exported_at.strftime(SCAN_TIME_FORMAT)}.ptx"
        np.testing.assert_array_equal(
            read_ptx_scans(path)[0].points, read_ptx_scans(source)[0].points
        )
    os.sync()
