"""The demo in days: scans stamped a simulated interval apart ending now, rates in mm/day."""

from __future__ import annotations

import datetime as dt
import itertools
import json
from pathlib import Path

import pytest

from crackwatch.daemon.cli import main
from crackwatch.daemon.demo import DAY_S, DEMO_RATES_M_PER_S, demo_state_dir
from crackwatch.daemon.paths import ENV_STATE_DIR


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_demo_scans_are_days_apart_and_end_now(tmp_path: Path, capsys) -> None:
    state = tmp_path / "state"
    before = dt.datetime.now(dt.UTC)
    code, out, err = run(
        capsys, "demo", "--state-dir", str(state), "--cycles", "4", "--interval-s", "1",
        "--step-mrad", "3", "--scan-interval-days", "1",
    )  # fmt: skip
    assert code == 0, err
    assert (
        out.strip()
        .splitlines()[-1]
        .startswith(f"see it in a browser: crackwatch serve --state-dir {state}")
    )
    code, out, _ = run(capsys, "history", "--state-dir", str(state), "--format", "json")
    records = json.loads(out)
    for target in ("demo-panel", "demo-wire"):
        b1 = [r for r in records if r["target"] == target and r["break"] == "B1"]
        times = [dt.datetime.fromisoformat(r["time"]) for r in b1]
        assert len(times) == 4
        # A day apart exactly, whatever each cycle took; the last at the demo's start.
        assert {(b - a).total_seconds() for a, b in itertools.pairwise(times)} == {DAY_S}
        assert abs((times[-1] - before).total_seconds()) < 5
        # The first and last widths differ by the simulated 0.4 mm a day within 3 sigma.
        change = b1[-1]["width_mm"] - b1[0]["width_mm"]
        sigma = (b1[0]["width_sigma_mm"] ** 2 + b1[-1]["width_sigma_mm"] ** 2) ** 0.5
        expected = DEMO_RATES_M_PER_S[0] * 1e3 * 3 * DAY_S
        assert abs(change - expected) < 3 * sigma
    code, _, err = run(capsys, "demo", "--state-dir", str(state), "--cycles", "2")
    assert code == 2 and "already holds demo scans" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_demo_rates_read_in_mm_per_day(tmp_path: Path, capsys) -> None:
    state = tmp_path / "state"
    code, out, err = run(
        capsys, "demo", "--state-dir", str(state), "--cycles", "3", "--interval-s", "0.5",
        "--step-mrad", "4", "--scan-interval-days", "0.5",
    )  # fmt: skip
    assert code == 0, err
    assert "scans dated 12 h apart" in out
    rates = [float(line.split()[1]) for line in out.splitlines() if line.startswith("trend: ")]
    # B1 grows 0.4 mm a day: rates in mm/day, not the thousands a seconds-apart demo showed.
    assert rates and max(abs(r) for r in rates) < 5


def test_bad_demo_options_are_one_line(tmp_path: Path, capsys) -> None:
    for argv in (["--cycles", "0"], ["--scan-interval-days", "0"], ["--interval-s", "-1"]):
        code, _, err = run(capsys, "demo", "--state-dir", str(tmp_path / "s"), *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "demo:" in err


def test_demo_default_state_dir_is_fresh(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(ENV_STATE_DIR, raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    chosen = demo_state_dir(None)
    assert chosen.parent == tmp_path / "crackwatch" and chosen.name.startswith("demo-")
    monkeypatch.setenv(ENV_STATE_DIR, str(tmp_path / "given"))
    assert demo_state_dir(None) == tmp_path / "given"
    assert demo_state_dir(tmp_path / "x") == tmp_path / "x"
