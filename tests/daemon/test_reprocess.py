"""`crackwatch reprocess`: kept scans measured again by a newer method, beside the old rows.

The state directory holds three kept scans of a target measured by the current
method; the tests pretend a newer method ("next") has come, by the version
label the reprocessing engine writes.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import shutil
from pathlib import Path

import pytest
from sqlalchemy import text
from summarycheck import assert_summaries_match

from crackwatch.daemon import reprocess as reprocess_module
from crackwatch.daemon.cli import main
from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.daemon.pipeline import run_cycle
from crackwatch.daemon.store import open_store, upgrade
from crackwatch.daemon.store.summaries import break_summaries
from crackwatch.drivers.errors import GeometryError
from crackwatch.sim.backend import SimScanner

NEXT = "next"


class Clock:
    def __init__(self, start: dt.datetime) -> None:
        self.now = start

    def __call__(self) -> dt.datetime:
        self.now += dt.timedelta(days=1)
        return self.now


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory, scene) -> Path:
    state = tmp_path_factory.mktemp("kept")
    store = open_store(state)
    upgrade(store)
    g = dataclasses.replace(scene.grooves[0], width_rate_m_per_s=0.1e-3 / 86400)
    grown = dataclasses.replace(scene, grooves=(g, *scene.grooves[1:]))
    with SimScanner(scene=grown, step_mrad=5.0, clock=Clock(scene.epoch)) as scanner:
        for _ in range(3):
            run_cycle(store, state, "panel", scanner)
    store.close()
    return state


@pytest.fixture
def state(template: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    copy = tmp_path / "state"
    shutil.copytree(template, copy)
    monkeypatch.setattr(reprocess_module, "METHOD_VERSION", NEXT)
    return copy


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def rows(state: Path) -> list[tuple]:
    store = open_store(state)
    with store.session() as s:
        found = s.execute(
            text(
                "SELECT m.id, m.scan_id, b.label, m.method, m.width_median_m, m.change_m "
                "FROM measurements m JOIN breaks b ON b.id = m.break_id ORDER BY m.id"
            )
        ).all()
    store.close()
    return [tuple(r) for r in found]


@pytest.mark.slow
def test_reprocess_adds_rows_under_the_new_method_and_history_follows(state, capsys) -> None:
    before = rows(state)
    assert {r[3] for r in before} == {METHOD_VERSION}
    code, out, err = run(capsys, "reprocess", "--state-dir", str(state))
    assert code == 0, err
    assert f"panel: 3 scans measured by method {NEXT}" in out
    after = rows(state)
    # The old rows are as they were; the new ones name the same breaks in each scan.
    assert after[: len(before)] == before
    new = after[len(before) :]
    assert {r[3] for r in new} == {NEXT}
    assert sorted((r[1], r[2]) for r in new) == sorted((r[1], r[2]) for r in before)
    # Each break's first new row is its reference under the new method.
    firsts = {}
    for r in new:
        firsts.setdefault(r[2], r)
    assert {r[5] for r in firsts.values()} == {0.0}

    code, out, _ = run(capsys, "history", "--state-dir", str(state), "--format", "json")
    assert code == 0
    assert {r["method"] for r in json.loads(out)} == {NEXT}
    # The breaks' summaries under the new method, refreshed in the reprocessing's transaction.
    store = open_store(state)
    assert assert_summaries_match(store) == 2 * len(firsts)
    assert {f.method for f in break_summaries(store)} == {NEXT}
    store.close()
    code, out, _ = run(capsys, "status", "--state-dir", str(state))
    assert f"method {NEXT}: 3 of 3 measured scans" in out
    # Nothing left to do the second time.
    code, out, _ = run(capsys, "reprocess", "--state-dir", str(state), "--target", "panel")
    assert code == 0 and "nothing to reprocess" in out
    assert rows(state) == after


def test_a_partial_reprocess_leaves_history_on_the_complete_method(state, capsys) -> None:
    store = open_store(state)
    with store.session() as s:
        times = [t for (t,) in s.execute(text("SELECT time FROM scans ORDER BY time"))]
    store.close()
    since = dt.datetime.fromisoformat(str(times[1])).replace(tzinfo=dt.UTC).isoformat()
    code, out, err = run(capsys, "reprocess", "--state-dir", str(state), "--since", since)
    assert code == 0, err
    assert f"panel: 2 scans measured by method {NEXT}" in out
    code, out, _ = run(capsys, "history", "--state-dir", str(state), "--format", "json")
    records = json.loads(out)
    assert {r["method"] for r in records} == {METHOD_VERSION} and len(records) >= 3
    code, out, _ = run(capsys, "status", "--state-dir", str(state))
    assert f"method {METHOD_VERSION}: 3 of 3 measured scans" in out


@pytest.mark.parametrize(
    ("argv", "problem"),
    [
        (["--target", "nowhere"], "--target 'nowhere': no such target in the store (known: panel)"),
        (["--since", "yesterday"], "--since: not an ISO 8601 time: 'yesterday'"),
    ],
)
def test_bad_arguments_are_one_line_and_change_nothing(state, capsys, argv, problem) -> None:
    before = rows(state)
    code, out, err = run(capsys, "reprocess", "--state-dir", str(state), *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and problem in err
    assert rows(state) == before


@pytest.mark.parametrize("damage", ["missing", "altered"])
def test_a_missing_or_altered_scan_file_stops_everything(state, capsys, damage) -> None:
    before = rows(state)
    kept = sorted((state / "scans" / "panel").glob("*.ptx"))[1]
    if damage == "missing":
        kept.unlink()
    else:
        kept.write_bytes(kept.read_bytes() + b"\n")
    code, out, err = run(capsys, "reprocess", "--state-dir", str(state))
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and str(kept) in err
    assert ("is missing" if damage == "missing" else "was altered") in err
    assert rows(state) == before


def test_a_scan_the_new_method_cannot_measure_leaves_the_target_untouched(
    state, capsys, monkeypatch
) -> None:
    before = rows(state)
    real = reprocess_module.analyze
    calls = []

    def failing_second(scan, alpha="auto", **options):
        calls.append(scan.time)
        if len(calls) == 2:
            raise GeometryError("no panel in the scan")
        return real(scan, alpha, **options)

    monkeypatch.setattr(reprocess_module, "analyze", failing_second)
    code, _, err = run(capsys, "reprocess", "--state-dir", str(state))
    assert code == 2 and err.count("\n") == 1
    assert "cannot be measured by method next (no panel in the scan)" in err
    assert "nothing of 'panel' was reprocessed" in err
    assert rows(state) == before
