"""`crackwatch export`: history (CSV, JSON), geometry (GeoJSON, DXF), the HTML report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select
from webstore import DAYS, START, TARGET

from crackwatch.daemon.cli import main
from crackwatch.daemon.store import open_store
from crackwatch.daemon.store.models import Break, Measurement, ScanRecord


@pytest.fixture
def state(filled: Path) -> Path:
    """The session's filled state directory: the exports only read it."""
    return filled


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _latest_centrelines(state: Path) -> dict[str, np.ndarray]:
    """The oracle: each break's measurement with the latest scan time, one by one."""
    store = open_store(state)
    with store.session() as s:
        rows = s.execute(
            select(Break.label, ScanRecord.time, Measurement.centerline)
            .join(Break, Break.id == Measurement.break_id)
            .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
        ).all()
    store.close()
    best: dict[str, tuple[object, np.ndarray]] = {}
    for label, time, line in rows:
        if label not in best or time > best[label][0]:  # type: ignore[operator]
            best[label] = (time, np.asarray(line))
    return {k: v[1] for k, v in best.items()}


def test_history_exports_are_the_history_command(state: Path, tmp_path: Path, capsys) -> None:
    for fmt in ("csv", "json"):
        out_file = tmp_path / f"h.{fmt}"
        code, out, err = run(
            capsys, "export", "history", "--state-dir", str(state), "--format", fmt,
            "--out", str(out_file),
        )  # fmt: skip
        assert code == 0, err
        assert f"{DAYS * 2} measurements" in out
        code, printed, _ = run(capsys, "history", "--state-dir", str(state), "--format", fmt)
        assert out_file.read_text().strip() == printed.strip()


def test_geojson_has_the_latest_centrelines_and_states_the_frame(
    state: Path, tmp_path: Path, capsys
) -> None:
    out_file = tmp_path / "breaks.geojson"
    code, _, err = run(
        capsys, "export", "geometry", "--state-dir", str(state), "--out", str(out_file)
    )
    assert code == 0, err
    doc = json.loads(out_file.read_text())
    assert doc["type"] == "FeatureCollection" and doc["frame"]["name"] == "scan"
    assert "not WGS 84" in doc["frame"]["description"] and doc["frame"]["units"] == "m"
    oracle = _latest_centrelines(state)
    assert [f["properties"]["break"] for f in doc["features"]] == sorted(oracle)
    for f in doc["features"]:
        line = np.array(f["geometry"]["coordinates"])
        assert f["geometry"]["type"] == "LineString" and line.shape[1] == 3
        np.testing.assert_allclose(line, oracle[f["properties"]["break"]], atol=1e-6)
        assert len(f["properties"]["width_profile_mm"]) == len(line)


def test_dxf_draws_the_breaks_true_to_length(state: Path, tmp_path: Path, capsys) -> None:
    ezdxf = pytest.importorskip("ezdxf", reason="the dxf extra is not installed")
    out_file = tmp_path / "breaks.dxf"
    code, _, err = run(
        capsys, "export", "geometry", "--state-dir", str(state), "--format", "dxf",
        "--out", str(out_file),
    )  # fmt: skip
    assert code == 0, err
    doc = ezdxf.readfile(out_file)
    assert {"B1", "B2", "PANEL"} <= {layer.dxf.name for layer in doc.layers}
    oracle = _latest_centrelines(state)
    space = doc.modelspace()
    for label, line3d in oracle.items():
        (poly,) = space.query(f'LWPOLYLINE[layer=="{label}"]')
        flat = np.array([p[:2] for p in poly.get_points()])
        # The centreline lies on the reference plane (the break's mouth), so drawing it on
        # that plane keeps every distance along it: lengths agree to the plane's flatness.
        length_3d = np.linalg.norm(np.diff(line3d, axis=0), axis=1).sum() * 1e3
        length_2d = np.linalg.norm(np.diff(flat, axis=0), axis=1).sum()
        assert abs(length_2d - length_3d) < 0.01 * length_3d
        texts = [t.dxf.text for t in space.query(f'TEXT[layer=="{label}"]')]
        assert texts and texts[0].startswith(f"{label} ")
    (outline,) = space.query('LWPOLYLINE[layer=="PANEL"]')
    assert len(list(outline.get_points())) >= 4


def test_report_covers_the_period(state: Path, tmp_path: Path, capsys) -> None:
    out_file = tmp_path / "report.html"
    code, _, err = run(
        capsys, "export", "report", "--state-dir", str(state), "--out", str(out_file)
    )
    assert code == 0, err
    page = out_file.read_text()
    assert TARGET in page and page.count('class="plot"') == 2 and "widened" in page
    assert "@media print" in page and "http" not in page.split("<body>")[1].split("xmlns")[0]
    since = (START.replace(hour=12)).isoformat()  # after the first scan
    code, _, err = run(
        capsys, "export", "report", "--state-dir", str(state), "--since", since,
        "--out", str(out_file),
    )  # fmt: skip
    assert code == 0, err
    assert f'<td class="num">{DAYS - 1}</td>' in out_file.read_text()


def test_bad_exports_are_one_line_and_write_nothing(state: Path, tmp_path: Path, capsys) -> None:
    out_file = tmp_path / "x.out"
    cases = [
        (["history", "--target", "nope"], "no measurements match"),
        (["geometry", "--target", "nope"], "has no measured breaks"),
        (["report", "--target", "nope"], "no target 'nope'"),
    ]
    for argv, problem in cases:
        code, _, err = run(
            capsys, "export", *argv, "--state-dir", str(state), "--out", str(out_file)
        )
        assert code == 2 and problem in err and len(err.strip().splitlines()) == 1
        assert not out_file.exists()
