"""The width change between two binned cross-sections (measure/change.py).

Synthetic beams across a blurred section (rect, V, semi-elliptical), with fresh
noise in each scan and a known change: the estimate is within its sigma, its
sigma covers the error, a section that does not change reads no change, and
the fit is the least-squares minimum of a slow, loop-by-loop objective.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import erf

from crackwatch.daemon.measure.change import STRETCH_PRIOR, WallFit, section_change, width_change
from crackwatch.daemon.measure.crosssection import BINS_PER_SIGMA, PARTS, collapse

SIGMA_M = 0.9e-3
DEPTH_M = 4e-3
NOISE_M = 0.3e-3
SHAPES = ("rect", "v", "semi")


def section_depth(shape: str, x: np.ndarray, width_m: float) -> np.ndarray:
    """The unblurred depth at offsets `x` of a section `width_m` wide at the mouth."""
    q = np.clip(np.abs(x) / (width_m / 2), 0.0, 1.0)
    inside = np.abs(x) < width_m / 2
    if shape == "rect":
        return np.where(inside, DEPTH_M, 0.0)
    if shape == "v":
        return np.where(inside, DEPTH_M * (1 - q), 0.0)
    return np.where(inside, DEPTH_M * np.sqrt(1 - q**2), 0.0)


def blurred(shape: str, x: np.ndarray, width_m: float, grow: str, change_m: float) -> np.ndarray:
    """The section blurred by a Gaussian footprint, after a change of its width:
    stretched (the floor fixed, the walls turning) or opened (both halves moved out)."""
    fine = np.linspace(-15e-3, 15e-3, 6001)
    step = fine[1] - fine[0]
    if grow == "stretch":
        depth = section_depth(shape, fine, width_m + change_m)
    else:
        half = change_m / 2
        inner = np.abs(fine) <= half
        moved = section_depth(shape, np.abs(fine) - half, width_m)
        depth = np.where(inner, section_depth(shape, np.zeros(1), width_m)[0], moved)
    kernel = np.exp(-0.5 * (np.arange(-900, 901) * step / SIGMA_M) ** 2)
    smooth = np.convolve(depth, kernel / kernel.sum(), mode="same")
    return np.interp(x, fine, smooth)


def scan_section(rng, shape, width_m, change=("stretch", 0.0), n=3000, centre_m=0.0):
    """n noisy beams across a blurred section, collapsed; `change` is (how it grows,
    by how much in metres)."""
    grow, change_m = change
    reach = width_m / 2 + 3 * SIGMA_M + 2e-3
    x = rng.uniform(-reach, reach, n)
    along = rng.uniform(0.0, 0.2, n)
    depth = blurred(shape, x - centre_m, width_m, grow, change_m) + rng.normal(0, NOISE_M, n)
    return collapse(x, depth, SIGMA_M, reach, along)


# The share of a 0.5 mm change of a 5 mm section (footprint sigma 0.9 mm) that the
# estimator reads, at least and at most, over fresh scans. Opening (both halves
# parting) reads whole; widening by scale with the floor fixed turns the walls,
# which the footprint's blur hides in part: a V reads about 0.6 of it, a
# semi-ellipse about 0.8 (docs/history.md).
READ_SHARE = {
    ("rect", "stretch"): (0.9, 1.1),
    ("rect", "open"): (0.9, 1.1),
    ("semi", "open"): (0.85, 1.1),
    ("v", "open"): (0.75, 1.1),
    ("semi", "stretch"): (0.7, 1.0),
    ("v", "stretch"): (0.5, 0.8),
}


@pytest.mark.parametrize(("shape", "grow"), sorted(READ_SHARE))
def test_stretched_and_opened_sections_read_their_change(shape: str, grow: str) -> None:
    rng = np.random.default_rng(7)
    width = 5e-3
    low, high = READ_SHARE[(shape, grow)]
    for change in (0.0, 0.5e-3):
        found = []
        for _ in range(5):
            reference = scan_section(rng, shape, width)
            current = scan_section(rng, shape, width, (grow, change), centre_m=0.1e-3)
            measured = width_change(reference, current, width)
            assert measured is not None and measured.sigma_m < 0.1e-3
            found.append(measured.change_m)
        mean = float(np.mean(found))
        if change == 0.0:
            assert abs(mean) < 0.04e-3, found
        else:
            assert low * change <= mean <= high * change, found


def test_sigma_covers_the_error() -> None:
    # Fresh noise, shapes and changes (breaks that open): >= 90 % of the errors within
    # 2 sigma. Of a V widening by scale the change reads short (READ_SHARE), beyond
    # what its sigma covers.
    rng = np.random.default_rng(11)
    errors, sigmas = [], []
    for trial in range(24):
        shape = SHAPES[trial % 3]
        width = rng.uniform(3e-3, 6e-3)
        change = rng.uniform(0.0, 0.4e-3)
        reference = scan_section(rng, shape, width, n=2000)
        current = scan_section(rng, shape, width, ("open", change), n=2000)
        found = width_change(reference, current, width)
        assert found is not None
        errors.append(found.change_m - change)
        sigmas.append(found.sigma_m)
    within = np.abs(np.array(errors)) <= 2 * np.array(sigmas)
    assert within.mean() >= 0.9, (np.round(np.array(errors) * 1e3, 3), np.array(sigmas) * 1e3)


def test_a_shifted_centre_is_no_change() -> None:
    # The whole section moving across (a centreline placed differently) moves one edge
    # out and the other in: the sum does not see it.
    rng = np.random.default_rng(3)
    reference = scan_section(rng, "v", 4e-3)
    current = scan_section(rng, "v", 4e-3, centre_m=0.4e-3)
    found = width_change(reference, current, 4e-3)
    assert found is not None
    assert found.left.shift_m == pytest.approx(-0.4e-3, abs=0.12e-3)
    assert found.right.shift_m == pytest.approx(0.4e-3, abs=0.12e-3)
    assert abs(found.change_m) < max(3 * found.sigma_m, 0.1e-3)


def test_too_few_bins_is_no_change() -> None:
    rng = np.random.default_rng(5)
    reference = scan_section(rng, "rect", 4e-3)
    empty = collapse(np.array([0.0, 1e-4]), np.array([1e-3, 1e-3]), SIGMA_M, 1e-2)
    assert width_change(reference, empty, 4e-3) is None


def test_parts_too_sparse_to_compare_is_no_change() -> None:
    # A coarse step: the whole section compares (its bins gathered from the whole
    # break), but no piece of it holds enough beams on its walls. The scatter along the
    # break is then unknown, and the whole fit's sigma alone would claim a precision
    # the beams do not have.
    rng = np.random.default_rng(8)
    reference = scan_section(rng, "rect", 5e-3)
    dense = scan_section(rng, "rect", 5e-3, n=3000)
    assert width_change(reference, dense, 5e-3) is not None
    sparse = scan_section(rng, "rect", 5e-3, n=36)
    assert len(sparse.parts) == PARTS
    assert section_change(reference, sparse, 5e-3) is not None
    assert sum(section_change(reference, p, 5e-3) is not None for p in sparse.parts) < 2
    assert width_change(reference, sparse, 5e-3) is None


def test_collapse_bins_like_a_loop() -> None:
    rng = np.random.default_rng(2)
    x = rng.uniform(-6e-3, 6e-3, 500)
    depth = rng.normal(1e-3, 1e-4, 500)
    found = collapse(x, depth, SIGMA_M, 5e-3, rng.uniform(0, 1, 500))
    bin_m = SIGMA_M / BINS_PER_SIGMA
    groups: dict[int, list[int]] = {}
    for i in range(500):
        if abs(x[i]) <= 5e-3:
            groups.setdefault(round(x[i] / bin_m), []).append(i)
    keys = sorted(groups)
    assert found.count.tolist() == [len(groups[k]) for k in keys]
    np.testing.assert_allclose(found.offset_m, [np.mean(x[groups[k]]) for k in keys])
    np.testing.assert_allclose(found.depth_m, [np.mean(depth[groups[k]]) for k in keys])
    assert len(found.parts) == PARTS
    assert sum(int(p.count.sum()) for p in found.parts) == int(found.count.sum())


def slow_objective(reference, current, edge_m, params, variance) -> float:
    """The fit's objective written out bin by bin, with interpolation by search."""
    total = 0.0
    for k, side in enumerate((-1.0, 1.0)):
        ref = sorted(
            (side * o, d, n)
            for o, d, n in zip(reference.offset_m, reference.depth_m, reference.count, strict=True)
            if side * o >= 0
        )
        s, b = params[2 * k], params[2 * k + 1]
        for o, d, n in zip(current.offset_m, current.depth_m, current.count, strict=True):
            y = side * o
            if y < 0:
                continue
            back = y - s - b * (y - edge_m)
            if not ref[0][0] <= back <= ref[-1][0]:
                continue
            for (y0, d0, n0), (y1, d1, n1) in itertools.pairwise(ref):
                if y0 <= back <= y1:
                    f = 0.0 if y1 == y0 else (back - y0) / (y1 - y0)
                    predicted = d0 + f * (d1 - d0)
                    n_ref = n0 + f * (n1 - n0)
                    break
            weight = n * n_ref / (n + n_ref)
            total += weight * (d - predicted - params[4]) ** 2 / variance
    prior = (params[1] ** 2 + params[3] ** 2) / STRETCH_PRIOR**2
    return total + prior


def test_fit_is_the_least_squares_minimum_of_the_slow_objective() -> None:
    rng = np.random.default_rng(9)
    width = 4.5e-3
    reference = scan_section(rng, "semi", width, n=1500)
    current = scan_section(rng, "semi", width, ("stretch", 0.3e-3), n=1500)
    found = width_change(reference, current, width)
    fit = WallFit.of(reference, current, width)
    assert found is not None and fit is not None
    params = found.parameters()
    variance = fit.variance(params)
    best = slow_objective(reference, current, width / 2, params, variance)
    assert fit.objective(params, variance) == pytest.approx(best, rel=1e-9)
    # The slow objective's own minimum, searched without derivatives from there,
    # gives the same change to a small part of its sigma.
    scale = np.array([1e-4, 1e-2, 1e-4, 1e-2, 1e-4])
    oracle = minimize(
        lambda u: slow_objective(reference, current, width / 2, u * scale, variance),
        params / scale,
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 4000},
    )
    p = oracle.x * scale
    change = p[0] / (1 - p[1]) + p[2] / (1 - p[3])
    assert oracle.fun <= best + 1e-9
    assert abs(change - found.change_m) < 0.25 * found.sigma_m
    assert best - oracle.fun < 1.0


def test_gaussian_helper_is_a_blur() -> None:
    # The test's own blur: a rectangle's blurred edge is the error function.
    x = np.array([2.5e-3 - SIGMA_M, 2.5e-3, 2.5e-3 + SIGMA_M])
    got = blurred("rect", x, 5e-3, "stretch", 0.0)
    expected = DEPTH_M * 0.5 * (1 - erf((x - 2.5e-3) / (SIGMA_M * math.sqrt(2))))
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_sections_that_do_not_overlap_are_no_change() -> None:
    # Nothing of the current section lies where the reference has bins: no step is
    # determined, and the answer is "not measured", never an exception.
    rng = np.random.default_rng(4)
    reference = scan_section(rng, "rect", 4e-3)
    x = np.concatenate([rng.uniform(30e-3, 40e-3, 400), rng.uniform(-40e-3, -30e-3, 400)])
    far = collapse(x, rng.normal(0.0, 1e-4, 800), SIGMA_M, 50e-3, rng.uniform(0, 1, 800))
    assert width_change(reference, far, 4e-3) is None
