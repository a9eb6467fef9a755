"""The reference surface follows a bowed or twisted face: the height field against slow
oracles, the plane kept where the face is flat, and breaks found on a bowed panel."""

from __future__ import annotations

import numpy as np
import pytest

from crackwatch.daemon.measure.analysis import detect_panel
from crackwatch.daemon.measure.reference import fit_reference_plane
from crackwatch.daemon.measure.surface import exponents, fit_height_field
from crackwatch.daemon.pipeline import analyze
from crackwatch.sim.bowed import BowedPanel, bowed_panel_scan


def slow_value(field, uv: np.ndarray) -> np.ndarray:
    """The polynomial term by term, point by point: the oracle of HeightField.value."""
    out = []
    for u, v in uv:
        x = min(max((u - field.centre_m[0]) / field.half_m[0], -1.0), 1.0)
        y = min(max((v - field.centre_m[1]) / field.half_m[1], -1.0), 1.0)
        total = field.coefficients[0]
        for c, (i, j) in zip(field.coefficients[1:], exponents(field.degree), strict=True):
            total += c * x**i * y**j
        out.append(total)
    return np.array(out)


def test_height_field_matches_its_oracles():
    rng = np.random.default_rng(3)
    uv = rng.uniform(-0.2, 0.2, size=(400, 2))
    height = 0.01 * uv[:, 0] ** 2 - 0.02 * uv[:, 0] * uv[:, 1] + 0.003 * uv[:, 1] ** 3
    field = fit_height_field(uv, height, 4)
    probe = rng.uniform(-0.19, 0.19, size=(50, 2))
    assert field.value(probe) == pytest.approx(slow_value(field, probe), abs=1e-12)
    assert field.value(uv) == pytest.approx(height, abs=1e-9)
    step = 1e-6
    for axis in (0, 1):
        shift = np.zeros(2)
        shift[axis] = step
        numeric = (field.value(probe + shift) - field.value(probe - shift)) / (2 * step)
        assert field.gradient(probe)[:, axis] == pytest.approx(numeric, abs=1e-7)
    # Held at its edge outside the fitted extent: no extrapolated polynomial.
    outside = np.array([[5.0, 0.0], [-5.0, 3.0]])
    edge = np.array([[uv[:, 0].max(), 0.0], [uv[:, 0].min(), uv[:, 1].max()]])
    assert field.value(outside) == pytest.approx(field.value(edge))
    slope = field.gradient(outside)
    assert slope[0, 0] == 0 and not slope[1].any()


@pytest.mark.slow
def test_a_flat_face_keeps_its_plane():
    for seed in range(3):
        plane = detect_panel(bowed_panel_scan(BowedPanel(), seed=seed)).plane
        assert plane.height is None and plane.describe() == {"surface": "plane"}


@pytest.mark.parametrize(("sag_m", "twist_m"), [(0.006, 0.0), (0.02, 0.0), (0.0, 0.004)])
def test_a_bowed_or_twisted_face_gets_a_surface_and_its_true_noise(sag_m, twist_m):
    scan = bowed_panel_scan(BowedPanel(sag_m, twist_m))
    plane = fit_reference_plane(scan.points)
    assert plane.height is not None
    assert plane.noise_sigma_m == pytest.approx(0.3e-3, rel=0.1)
    # Off the groove every beam's depth is the noise alone.
    x, z = scan.points[:, 0], scan.points[:, 2]
    face = np.abs(x - 0.05 - z * np.tan(0.35)) > 0.012
    depth = plane.depth(scan.points[face])
    assert np.std(depth) == pytest.approx(0.3e-3, rel=0.1)
    assert abs(np.mean(depth)) < 0.05e-3


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sag_m", "twist_m"), [(0.0, 0.0), (0.006, 0.0), (0.02, 0.0), (0.0, 0.004)]
)
def test_breaks_on_a_bowed_panel_are_found_and_measured(sag_m, twist_m):
    result = analyze(bowed_panel_scan(BowedPanel(sag_m, twist_m), step_rad=1e-3, seed=1))
    breaks = result.measurement.breaks
    assert len(breaks) == 1
    (b,) = breaks
    assert b.depth_m == pytest.approx(0.004, abs=0.2e-3)
    assert b.length_m == pytest.approx(0.2 / np.cos(0.35), abs=0.01)
    assert float(np.median(b.width_profile_m)) == pytest.approx(0.005, abs=0.4e-3)
    # The centreline follows the groove, on the face's (bowed) mouth.
    x, y, z = b.centerline_m.T
    assert np.abs(x - 0.05 - z * np.tan(0.35)).max() < 1.5e-3
    face_y = 1.0 + sag_m * (1 - (2 * x / 0.5) ** 2) + twist_m * (2 * x / 0.5) * (2 * z / 0.2)
    assert np.abs(y - face_y).max() < 0.5e-3
