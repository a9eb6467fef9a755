"""Four daemons on one PostgreSQL, each killed with SIGKILL at random moments and restarted.

Each daemon is a real process on the simulator with its own state directory
(its scanner host) and its own target (`site/pN`), all four recording into
one database at once. Each is killed at random moments for a bounded number
of cycles (and time), restarted each time (as systemd would: a start refused because the
killed predecessor's claim is not yet dropped is tried again), then run once
cleanly. Afterwards, for every target: every scan file on its host is
recorded once and processed, every scan measured, break numbers are 1..n
with none repeated (labels B1..Bn), every measurement is attached to a break
of the groove it measured (the simulator's truth), and each groove keeps one
break across the kills, measured in every scan the groove was seen in (a
groove read as two pieces in a scan adds a break measured only beside it).
"""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import text

from crackwatch.daemon.pipeline import sha256_of
from crackwatch.daemon.store import open_store, upgrade
from crackwatch.daemon.store.packing import unpack_centrelines
from crackwatch.sim.scene import default_scene
from crackwatch.sim.truth import truth_at

DAEMONS = 4
KILLS = 4
# Kills stop (each daemon having been killed at least MIN_KILLS times) once this
# much time has passed, so a slow machine runs fewer cycles instead of longer.
KILL_BUDGET_S = 100.0
MIN_KILLS = 2
CONFIG = """
database_url = "{url}"
[[target]]
name = "{target}"
backend = "sim"
interval_s = 0.4
[target.scanner]
step_mrad = 7.0
seed = {seed}
"""


def _start(config: Path, state: Path, folder: Path) -> subprocess.Popen[bytes]:
    """Start a daemon; return once it has kept a new scan (it is cycling, handlers installed)."""
    deadline = time.monotonic() + 120
    while True:
        before = len(list(folder.glob("*.ptx")))
        proc = subprocess.Popen(
            [sys.executable, "-m", "crackwatch.daemon.cli", "run", "--config", str(config),
             "--state-dir", str(state)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        while len(list(folder.glob("*.ptx"))) <= before:
            if proc.poll() is not None:
                break
            assert time.monotonic() < deadline, "the daemon kept no scan within 120 s"
            time.sleep(0.02)
        else:
            return proc
        err = proc.communicate()[1].decode()
        # The killed daemon's claim may outlive it for a moment; anything else is a bug.
        assert "is owned by another daemon" in err, err[-2000:]
        assert time.monotonic() < deadline, err[-2000:]
        time.sleep(0.2)


def _kill_repeatedly(config: Path, state: Path, folder: Path, seed: int, t0: float) -> None:
    rng = random.Random(seed)
    for kill in range(KILLS):
        if kill >= MIN_KILLS and time.monotonic() - t0 > KILL_BUDGET_S:
            break
        proc = _start(config, state, folder)
        time.sleep(rng.uniform(0.0, 1.5))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    proc = _start(config, state, folder)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()[-2000:]


def _groove_of(centreline: np.ndarray, grooves: list[np.ndarray]) -> int:
    """The groove whose true centreline is nearest (mean distance) to a measured one."""
    distances = [
        np.sqrt(((centreline[:, None, :] - g[None, :, :]) ** 2).sum(-1)).min(1).mean()
        for g in grooves
    ]
    return int(np.argmin(distances))


def _assert_breaks_keep_their_grooves(
    target: str, rows: Sequence[Any], grooves: list[np.ndarray]
) -> None:
    """Each break's measurements (rows of scan_id, break_id, centerline) are of one groove,
    and each groove keeps one identity across the kills."""
    lines = unpack_centrelines([r.centerline for r in rows])
    groove_of_break: dict[int, set[int]] = {}
    for r, line in zip(rows, lines, strict=True):
        groove_of_break.setdefault(r.break_id, set()).add(_groove_of(line, grooves))
    assert all(len(g) == 1 for g in groove_of_break.values()), (
        f"{target}: a break's measurements are of different grooves: {groove_of_break}"
    )
    # Each groove keeps one identity across the kills: its main break (the one
    # with the most scans) is measured in every scan the groove was seen in. One
    # groove may read as two pieces in a scan at this step (a measurement matter):
    # another break of the groove is then measured only in scans the main one is
    # measured in too. A break that carries a groove on where the main one stopped
    # is an identity lost across a kill.
    scans_of_break: dict[int, set[int]] = {}
    for r in rows:
        scans_of_break.setdefault(r.break_id, set()).add(r.scan_id)
    by_groove: dict[int, list[int]] = {}
    for break_id, g in groove_of_break.items():
        by_groove.setdefault(next(iter(g)), []).append(break_id)
    for groove, ids in by_groove.items():
        main = max(ids, key=lambda b: (len(scans_of_break[b]), -b))
        for other in ids:
            assert scans_of_break[other] <= scans_of_break[main], (
                f"{target}: groove {groove}: break {other} is measured in scans "
                f"{sorted(scans_of_break[other] - scans_of_break[main])} without "
                f"its main break {main}"
            )


@pytest.mark.slow
def test_four_daemons_killed_at_random_share_one_database(pg_database, tmp_path: Path):
    url = pg_database()
    upgrade(open_store(url))
    targets = [f"site/p{i}" for i in range(DAEMONS)]
    runs = []
    for i, target in enumerate(targets):
        config = tmp_path / f"d{i}.toml"
        config.write_text(CONFIG.format(url=url, target=target, seed=i))
        state = tmp_path / f"host{i}"
        runs.append((config, state, state / "scans" / target, 100 + i, time.monotonic()))
    failures: list[BaseException] = []

    def run(args: tuple[Path, Path, Path, int, float]) -> None:
        try:
            _kill_repeatedly(*args)
        except BaseException as exc:  # reported by the test thread
            failures.append(exc)

    threads = [threading.Thread(target=run, args=(r,)) for r in runs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failures:
        raise failures[0]

    scene = default_scene()
    grooves = [g.centerline_m for g in truth_at(scene, scene.epoch).grooves]
    store = open_store(url)
    with store.engine.connect() as conn:
        for target, (_, state, folder, *_) in zip(targets, runs, strict=True):
            where = {"t": target}
            scans = conn.execute(
                text(
                    "SELECT s.id, s.path, s.sha256, s.status, s.time FROM scans s "
                    "JOIN targets t ON t.id = s.target_id WHERE t.name = :t"
                ),
                where,
            ).all()
            files = sorted(folder.glob("*.ptx"))
            assert len(files) > MIN_KILLS, f"{target}: the daemon took scans between kills"
            assert {str(f.relative_to(state)) for f in files} == {r.path for r in scans}
            assert not list(folder.glob(".*.tmp")), "no unfinished write left"
            for r in scans:
                assert r.status == "processed", f"{target} {r.path}: {r.status}"
                assert sha256_of(state / r.path) == r.sha256
            assert len({r.time for r in scans}) == len(scans), "no scan recorded twice"

            breaks = conn.execute(
                text(
                    "SELECT b.number, b.label FROM breaks b JOIN targets t ON t.id = b.target_id "
                    "WHERE t.name = :t ORDER BY b.number"
                ),
                where,
            ).all()
            numbers = [b.number for b in breaks]
            # No number given twice, none skipped, each label its number's.
            assert numbers == list(range(1, len(numbers) + 1)), f"{target}: {numbers}"
            assert [b.label for b in breaks] == [f"B{n}" for n in numbers], breaks

            rows = conn.execute(
                text(
                    "SELECT m.scan_id, m.break_id, m.centerline FROM measurements m "
                    "JOIN breaks b ON b.id = m.break_id JOIN targets t ON t.id = b.target_id "
                    "WHERE t.name = :t"
                ),
                where,
            ).all()
            assert {r.scan_id for r in rows} == {r.id for r in scans}, "every scan measured"
            pairs = [(r.scan_id, r.break_id) for r in rows]
            assert len(pairs) == len(set(pairs)), "no break measured twice in a scan"
            _assert_breaks_keep_their_grooves(target, rows, grooves)
        # Nothing recorded under a target no daemon ran.
        names = conn.execute(text("SELECT name FROM targets ORDER BY name")).scalars()
        assert list(names) == targets
    store.close()
