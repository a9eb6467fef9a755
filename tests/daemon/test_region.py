"""Regions of interest: box and polygon containment against a slow point-by-point
oracle, the polygon file's errors, cropping a grid, and analyze on one region."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crackwatch.daemon.cli import main
from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.pipeline import analyze
from crackwatch.daemon.region import Region, crop, parse_region, read_region_file
from crackwatch.daemon.store import KeptScan
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan
from crackwatch.sim.truth import Truth


def slow_in_polygon(u: float, v: float, polygon: np.ndarray) -> bool:
    """Winding number of the polygon around (u, v), edge by edge: non-zero is inside."""
    winding = 0
    for (u0, v0), (u1, v1) in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        side = (u1 - u0) * (v - v0) - (u - u0) * (v1 - v0)
        if v0 <= v < v1 and side > 0:
            winding += 1
        elif v1 <= v < v0 and side < 0:
            winding -= 1
    return winding != 0


def test_polygon_containment_matches_the_slow_oracle() -> None:
    rng = np.random.default_rng(4)
    # an L-shaped (concave) polygon on the plane y = 2, turned about z
    l_shape = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    turn = np.array([[np.cos(0.4), -np.sin(0.4), 0], [np.sin(0.4), np.cos(0.4), 0], [0, 0, 1]])
    polygon = np.column_stack([l_shape[:, 0], np.full(6, 2.0), l_shape[:, 1]]) @ turn.T
    region = Region(label="L", polygon_m=polygon, thickness_m=0.2)
    flat = rng.uniform(-0.5, 2.5, size=(3000, 2))
    off = rng.uniform(-0.2, 0.2, size=3000)
    points = np.column_stack([flat[:, 0], 2.0 + off, flat[:, 1]]) @ turn.T
    got = region.contains(points)
    want = np.array(
        [
            slow_in_polygon(u, v, l_shape) and abs(d) <= 0.1
            for (u, v), d in zip(flat, off, strict=True)
        ]
    )
    np.testing.assert_array_equal(got, want)
    assert 0.1 < want.mean() < 0.25  # a third of the square, half the slab


def test_box_text_and_its_errors(tmp_path: Path) -> None:
    region = parse_region("0,1,2,3,4,5")
    np.testing.assert_array_equal(region.box_m, [[0, 1, 2], [3, 4, 5]])
    inside = region.contains(np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 5.5]]))
    np.testing.assert_array_equal(inside, [True, False])
    with pytest.raises(InputError, match="ymin must be less than ymax"):
        parse_region("0,5,0,1,4,1")
    with pytest.raises(InputError, match="expected xmin,ymin,zmin,xmax,ymax,zmax"):
        parse_region("0,1,2,3,4,x")
    with pytest.raises(InputError, match="got 5 comma-separated values"):
        parse_region("0,1,2,3,4")
    with pytest.raises(InputError, match="cannot read the region file"):
        parse_region(str(tmp_path / "absent.json"))


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('{"polygon": [[0, 0, 0], [1, 0, 0]]}', "polygon: expected a list of at least 3"),
        ('{"polygon": [[0, 0, 0], [1, 0], [1, 1, 0]]}', r"polygon\[1\]: expected \[x, y, z\]"),
        ('{"polygon": [[0, 0, 0], [1, 0, 0], [2, 0, 0]]}', "lie on one line"),
        ('{"polygon": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "thickness_m": -1}', "thickness_m"),
        ('{"polygon": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "depth": 1}', "depth: unknown key"),
        ('{"thickness_m": 1}', "polygon: missing"),
        ('{"polygon": [\n[0, 0, 0],,\n]}', r"region\.json:2: not a JSON region file"),
        ("[1, 2]", "a JSON object"),
    ],
)
def test_polygon_file_errors_name_the_file_and_field(
    tmp_path: Path, text: str, fragment: str
) -> None:
    path = tmp_path / "region.json"
    path.write_text(text)
    with pytest.raises(InputError, match=fragment) as caught:
        read_region_file(path)
    assert str(caught.value).startswith(str(path))


def test_crop_keeps_the_inside_on_the_rows_and_columns_that_hold_it() -> None:
    xyz = np.zeros((4, 5, 3))
    xyz[..., 0] = np.arange(5)[None, :]
    xyz[..., 2] = np.arange(4)[:, None]
    xyz[..., 1] = 3.0
    valid = np.ones((4, 5), dtype=bool)
    valid[2, 2] = False
    scan = Scan(np.where(valid[..., None], xyz, np.nan), np.arange(20.0).reshape(4, 5), valid)
    cropped = crop(scan, parse_region("0.5,0,0.5,3.5,5,2.5"), "s.ptx")
    assert cropped.shape == (2, 3)
    np.testing.assert_array_equal(cropped.valid, [[True, True, True], [True, False, True]])
    np.testing.assert_array_equal(cropped.intensity, [[6, 7, 8], [11, 12, 13]])
    with pytest.raises(InputError, match=r"s\.ptx: no point of the scan lies inside the region"):
        crop(scan, parse_region("10,10,10,11,11,11"), "s.ptx")


def test_a_region_around_one_break_measures_that_break_only(
    fine_scan: tuple[Scan, Truth],
) -> None:
    scan, truth = fine_scan
    first, second = truth.grooves
    # the box ends between the two breaks (the first ends at x 0.070, the second starts
    # at 0.095) and excludes the background behind the panel
    xmax = (first.centerline_m[:, 0].max() + second.centerline_m[:, 0].min()) / 2
    box = parse_region(f"-1,0.5,-1,{xmax},1.2,1")
    result = analyze(scan, view=ScanView(region=box))
    (only,) = result.measurement.breaks
    assert only.width_median_m == pytest.approx(first.width_m, abs=0.5e-3)
    assert only.centerline_m[:, 0].max() < xmax
    doc = result.to_json()
    assert doc["region"]["given"] == f"-1,0.5,-1,{xmax},1.2,1"
    assert doc["region"]["box_m"][3] == xmax


def test_a_bad_region_file_fails_before_the_scan_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    region = tmp_path / "region.json"
    region.write_text('{"polygon": [[0, 0, 0], [1, 0, 0]]}')
    out = tmp_path / "r.json"
    code = main(["analyze", "missing.ptx", "--output", str(out), "--region", str(region)])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert f"{region}: polygon: expected a list of at least 3" in err  # before the scan is read


TARGET = """
[[target]]
name = "panel-a"
backend = "sim"
interval_s = 60
{extra}
"""


def test_a_targets_region_and_scanner_position_load(tmp_path: Path) -> None:
    from crackwatch.daemon.config import load_config

    (tmp_path / "walls").mkdir()
    (tmp_path / "walls" / "east.json").write_text(
        '{"name": "east", "polygon": [[0, 1, 0], [1, 1, 0], [1, 1, 1]], "thickness_m": 0.1}'
    )
    config = tmp_path / "c.toml"
    config.write_text(
        TARGET.format(extra='region = "walls/east.json"\nscanner_position = [1, 2.5, 3]')
        + TARGET.replace("panel-a", "panel-b").format(extra="region = [0, 0, 0, 1, 1, 1]")
    )
    east, box = load_config(config).targets
    assert east.region is not None and east.region.label.startswith("east (")
    assert east.region.thickness_m == 0.1
    view = east.view()
    np.testing.assert_array_equal(view.scanner_position, [1.0, 2.5, 3.0])
    assert view.source == "target panel-a"
    assert box.region is not None
    np.testing.assert_array_equal(box.region.box_m, [[0, 0, 0], [1, 1, 1]])
    assert box.view().scanner_position is None


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        ('region = "absent.json"', r"target\[0\]\.region: .*absent\.json: cannot read"),
        ('region = "1,1,1,0,2,2"', r"target\[0\]\.region: .*xmin must be less than xmax"),
        ("region = 5", r"target\[0\]\.region: must be a box"),
        ("scanner_position = [1, 2]", r"target\[0\]\.scanner_position: must be \[x, y, z\]"),
        ('scanner_position = [1, 2, "a"]', r"target\[0\]\.scanner_position"),
    ],
)
def test_a_bad_region_or_position_names_the_key(tmp_path: Path, extra: str, fragment: str) -> None:
    from crackwatch.daemon.config import ConfigError, load_config

    config = tmp_path / "c.toml"
    config.write_text(TARGET.format(extra=extra))
    with pytest.raises(ConfigError, match=fragment) as caught:
        load_config(config)
    assert str(caught.value).startswith(str(config))


@pytest.mark.slow
def test_a_targets_region_reaches_the_daemons_cycle_and_its_recovery(
    tmp_path: Path, scene, store
) -> None:
    from crackwatch.daemon.pipeline import Processing, keep_scan, process_pending, run_cycle
    from crackwatch.daemon.store.history import history
    from crackwatch.daemon.store.record import record_scan
    from crackwatch.sim.backend import SimScanner
    from crackwatch.sim.truth import truth_at

    first, second = truth_at(scene, scene.epoch).grooves  # in the scanner's frame
    xmax = (first.centerline_m[:, 0].max() + second.centerline_m[:, 0].min()) / 2
    view = ScanView(region=parse_region(f"-1,0.5,-1,{xmax},1.2,1"), source="target panel")
    with SimScanner(scene=scene, step_mrad=3.0) as scanner:
        run_cycle(store, tmp_path, "panel", scanner, Processing(view=view))
        kept = scanner.scan()
    assert {r.break_label for r in history(store, target="panel")} == {"B1"}
    # a scan kept before a crash is finished on the next start with its target's region
    path, digest = keep_scan(kept, tmp_path, "other")
    record_scan(
        store, KeptScan("other", kept.time, str(path.relative_to(tmp_path)), digest, 1, None)
    )
    assert process_pending(store, tmp_path, {"other": Processing(view=view)}) == 1
    assert {r.break_label for r in history(store, target="other")} == {"B1"}
