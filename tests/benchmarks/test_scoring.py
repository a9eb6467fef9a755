"""The accuracy scorer (buffer method): widths judged over the stretch a break covers."""

from __future__ import annotations

import numpy as np
import pytest

from scoring import score


def _truth() -> dict[str, object]:
    """One 0.2 m break along x whose width grows linearly from 2 to 6 mm."""
    x = np.linspace(0.0, 0.2, 201)
    line = np.column_stack([x, np.full_like(x, 1.0), np.zeros_like(x)])
    widths = 0.002 + 0.004 * x / 0.2
    return {
        "grooves": [
            {
                "centerline_m": line.tolist(),
                "width_profile_m": widths.tolist(),
                "depth_profile_m": np.full_like(x, 0.004).tolist(),
            }
        ]
    }


def _result(x0: float, x1: float, width_mm: float, sigma_mm: float = 0.1) -> dict[str, object]:
    x = np.linspace(x0, x1, 30)
    line = np.column_stack([x, np.full_like(x, 1.0), np.zeros_like(x)])
    return {
        "breaks": [
            {
                "id": "B1",
                "centerline": line.tolist(),
                "width_mm": {
                    "median": width_mm,
                    "sigma": sigma_mm,
                    "profile_mm": np.full(30, width_mm).tolist(),
                },
                "depth_mm": 4.1,
                "shape": "rect",
            }
        ]
    }


def test_width_error_is_against_the_true_width_where_the_break_lies() -> None:
    # The piece covers x in [0, 0.1] (and the buffer's 5 mm beyond): true widths 2-4.1 mm.
    got = score(_result(0.0, 0.1, 3.05), _truth()).breaks[0]
    # Densified points within 5 mm of the piece: x up to 0.105, median x 0.0525.
    covered = 2.0 + 4.0 * 0.0525 / 0.2
    assert got.covered_width_mm == pytest.approx(covered, abs=0.01)
    assert got.width_error_mm == pytest.approx(3.05 - covered, abs=0.01)
    assert got.true_width_mm == pytest.approx(4.0, abs=0.01)  # the whole break's median
    assert got.width_sigma_mm == 0.1 and got.shape == "rect"
    assert got.depth_error_mm == pytest.approx(0.1)


def test_a_break_covered_end_to_end_is_judged_against_its_median() -> None:
    got = score(_result(0.0, 0.2, 4.0), _truth()).breaks[0]
    assert got.width_error_mm == pytest.approx(0.0, abs=0.01)


def test_a_missed_break_has_no_width_error() -> None:
    far = _result(0.0, 0.2, 4.0)
    moved = np.asarray(far["breaks"][0]["centerline"])  # type: ignore[index]
    moved[:, 2] += 0.05
    far["breaks"][0]["centerline"] = moved.tolist()  # type: ignore[index]
    got = score(far, _truth())
    assert got.breaks[0].width_error_mm is None and got.completeness == 0.0
