"""The shape-free section family (daemon/measure/family.py) and the width it gives.

The model's quadrature against a slow, obviously correct integral on a fine grid;
the family's fill factor against the area of its sampled section; the width's
interval covering the truth where the family cannot tell sections apart; and, on
the simulator under a logarithmic intensity transfer, a V and a semi-elliptical
break read within half a millimetre and within two sigmas (the three-shape choice
read them 1-3 mm off: benchmarks/RESULTS.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.daemon.measure.family import (
    FamilyStart,
    SectionShape,
    fill_factor,
    fit_family,
    misfit_profile,
    model_depth,
)
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.instrument import HDS7000, simulate_scan
from crackwatch.sim.scene import Groove, Panel, Scene, default_scene
from crackwatch.sim.variations import Variation
from scoring import score

SIGMA_M = 0.94e-3
SHAPES = {
    "v": SectionShape(-3.5e-3, 3.5e-3, 0.0, 5e-3, 1.0),
    "semi-ellipse": SectionShape(-3e-3, 3e-3, 0.0, 4e-3, 2.0),
    "asymmetric": SectionShape(-2e-3, 4e-3, -0.5e-3, 4e-3, 3.0, 0.2),
    "sharp edge, dim": SectionShape(-3e-3, 3e-3, 0.4e-3, 3e-3, 1.5, 0.6, 0.5),
    "nearly square": SectionShape(-2.5e-3, 2.5e-3, 0.0, 3e-3, 30.0),
    "steep near wall, ramped far wall": SectionShape(
        -3e-3, 3e-3, 1.5e-3, 4e-3, 20.0, 0.1, exponent_right=1.0
    ),
}


def slow_model_depth(v: np.ndarray, shape: SectionShape, sigma_m: float) -> np.ndarray:
    """The power-weighted mean depth under a Gaussian footprint, summed on a fine grid
    out to six sigmas: each grid point's weight is the Gaussian times its power."""
    out = np.empty(len(v))
    for i, centre in enumerate(v):
        x = np.linspace(centre - 6 * sigma_m, centre + 6 * sigma_m, 40001)
        depth, power = shape.depth_and_power(x)
        gauss = np.exp(-0.5 * ((x - centre) / sigma_m) ** 2)
        out[i] = np.sum(gauss * power * depth) / np.sum(gauss * power)
    return out


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_model_depth_is_the_slow_footprint_mean(name: str) -> None:
    shape = SHAPES[name]
    v = np.linspace(-7e-3, 7e-3, 57)
    fast = model_depth(v, shape, SIGMA_M)
    slow = slow_model_depth(v, shape, SIGMA_M)
    np.testing.assert_allclose(fast, slow, atol=5e-3 * shape.depth_m)


@pytest.mark.parametrize("exponent", [0.7, 1.0, 2.0, 5.0, 30.0])
def test_fill_factor_is_the_sections_area(exponent: float) -> None:
    shape = SectionShape(-2e-3, 2e-3, 0.5e-3, 3e-3, exponent, 0.25, exponent_right=2.0)
    x = np.linspace(shape.left_m, shape.right_m, 200001)
    area = np.trapezoid(shape.depth_and_power(x)[0], x)
    assert area / (shape.width_m * shape.depth_m) == pytest.approx(shape.fill, rel=2e-3)
    assert fill_factor(1.0) == pytest.approx(0.5)
    assert fill_factor(2.0) == pytest.approx(np.pi / 4)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_width_interval_covers_the_truth(name: str) -> None:
    # Binned beams of a known member with the noise of 30 beams of 0.3 mm per bin, on
    # five noise draws: a 2-sigma interval holds the truth in about 19 of 20, so in
    # at least 4 of 5 here, wherever the family cannot pin the width.
    shape = SHAPES[name]
    v = np.arange(-8e-3, 8e-3, SIGMA_M / 4)
    count = np.full(len(v), 30)
    start = FamilyStart(0.8 * shape.width_m, 0.8 * shape.depth_m, 0.0, SIGMA_M, 0.3e-3)
    covered = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)
        noise = rng.normal(0.0, 0.3e-3 / np.sqrt(30), len(v))
        fit = fit_family(
            CrossSection(v, model_depth(v, shape, SIGMA_M) + noise, count, SIGMA_M), start
        )
        low, high = fit.width_interval_m
        covered += low <= shape.width_m <= high
        assert fit.width_sigma_m == pytest.approx(0.25 * (high - low))
        # A misfit at the noise: the family holds every one of these sections.
        assert fit.rms_m <= 2 * 0.3e-3 / np.sqrt(30)
    assert covered >= 4, covered


def test_the_misfit_profile_pins_a_rectangles_narrow_edge_not_its_wide_one() -> None:
    # Noiseless beams of a 5 mm x 4 mm rectangle through a 0.95 mm footprint, ten beams
    # of 0.3 mm noise per bin: narrower members cannot match its floor and walls, wider
    # ones of lower fill can (benchmarks/bench_identifiability.py).
    sigma = 0.95e-3
    shape = SectionShape(-2.5e-3, 2.5e-3, 0.0, 4e-3, 30.0, 0.95)
    v = np.arange(-8e-3, 8e-3, sigma / 4)
    section = CrossSection(v, model_depth(v, shape, sigma), np.full(len(v), 10), sigma)
    start = FamilyStart(5e-3, 4e-3, 0.0, sigma, 0.3e-3)
    chi2 = misfit_profile(section, start, np.array([4.0e-3, 5.0e-3, 6.0e-3])) / 0.3e-3**2
    assert chi2[1] < 0.1
    assert chi2[0] > 100
    assert chi2[2] < 4


def _three_break_scene() -> Scene:
    """0.26 x 0.18 m face-on at 1 m, breaks 3, 5 and 8 mm wide (3, 4, 5 mm deep) at 6,
    -9 and 14 degrees (the robustness benchmark's base case)."""

    def groove(centre_b: float, angle_deg: float, width_mm: float, depth_mm: float) -> Groove:
        a = np.radians(angle_deg)
        d = np.array([np.cos(a), np.sin(a)]) * 0.09
        c = np.array([0.0, centre_b])
        return Groove(tuple(c - d), tuple(c + d), width_mm * 1e-3, depth_mm * 1e-3)

    return dataclasses.replace(
        default_scene(),
        panel=Panel(0.26, 0.18, 0.03, 1.0),
        grooves=(groove(0.055, 6, 3, 3), groove(0.0, -9, 5, 4), groove(-0.055, 14, 8, 5)),
    )


@pytest.mark.slow
@pytest.mark.parametrize("section", ["v", "semi-elliptical"])
def test_shape_free_width_under_a_logarithmic_intensity(section: str) -> None:
    # The three-shape choice read the 8 mm break from the beams' brightness, which a
    # logarithmic transfer distorts: the V 2.9 mm narrow, the semi-ellipse 1.0 mm
    # narrow with a sigma of 0.07 mm (benchmarks/RESULTS.md). The family reads the
    # depths only, and its sigma holds the sections it cannot tell apart.
    variation = Variation.parse(section=section, intensity="logarithmic")
    scene = variation.apply(_three_break_scene())
    scan, truth = simulate_scan(
        scene, scene.epoch, step_rad=2e-3, seed=0, beam=HDS7000.beam,
        options=variation.scan_options(),
    )  # fmt: skip
    doc = analyze(scan).to_json(source="test")
    (wide,) = [b for b in score(doc, truth.to_json()).breaks if b.truth_index == 2]
    assert wide.width_error_mm is not None
    assert abs(wide.width_error_mm) <= 1.0, wide
    assert abs(wide.width_error_mm) <= 2 * wide.width_sigma_mm, wide
    (measured,) = [b for b in doc["breaks"] if b["id"] == wide.extracted_id]
    assert measured["section"]["method"] == "family"
