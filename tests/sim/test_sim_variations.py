"""The simulator's named variations: sections, intensity transfer, range mixing, interior
reflectance, pose, series; each checked against what it models, and bad values refused."""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from locations import ROOT

from crackwatch.daemon.cli import main
from crackwatch.drivers.errors import InputError
from crackwatch.sim.instrument import HDS7000, ScanOptions, simulate_scan
from crackwatch.sim.intensity import IntensityTransfer
from crackwatch.sim.mixing import Mixing
from crackwatch.sim.optics import combine, reflectance_of, sub_rays
from crackwatch.sim.raycast import Surface, cast_detailed, cast_rays
from crackwatch.sim.scene import Groove, Panel, Scene, load_scene
from crackwatch.sim.sections import Section
from crackwatch.sim.series import Series, simulate_series
from crackwatch.sim.variations import Variation

EPOCH = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
DISTANCE_M = 1.0
WIDTH_M = 0.008
DEPTH_M = 0.006


def groove_scene(shape: str | Section = "rect", **scene: object) -> Scene:
    """A face-on panel at 1 m, one 8 x 6 mm break along a (its left side is +b), no noise."""
    base: dict[str, object] = {"background_distance_m": 3.0, "range_noise_m": 0.0}
    base.update(scene)
    groove = Groove((-0.1, 0.0), (0.1, 0.0), WIDTH_M, DEPTH_M, shape=shape)
    return Scene(
        panel=Panel(0.3, 0.2, 0.03, DISTANCE_M),
        grooves=(groove,),
        epoch=EPOCH,
        **base,  # type: ignore[arg-type]
    )


def hits_across(scene: Scene, x: list[float], a_m: float = 0.0) -> np.ndarray:
    """Panel coordinates (a, b, depth) of the first hits of pencil rays aimed at offsets x
    (half-widths) across the break at a = a_m."""
    b = np.asarray(x) * WIDTH_M / 2
    aim = np.column_stack([np.full(b.size, a_m), np.full(b.size, DISTANCE_M), b])
    hits = cast_detailed(aim, scene, EPOCH)
    assert np.all(hits.surface != Surface.NONE)
    points = aim / np.linalg.norm(aim, axis=1, keepdims=True) * hits.range_m[:, None]
    return scene.frame.from_scanner(points)


def depth_across(scene: Scene, x: list[float], a_m: float = 0.0) -> np.ndarray:
    return hits_across(scene, x, a_m)[:, 2]


def offsets_hit(scene: Scene, x: list[float]) -> np.ndarray:
    """Where across (half-widths) the rays aimed at x hit: a ray deeper in the break lies
    a little farther out, as it leans away from the scanner's axis."""
    return hits_across(scene, x)[:, 1] / (WIDTH_M / 2)


# --- sections ---------------------------------------------------------------------------


def test_semi_elliptical_depth_at_known_offsets() -> None:
    """Vertical walls down to wall_share of the depth, then a half-elliptical floor."""
    scene = groove_scene("semi-elliptical,wall_share=0.4")
    aim = [0.0, 0.6, -0.6, 0.98, 1.05]
    x = offsets_hit(scene, aim)
    got = depth_across(scene, aim)
    want = DEPTH_M * np.where(np.abs(x) <= 1, 0.4 + 0.6 * np.sqrt(np.clip(1 - x * x, 0, 1)), 0)
    np.testing.assert_allclose(got, want, atol=1e-8)
    assert got[1] == pytest.approx(DEPTH_M * (0.4 + 0.6 * 0.8), abs=2e-5)
    assert got[3] > 0.4 * DEPTH_M and got[4] == pytest.approx(0.0, abs=1e-12)


def test_rounded_is_the_semi_ellipse_without_walls_and_legacy_names_still_load() -> None:
    aim = [0.0, 0.5, -0.8]
    rounded = depth_across(groove_scene("rounded"), aim)
    semi = depth_across(groove_scene("semi-elliptical,wall_share=0"), aim)
    np.testing.assert_allclose(rounded, semi, atol=1e-9)
    x = offsets_hit(groove_scene("rounded"), aim)
    np.testing.assert_allclose(rounded, DEPTH_M * np.sqrt(1 - np.square(x)), atol=1e-8)


def test_trapezoid_and_asymmetric_depths() -> None:
    scene = groove_scene("trapezoid,floor_share=0.4")
    aim = [0.3, 0.85, -0.85]
    x = np.abs(offsets_hit(scene, aim))
    want = DEPTH_M * np.minimum(1.0, (1 - x) / 0.6)
    np.testing.assert_allclose(depth_across(scene, aim), want, atol=1e-8)
    assert want[0] == DEPTH_M and want[1] == pytest.approx(0.25 * DEPTH_M, rel=0.05)
    scene = groove_scene("asymmetric,apex=0.4,power_left=1,power_right=2.5")
    aim = [0.4, 0.7, -0.3]
    x = offsets_hit(scene, aim)
    # Left of the apex q = (x - c) / (1 - c), right q = (c - x) / (1 + c); depth 1 - q^p.
    q = np.where(x >= 0.4, (x - 0.4) / 0.6, (0.4 - x) / 1.4)
    want = DEPTH_M * (1 - q ** np.where(x >= 0.4, 1.0, 2.5))
    np.testing.assert_allclose(depth_across(scene, aim), want, atol=1e-8)
    assert want[1] == pytest.approx(0.5 * DEPTH_M, rel=0.05)
    assert want[2] == pytest.approx((1 - 0.5**2.5) * DEPTH_M, rel=0.05)


def test_jagged_walls_are_seeded_irregular_and_keep_the_mouth() -> None:
    x = list(np.linspace(-0.9, 0.9, 13))
    first = groove_scene("jagged,seed=3")
    a = depth_across(first, x, a_m=0.0)
    b = depth_across(first, x, a_m=0.0031)
    other = depth_across(groove_scene("jagged,seed=4"), x, a_m=0.0)
    np.testing.assert_array_equal(a, depth_across(groove_scene("jagged,seed=3"), x))
    assert np.max(np.abs(a - b)) > 3e-4  # varies along the break
    assert np.max(np.abs(a - other)) > 3e-4  # and with the seed
    smooth = depth_across(groove_scene("trapezoid,floor_share=0.4"), x)
    assert np.max(np.abs(a - smooth)) > 3e-4
    assert np.all(a > 0.0) and np.all(a <= DEPTH_M + 1e-9)
    edges = depth_across(first, [0.97, -0.97, 1.03, -1.03])
    assert np.all(edges[:2] > 0.0) and np.all(np.abs(edges[2:]) < 1e-9)


def test_truth_names_the_section_kind_and_its_parameters() -> None:
    scene = groove_scene("trapezoid,floor_share=0.3")
    _, truth = simulate_scan(scene, EPOCH, step_rad=7e-3)
    doc = truth.to_json()["grooves"][0]
    assert doc["shape"] == "trapezoid"
    assert doc["section"] == {"kind": "trapezoid", "floor_share": 0.3}


def test_toml_shape_takes_a_section_spec(tmp_path: Path) -> None:
    text = ROOT.joinpath("sim/scenes/default.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text.replace('shape = "rect"', 'shape = "asymmetric,apex=-0.3"', 1))
    g = load_scene(path).grooves[0]
    assert g.section.kind == "asymmetric" and g.section.apex == -0.3
    path.write_text(text.replace('shape = "rect"', 'shape = "trapezoid,floor=2"', 1))
    with pytest.raises(InputError, match=r"groove\[0\].*unknown parameter.*floor_share"):
        load_scene(path)


# --- intensity transfer and interior reflectance -----------------------------------------


def test_intensity_transfers() -> None:
    p = np.array([0.0, 1e-3, 0.1, 0.25, 0.5, 0.9])
    r = np.ones_like(p)
    np.testing.assert_allclose(IntensityTransfer()(p, r), p)
    np.testing.assert_allclose(
        IntensityTransfer("saturating", knee=0.5)(p, r), [0, 2e-3, 0.2, 0.5, 1.0, 1.0]
    )
    np.testing.assert_allclose(
        IntensityTransfer("logarithmic", decades=3)(p, r),
        [
            0.0,
            0.0,
            2 / 3,
            1 + math.log10(0.25) / 3,
            1 + math.log10(0.5) / 3,
            1 + math.log10(0.9) / 3,
        ],
    )
    ranged = IntensityTransfer("linear", range_exponent=2.0)(np.array([0.05]), np.array([2.0]))
    np.testing.assert_allclose(ranged, [0.2])


def test_saturating_intensity_clips_the_face_and_a_dark_interior_shows() -> None:
    scene = groove_scene("rect", interior_reflectance=0.3)
    options = ScanOptions(intensity=IntensityTransfer("saturating", knee=0.5))
    scan, _ = simulate_scan(scene, EPOCH, step_rad=2e-3, options=options)
    hits = cast_detailed(scan.xyz[scan.valid], scene, EPOCH)
    intensity = scan.intensity[scan.valid]
    # Recast along the points; the wall behind is far (a ray grazing the panel's rim can
    # recast onto its face).
    near = np.linalg.norm(scan.xyz[scan.valid], axis=1) < 2.0
    face = (hits.surface == Surface.FACE) & near
    floor = hits.surface == Surface.GROOVE_FLOOR
    assert face.sum() > 1000 and floor.sum() > 50
    assert np.all(intensity[face] == 1.0)  # wood 0.8 seen nearly face-on, above the knee
    np.testing.assert_allclose(intensity[floor], 0.3 * 0.8 * hits.cos_incidence[floor] / 0.5)


# --- range mixing -------------------------------------------------------------------------


def test_phasor_sum_of_two_equal_returns_half_a_wavelength_apart_cancels() -> None:
    mixing = Mixing("phasor", wavelength_mm=600.0)
    quarter = 0.6 / 4  # half a wavelength of round trip
    r = np.array([[1.0, 1.0 + quarter], [1.0, 1.002]])
    p = np.array([[0.5, 0.5], [0.5, 0.5]])
    range_m, power = mixing.mix(r, p)
    assert power[0] == 0.0 and np.isnan(range_m[0])
    assert range_m[1] == pytest.approx(1.001, abs=1e-12)  # symmetric: the mean


def test_phasor_sum_of_unequal_returns_follows_the_complex_sum() -> None:
    wavelength = 0.05
    mixing = Mixing("phasor", wavelength_mm=wavelength * 1e3)
    eighth = wavelength / 8  # a quarter turn of round-trip phase
    range_m, power = mixing.mix(np.array([[2.0, 2.0 + eighth]]), np.array([[0.3, 0.1]]))
    want = 2.0 + wavelength / (4 * math.pi) * math.atan2(0.1, 0.3)
    assert range_m[0] == pytest.approx(want, abs=1e-12)
    assert power[0] == pytest.approx(math.hypot(0.3, 0.1))
    mean, _ = Mixing().mix(np.array([[2.0, 2.0 + eighth]]), np.array([[0.3, 0.1]]))
    assert abs(range_m[0] - mean[0]) > 1e-4


def test_strongest_return_is_the_echo_with_most_power() -> None:
    r = np.array([[1.0] * 10 + [1.010] * 6])
    p = np.array([[0.01] * 10 + [0.03] * 6])
    range_m, power = Mixing("strongest").mix(r, p)
    assert range_m[0] == pytest.approx(1.010) and power[0] == pytest.approx(0.18)
    merged, _ = Mixing("strongest", gate_mm=20).mix(r, p)
    assert merged[0] == pytest.approx((0.1 * 1.0 + 0.18 * 1.01) / 0.28)


@pytest.mark.parametrize(("interior", "surface"), [(1.5, "floor"), (0.3, "face")])
def test_strongest_return_picks_the_brighter_surface(interior: float, surface: str) -> None:
    scene = groove_scene("rect", interior_reflectance=interior)
    edge = np.array([[0.0, DISTANCE_M, WIDTH_M / 2]])
    hits = cast_rays(*sub_rays(edge / np.linalg.norm(edge), HDS7000.beam), scene, EPOCH)
    on_floor = int((hits.surface == Surface.GROOVE_FLOOR).sum())
    k = HDS7000.beam.sub_rays
    assert 0.375 * k <= on_floor <= 0.625 * k  # the footprint straddles the edge
    returns = combine(hits, reflectance_of(hits, scene), HDS7000.beam, Mixing("strongest"))
    face_range = np.linalg.norm(edge)
    want = face_range + DEPTH_M * face_range / DISTANCE_M if surface == "floor" else face_range
    assert returns.range_m[0] == pytest.approx(want, abs=5e-4)
    mean = combine(hits, reflectance_of(hits, scene), HDS7000.beam)
    assert abs(mean.range_m[0] - want) > 1e-3


# --- pose and series ------------------------------------------------------------------------


def test_a_turned_scanner_sees_the_same_panel_in_its_own_frame() -> None:
    scene = groove_scene()
    pose = (1e-4, -2e-4, 1.5e-4)
    options = ScanOptions(pose_rad=pose)
    scan, truth = simulate_scan(scene, EPOCH, step_rad=5e-3, options=options)
    to_scanner = options.world_to_scanner()
    world = scan.xyz[scan.valid] @ to_scanner  # rows: to_scanner.T @ p
    on_panel = np.abs(world[:, 1] - DISTANCE_M) < 1e-9
    on_wall = np.abs(world[:, 1] - 3.0) < 1e-9
    assert on_panel.sum() > 2000 and (on_panel | on_wall).mean() > 0.97
    np.testing.assert_allclose(truth.face_normal, to_scanner @ scene.frame.n, atol=1e-15)
    assert np.linalg.norm(truth.face_normal - scene.frame.n) > 1e-4


def test_series_grows_each_break_at_its_rate_with_fresh_noise_and_jitter() -> None:
    base = groove_scene(range_noise_m=3e-4)
    second = Groove((-0.1, 0.05), (0.1, 0.05), 0.005, 0.004)
    scene = replace(base, grooves=(*base.grooves, second))
    series = Series(3, (0.2, 0.0), jitter_pose_mrad=0.2)
    got = list(simulate_series(scene, series, variation=Variation(step_mrad=7.0), seed=5))
    times = [truth.time for _, truth in got]
    assert [t - times[0] for t in times] == [dt.timedelta(days=d) for d in range(3)]
    widths = np.array([[g.width_m for g in truth.grooves] for _, truth in got]) * 1e3
    np.testing.assert_allclose(widths[:, 0], 8.0 + 0.2 * np.arange(3), atol=1e-9)
    np.testing.assert_allclose(widths[:, 1], 5.0, atol=1e-12)
    normals = [truth.face_normal for _, truth in got]
    turns = [math.acos(min(1.0, float(n @ normals[0]))) for n in normals[1:]]
    assert all(0.0 < t <= 0.2e-3 + 1e-12 for t in turns)
    a, b = got[1][0], got[2][0]
    both = a.valid & b.valid
    assert np.mean(a.xyz[both] != b.xyz[both]) > 0.99


# --- bad values ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Section.parse("vee"), r"section 'vee' is not supported; known: rect, v"),
        (lambda: Section.parse("trapezoid,floor_share=1"), r"floor_share must be in \[0, 1\)"),
        (lambda: Section.parse("v,floor_share=0.2"), r"'v': unknown parameter.*known: none"),
        (lambda: Section.parse("jagged,seed=1.5"), r"seed must be an integer"),
        (lambda: Section.parse("asymmetric,apex=x"), r"apex must be a number, got 'x'"),
        (lambda: Section.parse("asymmetric,apex=0.95"), r"apex must be in \[-0.9, 0.9\]"),
        (lambda: Mixing.parse("peak"), r"mixing 'peak' is not supported"),
        (lambda: Mixing.parse("phasor,wavelength_mm=0"), r"wavelength_mm must be >= 1"),
        (lambda: Mixing.parse("strongest,gate_mm=-1"), r"gate_mm must be positive"),
        (lambda: IntensityTransfer.parse("gamma"), r"intensity 'gamma' is not supported"),
        (lambda: IntensityTransfer.parse("saturating,knee=0"), r"knee must be positive"),
        (lambda: IntensityTransfer.parse("linear,range_exponent=9"), r"range_exponent"),
        (lambda: Variation(roughness_mm=0.8), r"roughness_mm must be in \[0, 0.5\]"),
        (lambda: Variation(incidence_deg=50), r"incidence_deg must be in \[0, 45\]"),
        (lambda: Variation(range_m=0.3), r"range_m must be in \[0.5, 2\]"),
        (lambda: Variation(step_mrad=8), r"step_mrad must be in \[0.5, 7\]"),
        (lambda: groove_scene(interior_reflectance=0.2), r"interior_reflectance must be in"),
        (lambda: Series(3, jitter_pose_mrad=0.3), r"jitter_pose_mrad must be in \[0, 0.2\]"),
        (lambda: Series(0), r"series scans must be in"),
        (lambda: Series(2, (0.1, 0.2)).growth_for(3), r"2 values for 3 breaks"),
        (lambda: ScanOptions(pose_rad=(0.1, 0.0, 0.0)), r"small rotation"),
    ],
)
def test_bad_option_values_are_refused(make: object, message: str) -> None:
    with pytest.raises(InputError, match=message):
        make()  # type: ignore[operator]


def test_cli_scan_with_variations_and_a_series(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, truth = tmp_path / "a.ptx", tmp_path / "a.json"
    args = ["sim", "scan", "--step-mrad", "7", "--out", str(out), "--truth", str(truth)]
    extra = ["--section", "jagged,seed=2", "--intensity", "logarithmic", "--beam", "hds7000"]
    assert main([*args, *extra, "--mixing", "strongest", "--interior-reflectance", "0.5"]) == 0
    assert json.loads(truth.read_text())["grooves"][0]["shape"] == "jagged"
    series = tmp_path / "series"
    assert main(["sim", "scan", "--series", "2", "--growth-mm-per-day", "0.1",
                 "--jitter-pose-mrad", "0.1", "--out", str(series)]) == 0  # fmt: skip
    assert sorted(p.name for p in series.iterdir()) == [
        "scan_000.ptx", "scan_001.ptx", "truth_000.json", "truth_001.json",
    ]  # fmt: skip
    capsys.readouterr()
    bad = tmp_path / "bad.ptx"
    assert main(["sim", "scan", "--section", "trapezoid,floor_share=2", "--out", str(bad)]) == 2
    assert "floor_share must be in [0, 1)" in capsys.readouterr().err
    assert main(["sim", "scan", "--mixing", "phasor", "--out", str(bad)]) == 2
    assert "--mixing needs --beam hds7000" in capsys.readouterr().err
    assert main(["sim", "scan", "--jitter-pose-mrad", "0.1", "--out", str(bad)]) == 2
    assert "need --series" in capsys.readouterr().err
    assert not bad.exists()
    grown = ["--series", "3", "--growth-mm-per-day", "-4", "--out", str(tmp_path / "closed")]
    assert main(["sim", "scan", *grown]) == 2
    assert "width at" in capsys.readouterr().err
    assert not (tmp_path / "closed").exists()
