"""Crash safety: the daemon killed with SIGKILL at random moments loses nothing.

The daemon runs as a real process on the simulator with a fast schedule; it is
killed at random moments across many cycles (bounded in count and time) and
restarted each time. Afterwards every scan file is complete and recorded, every
recorded scan is processed, no cycle was recorded twice and the database passes
PRAGMA integrity_check.
"""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from crackwatch.daemon.pipeline import sha256_of
from crackwatch.drivers.ptx import read_ptx_scans

CONFIG = """
[[target]]
name = "panel"
backend = "sim"
interval_s = 0.4
[target.scanner]
step_mrad = 5.0
"""
KILLS = 8


def _start(config: Path, state: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "crackwatch.daemon.cli", "run", "--config", str(config),
         "--state-dir", str(state)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )  # fmt: skip


def test_sigkill_at_random_moments_loses_no_scan(tmp_path: Path):
    config = tmp_path / "c.toml"
    config.write_text(CONFIG)
    state = tmp_path / "state"
    rng = random.Random(7)
    folder = state / "scans" / "panel"
    for _ in range(KILLS):
        before = len(list(folder.glob("*.ptx")))
        proc = _start(config, state)
        # Kill only once the daemon is cycling (start-up takes a second or
        # two), at a random moment within the next few cycles.
        deadline = time.monotonic() + 30
        while len(list(folder.glob("*.ptx"))) <= before and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 1.2))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    # A last, clean run: recovery, a few cycles, then SIGTERM.
    proc = _start(config, state)
    time.sleep(3.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()[-2000:]

    db = sqlite3.connect(state / "crackwatch.sqlite")
    assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    rows = db.execute("SELECT path, sha256, status, time FROM scans").fetchall()
    files = sorted(folder.glob("*.ptx"))
    assert len(files) >= KILLS, "the daemon took scans between kills"
    assert {str(f.relative_to(state)) for f in files} == {r[0] for r in rows}
    assert not list(folder.glob(".*.tmp")), "no unfinished write left"
    for path, digest, status, _ in rows:
        assert sha256_of(state / path) == digest, f"{path} changed or truncated"
        assert read_ptx_scans(state / path)[0].points.size > 0
        assert status == "processed", f"{path}: {status}"
    times = [r[3] for r in rows]
    assert len(times) == len(set(times)), "no cycle recorded twice"
    n_measured = db.execute("SELECT COUNT(DISTINCT scan_id) FROM measurements").fetchone()[0]
    assert n_measured == len(rows)
    cycles = db.execute(
        "SELECT c.state, c.error, s.status FROM cycles c LEFT JOIN scans s ON s.id = c.scan_id"
    ).fetchall()
    assert cycles and {state for state, _, _ in cycles} <= {"recorded", "failed"}
    for state, error, scan_status in cycles:
        if state == "recorded":
            assert scan_status == "processed"
        else:
            assert error, "a failed cycle says why"
    recorded = sum(state == "recorded" for state, _, _ in cycles)
    assert recorded <= len(rows), "no cycle recorded twice"
    os.sync()
