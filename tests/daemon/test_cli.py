"""The command line end to end: sim -> analyze, demo -> history, errors as one line."""

from __future__ import annotations

import datetime as dt
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crackwatch.daemon.alpha import runner
from crackwatch.daemon.cli import main
from crackwatch.daemon.demo import DEMO_RATES_M_PER_S
from crackwatch.daemon.measure import METHOD_VERSION
from crackwatch.drivers.ptx import read_ptx


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_every_subcommand_has_help(capsys):
    for argv in (
        [], ["demo"], ["run"], ["scan"], ["analyze"], ["history"], ["status"], ["sim"],
        ["sim", "scan"], ["config"], ["config", "check"],
    ):  # fmt: skip
        with pytest.raises(SystemExit) as exit_info:
            main([*argv, "--help"])
        assert exit_info.value.code == 0
        assert "usage: crackwatch" in capsys.readouterr().out


@pytest.mark.slow
def test_sim_scan_then_analyze_writes_the_result_json(tmp_path: Path, capsys):
    ptx, truth_path = tmp_path / "s.ptx", tmp_path / "truth.json"
    code, _, _ = run(
        capsys, "sim", "scan", "--step-mrad", "2", "--out", str(ptx), "--truth", str(truth_path)
    )
    assert code == 0 and ptx.exists()
    result, mesh = tmp_path / "r.json", tmp_path / "m.ply"
    code, _out, err = run(capsys, "analyze", str(ptx), "--output", str(result), "--mesh", str(mesh))
    assert code == 0, err
    doc = json.loads(result.read_text())
    truth = json.loads(truth_path.read_text())
    assert {"scan", "alpha", "mesh", "breaks"} <= set(doc)
    assert {"vertices", "faces", "watertight"} <= set(doc["mesh"])
    widths = sorted(b["width_mm"]["median"] for b in doc["breaks"])
    true_widths = sorted(g["width_m"] * 1e3 for g in truth["grooves"])
    assert widths == pytest.approx(true_widths, abs=0.4)
    for b in doc["breaks"]:
        assert len(b["width_mm"]["profile_mm"]) == len(b["centerline"])
        assert b["id"].startswith("B") and b["length_mm"] > 0 and b["depth_mm"] > 0
    import trimesh

    assert len(trimesh.load(mesh).faces) == doc["mesh"]["faces"]


@pytest.mark.slow
def test_analyze_reads_a_ptx_written_by_another_program(tmp_path: Path, capsys):
    """A PTX laid out by hand the way Leica's exporters do (identity pose, 4 columns)."""
    from crackwatch.sim.instrument import simulate_scan
    from crackwatch.sim.scene import default_scene

    scene = default_scene()
    scan, _ = simulate_scan(scene, scene.epoch, step_rad=2e-3, seed=3)
    rows, cols = scan.shape
    lines = [str(cols), str(rows), "0 0 0", "1 0 0", "0 1 0", "0 0 1"]
    lines += ["1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
    for c in range(cols):
        for r in range(rows):
            if scan.valid[r, c]:
                x, y, z = scan.xyz[r, c]
                lines.append(f"{x:.5f} {y:.5f} {z:.5f} {scan.intensity[r, c]:.3f}")
            else:
                lines.append("0 0 0 0.5")
    foreign = tmp_path / "foreign.ptx"
    foreign.write_text("\r\n".join(lines) + "\r\n")
    assert np.array_equal(read_ptx(foreign).valid, scan.valid)
    code, _, err = run(capsys, "analyze", str(foreign), "--output", str(tmp_path / "r.json"))
    assert code == 0, err
    doc = json.loads((tmp_path / "r.json").read_text())
    assert len(doc["breaks"]) == 2


@pytest.mark.slow
def test_demo_then_history_json_reads_it_back(tmp_path: Path, capsys):
    state = tmp_path / "state"
    code, out, err = run(
        capsys, "demo", "--state-dir", str(state), "--cycles", "3", "--interval-s", "2",
        "--step-mrad", "3",
    )  # fmt: skip
    assert code == 0, err
    assert "measured width history of demo-panel" in out and "simulated truth" in out
    assert "measured width history of demo-wire" in out
    assert "lost 1 scan(s) mid-transfer; failed cycles: 0" in out
    code, out, _ = run(capsys, "history", "--state-dir", str(state), "--format", "json")
    assert code == 0
    records = json.loads(out)
    keys = {"target", "break", "time", "scan", "width_mm", "width_sigma_mm", "length_mm",
            "depth_mm", "change_mm", "change_sigma_mm", "method", "scan_width_mm",
            "scan_width_sigma_mm"}  # fmt: skip
    assert records and all(set(r) == keys for r in records)
    b1 = [r for r in records if r["break"] == "B1" and r["target"] == "demo-panel"]
    assert len(b1) == 3
    assert [r["time"] for r in b1] == sorted(r["time"] for r in b1)
    # The measured change of B1 between the first and the last scan matches the
    # demo's widening rate within three standard uncertainties of the two widths.
    seconds = (
        dt.datetime.fromisoformat(b1[-1]["time"]) - dt.datetime.fromisoformat(b1[0]["time"])
    ).total_seconds()
    change = b1[-1]["width_mm"] - b1[0]["width_mm"]
    sigma = math.hypot(b1[0]["width_sigma_mm"], b1[-1]["width_sigma_mm"])
    assert abs(change - DEMO_RATES_M_PER_S[0] * 1e3 * seconds) < 3 * sigma
    # The change is measured on the two scans' cross-sections as well (its accuracy on
    # the demo's break, which grows by a large part of its width within a minute, is
    # not claimed: docs/history.md).
    assert b1[0]["change_mm"] == 0.0 and b1[-1]["change_sigma_mm"] > 0
    assert {r["method"] for r in records} == {METHOD_VERSION}
    assert len(list((state / "scans" / "demo-panel").glob("*.ptx"))) == 3
    code, out, _ = run(capsys, "history", "--state-dir", str(state), "--format", "csv")
    assert out.splitlines()[0] == (
        "target,break,time,scan,width_mm,width_sigma_mm,length_mm,depth_mm,"
        "change_mm,change_sigma_mm,method,scan_width_mm,scan_width_sigma_mm"
    )
    assert len(out.splitlines()) == len(records) + 1
    code, out, _ = run(capsys, "status", "--state-dir", str(state))
    assert code == 0 and "demo-panel: 3 scans (3 processed" in out
    assert "demo-wire: 3 scans (3 processed" in out
    assert f"method {METHOD_VERSION}: 3 of 3 measured scans" in out


def test_errors_are_one_line_and_exit_nonzero(tmp_path: Path, capsys):
    bad = tmp_path / "bad.ptx"
    bad.write_text("3\n2\nnot numbers\n")
    code, _out, err = run(capsys, "analyze", str(bad), "--output", str(tmp_path / "r.json"))
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and str(bad) in err
    assert not (tmp_path / "r.json").exists(), "nothing half-written"
    code, _, err = run(capsys, "analyze", str(tmp_path / "missing.ptx"), "--output", "x.json")
    assert code == 2 and "missing.ptx" in err
    code, _, err = run(capsys, "scan", "--backend", "nope", "--out", str(tmp_path / "x.ptx"))
    assert code == 2 and "unknown scanner backend 'nope'" in err
    code, _, err = run(capsys, "scan", "--options", "{bad", "--out", str(tmp_path / "x.ptx"))
    assert code == 2 and "--options: not JSON" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "scan", "--out", str(tmp_path / "no" / "such" / "dir" / "x.ptx"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "x.ptx" in err


@pytest.mark.slow
def test_plots_are_png_files(tmp_path: Path, capsys):
    ptx = tmp_path / "s.ptx"
    assert run(capsys, "sim", "scan", "--step-mrad", "4", "--out", str(ptx))[0] == 0
    png = tmp_path / "depth.png"
    code, _, err = run(
        capsys, "analyze", str(ptx), "--output", str(tmp_path / "r.json"), "--plot", str(png)
    )
    assert code == 0, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    state = tmp_path / "state"
    run(capsys, "demo", "--state-dir", str(state), "--cycles", "2", "--interval-s", "0.5",
        "--step-mrad", "5")  # fmt: skip
    history_png = tmp_path / "history.png"
    code, _, err = run(capsys, "history", "--state-dir", str(state), "--plot", str(history_png))
    assert code == 0, err
    assert history_png.read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(
        capsys, "history", "--state-dir", str(state), "--break", "B99", "--plot",
        str(tmp_path / "none.png"),
    )  # fmt: skip
    assert code == 2 and "nothing to plot" in err
    assert not (tmp_path / "none.png").exists()


@pytest.mark.slow
def test_demo_raises_an_alert_that_status_shows_and_ack_closes(tmp_path: Path, capsys):
    state = tmp_path / "state"
    # B1 widens 0.4 mm a day over six daily scans: 2 mm, and the demo's 0.5 mm change
    # alert fires once the median of the last three changes exceeds it by 2 sigma; B2
    # is stable and raises none. The demo scans with the card's beam: with single rays a
    # wall moves unseen between two beams and B1's change can read short by 1 mm.
    demo = subprocess.run(
        [sys.executable, "-m", "crackwatch.daemon.cli", "demo", "--state-dir", str(state),
         "--cycles", "6", "--interval-s", "2", "--step-mrad", "3"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert demo.returncode == 0, demo.stderr
    code, out, _ = run(capsys, "alerts", "--state-dir", str(state), "--format", "json")
    alerts = json.loads(out)
    assert sorted((a["target"], a["break"], a["kind"]) for a in alerts) == [
        ("demo-panel", "B1", "change"),
        ("demo-wire", "B1", "change"),
    ]
    config = tmp_path / "c.toml"
    config.write_text('[[target]]\nname = "demo-panel"\nbackend = "sim"\ninterval_s = 3600\n')
    code, out, _ = run(capsys, "status", "--state-dir", str(state), "--config", str(config))
    assert "next run: 20" in out and f"alert {alerts[0]['id']}:" in out
    assert run(capsys, "alerts", "--state-dir", str(state), "--ack", str(alerts[0]["id"]))[0] == 0
    code, _, err = run(capsys, "alerts", "--state-dir", str(state), "--ack", str(alerts[0]["id"]))
    assert code == 2 and "already acknowledged" in err
    code, out, _ = run(capsys, "db", "upgrade", "--state-dir", str(state))
    assert code == 0 and "revision" in out
    code, out, _ = run(capsys, "db", "downgrade", "0003", "--state-dir", str(state))
    assert code == 0 and out.strip().endswith("database at revision 0003")
    code, _, err = run(capsys, "db", "downgrade", "0099", "--state-dir", str(state))
    assert code == 2 and "cannot downgrade to 0099" in err and len(err.strip().splitlines()) == 1


def test_analyze_with_a_fixed_alpha(tmp_path: Path, capsys):
    ptx = tmp_path / "s.ptx"
    assert run(capsys, "sim", "scan", "--step-mrad", "4", "--out", str(ptx))[0] == 0
    result = tmp_path / "r.json"
    code, _, err = run(capsys, "analyze", str(ptx), "--output", str(result), "--alpha", "0.03")
    assert code == 0, err
    doc = json.loads(result.read_text())
    assert doc["alpha"] == pytest.approx(0.03)
    assert len(doc["breaks"]) == 2
    with pytest.raises(SystemExit) as exit_info:
        main(["analyze", str(ptx), "--output", str(result), "--alpha", "-1"])
    assert exit_info.value.code == 2
    assert "alpha must be positive" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_analyze_says_which_mesh_and_workers_give_the_tiled_solid(
    tmp_path: Path, capsys
) -> None:
    ptx = tmp_path / "s.ptx"
    assert main(["sim", "scan", "--step-mrad", "4", "--out", str(ptx)]) == 0
    docs = []
    for extra in ([], ["--workers", "2"]):
        out = tmp_path / f"r{len(extra)}.json"
        code = main(["analyze", str(ptx), "--output", str(out), *extra])
        assert code == 0, capsys.readouterr().err
        docs.append(json.loads(out.read_text()))
    untiled, tiled = docs
    # Untiled: the surface facing the scanner, at about a point spacing, every beam on it;
    # tiles offer the solid only, the closed slab of the paper's alpha.
    spacing_m = untiled["reference"]["point_spacing_mm"] / 1e3
    assert untiled["mesh"]["kind"] == "surface"
    assert untiled["mesh"]["orientation"] == "towards_scanner"
    assert untiled["alpha"] <= 3.0 * spacing_m
    assert tiled["mesh"]["kind"] == "solid" and tiled["mesh"]["orientation"] == "outward"
    assert tiled["alpha"] > 3.0 * spacing_m
    assert len(tiled["breaks"]) == len(untiled["breaks"]) == 2
    for ours, theirs in zip(tiled["breaks"], untiled["breaks"], strict=True):
        assert ours["width_mm"]["median"] == pytest.approx(theirs["width_mm"]["median"])


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "nonsense"])
def test_cli_analyze_with_a_bad_dask_address_is_one_line_and_exit_2(
    address: str, tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("distributed", reason="dask.distributed not installed")
    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 0.5)
    ptx = tmp_path / "s.ptx"
    assert main(["sim", "scan", "--step-mrad", "7", "--out", str(ptx)]) == 0
    capsys.readouterr()
    out = tmp_path / "r.json"
    code = main(["analyze", str(ptx), "--output", str(out), "--dask", address])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("crackwatch analyze: error: dask scheduler")
    assert address in err and "cannot connect" in err
    assert not out.exists()
