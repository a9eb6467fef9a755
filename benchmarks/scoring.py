"""Score a measurement against ground truth: the buffer method for linear features.

Wiedemann's buffer method compares an extracted centreline network with a
reference one. With both densified to short steps and a buffer distance b:

- completeness = matched reference length / reference length,
- correctness = matched extracted length / extracted length,
- quality = matched extracted length / (extracted length + unmatched reference length),

where a piece of one network is matched when it lies within b of the other.
Each true break is also paired with the extracted break that covers most of
it. Its width error is the extracted break's median width minus the true
median width over the stretch of the true break that the extracted one covers
(within b), so a piece of a break is judged against the width where it lies;
its depth error is the extracted depth minus the true median depth; the
profile error is the median absolute difference along the extracted profile.

Works on the JSON documents only (the result of `analyze` and a truth in the
simulator's format, or any truth converted to it), so it judges any producer of
either. The measurement daemon does not use it; benchmarks and tests do.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError

BUFFER_M = 0.005
# Densification step: far below the buffer, so the matched lengths are exact
# to a fraction of a millimetre.
STEP_M = 0.0002


@dataclass(frozen=True)
class BreakScore:
    """One true break paired with its extracted break (None where none covers it)."""

    truth_index: int
    extracted_id: str | None
    true_width_mm: float
    width_error_mm: float | None
    profile_abs_error_mm: float | None
    true_depth_mm: float
    depth_error_mm: float | None
    covered_width_mm: float | None = None
    width_sigma_mm: float | None = None
    shape: str | None = None


@dataclass(frozen=True)
class Score:
    completeness: float
    correctness: float
    quality: float
    reference_length_m: float
    extracted_length_m: float
    breaks: tuple[BreakScore, ...]


def densify(polyline: FloatArray, step_m: float = STEP_M) -> tuple[FloatArray, FloatArray]:
    """Points every ~step along a (k, 3) polyline and the length each stands for."""
    polyline = np.asarray(polyline, dtype=np.float64)
    if len(polyline) == 1:
        return polyline, np.zeros(1)
    seg = np.diff(polyline, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    n_per = np.maximum(1, np.ceil(seg_len / step_m).astype(int))
    seg_index = np.repeat(np.arange(len(seg)), n_per)
    offsets = np.arange(n_per.sum()) - np.repeat(np.cumsum(n_per) - n_per, n_per)
    t = (offsets + 0.5) / n_per[seg_index]
    points = polyline[seg_index] + t[:, None] * seg[seg_index]
    return points, (seg_len / n_per)[seg_index]


def _truth_breaks(truth: Mapping[str, Any]) -> list[dict[str, Any]]:
    items = truth.get("breaks", truth.get("grooves"))
    if not isinstance(items, list):
        raise InputError("truth JSON has no 'breaks' or 'grooves' list")
    out = []
    for i, g in enumerate(items):
        if "centerline_m" in g:
            line = np.asarray(g["centerline_m"], dtype=np.float64)
        elif "start_m" in g and "end_m" in g:
            line = np.asarray([g["start_m"], g["end_m"]], dtype=np.float64)
        else:
            raise InputError(f"truth break {i}: no 'centerline_m' nor 'start_m'/'end_m'")
        if "width_profile_m" in g:
            widths = np.asarray(g["width_profile_m"], dtype=np.float64)
        else:
            widths = np.full(len(line), float(g["width_m"]))
        if "depth_profile_m" in g:
            depths = np.asarray(g["depth_profile_m"], dtype=np.float64)
        else:
            depths = np.full(len(line), float(g["depth_m"]))
        out.append({"line": line, "widths": widths, "depths": depths})
    return out


def _along(line: FloatArray, values: FloatArray, points: FloatArray) -> FloatArray:
    """The polyline's per-vertex `values` interpolated at the points nearest to `points`."""
    dense, _ = densify(line)
    chain = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    dense_chain = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    _, nearest = cKDTree(dense).query(points)
    scale = chain[-1] / dense_chain[-1] if dense_chain[-1] > 0 else 0.0
    return np.interp(dense_chain[nearest] * scale, chain, values)


def _weighted_median(values: FloatArray, weights: FloatArray) -> float:
    """The median of `values`, each standing for its `weights` (lengths)."""
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, cumulative[-1] / 2.0)])


def score(result: Mapping[str, Any], truth: Mapping[str, Any], buffer_m: float = BUFFER_M) -> Score:
    """Score the result JSON of `analyze` against a truth JSON."""
    reference = _truth_breaks(truth)
    extracted = [
        (b["id"], np.asarray(b["centerline"], dtype=np.float64), b) for b in result["breaks"]
    ]
    ref_dense = [densify(r["line"]) for r in reference]
    ext_dense = [densify(line) for _, line, _ in extracted if len(line)]
    ref_pts = np.vstack([p for p, _ in ref_dense]) if ref_dense else np.zeros((0, 3))
    ref_w = np.concatenate([w for _, w in ref_dense]) if ref_dense else np.zeros(0)
    ext_pts = np.vstack([p for p, _ in ext_dense]) if ext_dense else np.zeros((0, 3))
    ext_w = np.concatenate([w for _, w in ext_dense]) if ext_dense else np.zeros(0)

    def within(points: FloatArray, other: FloatArray) -> npt.NDArray[np.bool_]:
        if len(other) == 0 or len(points) == 0:
            return np.zeros(len(points), dtype=bool)
        return cKDTree(other).query(points, distance_upper_bound=buffer_m)[0] <= buffer_m

    ref_matched = within(ref_pts, ext_pts)
    ext_matched = within(ext_pts, ref_pts)
    ref_len, ext_len = float(ref_w.sum()), float(ext_w.sum())
    matched_ref = float(ref_w[ref_matched].sum())
    matched_ext = float(ext_w[ext_matched].sum())
    unmatched_ref = ref_len - matched_ref
    denominator = ext_len + unmatched_ref

    scores = []
    for i, (r, (r_pts, r_len)) in enumerate(zip(reference, ref_dense, strict=True)):
        best, cover, best_mask = None, 0, None
        for bid, line, doc in extracted:
            mask = within(r_pts, densify(line)[0]) if len(line) else np.zeros(len(r_pts), bool)
            if int(mask.sum()) > cover:
                best, cover, best_mask = (bid, line, doc), int(mask.sum()), mask
        true_w = float(np.median(r["widths"]))
        true_d = float(np.median(r["depths"]))
        if best is None or best_mask is None:
            scores.append(BreakScore(i, None, true_w * 1e3, None, None, true_d * 1e3, None))
            continue
        bid, line, doc = best
        profile = np.asarray(doc["width_mm"]["profile_mm"], dtype=np.float64)
        true_along = _along(r["line"], r["widths"], line) * 1e3
        covered_w = 1e3 * _weighted_median(
            _along(r["line"], r["widths"], r_pts[best_mask]), r_len[best_mask]
        )
        sigma = doc["width_mm"].get("sigma")
        scores.append(
            BreakScore(
                truth_index=i,
                extracted_id=bid,
                true_width_mm=true_w * 1e3,
                width_error_mm=float(doc["width_mm"]["median"]) - covered_w,
                profile_abs_error_mm=float(np.median(np.abs(profile - true_along))),
                true_depth_mm=true_d * 1e3,
                depth_error_mm=float(doc["depth_mm"]) - true_d * 1e3,
                covered_width_mm=covered_w,
                width_sigma_mm=None if sigma is None else float(sigma),
                shape=doc.get("shape"),
            )
        )
    return Score(
        completeness=matched_ref / ref_len if ref_len > 0 else 1.0,
        correctness=matched_ext / ext_len if ext_len > 0 else 1.0,
        quality=matched_ext / denominator if denominator > 0 else 1.0,
        reference_length_m=ref_len,
        extracted_length_m=ext_len,
        breaks=tuple(scores),
    )


def summarize(scores: Sequence[Score]) -> dict[str, float]:
    """Length-weighted completeness/correctness/quality and median errors over many scans."""
    ref = sum(s.reference_length_m for s in scores)
    ext = sum(s.extracted_length_m for s in scores)
    matched_ref = sum(s.completeness * s.reference_length_m for s in scores)
    matched_ext = sum(s.correctness * s.extracted_length_m for s in scores)
    widths = [b.width_error_mm for s in scores for b in s.breaks if b.width_error_mm is not None]
    depths = [b.depth_error_mm for s in scores for b in s.breaks if b.depth_error_mm is not None]
    return {
        "completeness": matched_ref / ref if ref else 1.0,
        "correctness": matched_ext / ext if ext else 1.0,
        "quality": matched_ext / (ext + ref - matched_ref) if (ext + ref - matched_ref) else 1.0,
        "median_abs_width_error_mm": float(np.median(np.abs(widths))) if widths else float("nan"),
        "median_abs_depth_error_mm": float(np.median(np.abs(depths))) if depths else float("nan"),
    }
