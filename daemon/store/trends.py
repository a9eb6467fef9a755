"""Trend figures of one break's width series: growth rate and changes, with uncertainties.

- growth rate: a robust straight line of width against time: weighted least
  squares (weights 1 / sigma^2) with Huber's weights on top, so that a scan
  whose width is off by many sigmas (a measurement gone wrong) counts as if it
  were only `HUBER_K` sigmas off; the scale of the residuals is their
  median absolute deviation when that exceeds the sigmas. Its standard error
  from the weighted residuals, the 95 % confidence interval from Student's t
  with n - 2 degrees of freedom; also the rate's uncertainty propagated from
  the measurements' own sigma (which the residuals miss when a few points
  happen to line up);
- change since the first and since the previous measurement, each with the
  uncertainty sqrt(sigma_a^2 + sigma_b^2) of a difference of two independent
  measurements.

The widths given are what the store's trend reads: a break's reference width
plus each scan's change since it (history.py), so the sigmas are those of the
changes.

Plain numpy/scipy on arrays; no database, no formatting.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from crackwatch.drivers.arrays import FloatArray

CONFIDENCE = 0.95
# Huber's constant (in sigmas): 95 % efficiency on Gaussian residuals.
HUBER_K = 1.345
MAX_ITERATIONS = 50
# The residuals' scale from their median absolute deviation, for Gaussian ones.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class RateFit:
    """The least-squares growth rate of a break (mm/day) and its uncertainties.

    `rate_mm_per_day` is None for one measurement (or several at one time);
    the standard error and confidence interval need a residual, so they are
    None below three measurements.
    """

    n: int
    rate_mm_per_day: float | None
    rate_se_mm_per_day: float | None
    rate_ci95_mm_per_day: tuple[float, float] | None
    rate_sigma_mm_per_day: float | None

    def rate_uncertainty_mm_per_day(self) -> float | None:
        """The larger of the residual standard error and the propagated width uncertainty."""
        if self.rate_se_mm_per_day is None:
            return None
        return max(self.rate_se_mm_per_day, self.rate_sigma_mm_per_day or 0.0)

    def rate_lower_bound_mm_per_day(self) -> float | None:
        """The lower end of the 95 % interval, with `rate_uncertainty_mm_per_day`."""
        spread = self.rate_uncertainty_mm_per_day()
        if self.rate_mm_per_day is None or spread is None:
            return None
        return self.rate_mm_per_day - t_quantile(self.n - 2) * spread


@dataclass(frozen=True)
class Trend:
    """A break's width trend over the measurements given (mm, days).

    The rate figures are those of `RateFit`. `change_mm` is the last width
    minus the first; the `*_sigma_mm` are standard uncertainties.
    """

    n: int
    rate_mm_per_day: float | None
    rate_se_mm_per_day: float | None
    rate_ci95_mm_per_day: tuple[float, float] | None
    rate_sigma_mm_per_day: float | None
    change_mm: float
    change_sigma_mm: float
    change_since_previous_mm: float | None
    change_since_previous_sigma_mm: float | None

    def rate_fit(self) -> RateFit:
        return RateFit(
            self.n,
            self.rate_mm_per_day,
            self.rate_se_mm_per_day,
            self.rate_ci95_mm_per_day,
            self.rate_sigma_mm_per_day,
        )

    def rate_uncertainty_mm_per_day(self) -> float | None:
        """The larger of the residual standard error and the propagated width uncertainty."""
        return self.rate_fit().rate_uncertainty_mm_per_day()

    def rate_lower_bound_mm_per_day(self) -> float | None:
        """The lower end of the 95 % interval, with `rate_uncertainty_mm_per_day`."""
        return self.rate_fit().rate_lower_bound_mm_per_day()


@functools.lru_cache(maxsize=4096)
def t_quantile(dof: int, confidence: float = CONFIDENCE) -> float:
    """Two-sided Student's t factor for `dof` degrees of freedom (kept once computed: a
    page of a thousand breaks asks it a few thousand times, for a few distinct counts)."""
    return float(stats.t.ppf(0.5 + confidence / 2, dof))


def fit_trend(days: FloatArray, width_mm: FloatArray, sigma_mm: FloatArray) -> Trend:
    """The trend of one break from (n,) times in days (any origin), widths and their sigmas.

    The arrays are taken in time order (sorted here if they are not); the rate
    is `robust_rate`'s.
    """
    days = np.asarray(days, dtype=np.float64)
    width = np.asarray(width_mm, dtype=np.float64)
    sigma = np.asarray(sigma_mm, dtype=np.float64)
    n = len(days)
    if n == 0 or width.shape != (n,) or sigma.shape != (n,):
        raise ValueError(f"fit_trend needs equal non-empty (n,) arrays, got {n}, {width.shape}")
    if np.any(np.diff(days) < 0):
        order = np.argsort(days, kind="stable")
        days, width, sigma = days[order], width[order], sigma[order]

    change = float(width[-1] - width[0])
    change_sigma = math.hypot(float(sigma[-1]), float(sigma[0]))
    previous = float(width[-1] - width[-2]) if n >= 2 else None
    previous_sigma = math.hypot(float(sigma[-1]), float(sigma[-2])) if n >= 2 else None

    rate, se, ci, rate_sigma = robust_rate(days, width, sigma)
    return Trend(
        n=n,
        rate_mm_per_day=rate,
        rate_se_mm_per_day=se,
        rate_ci95_mm_per_day=ci,
        rate_sigma_mm_per_day=rate_sigma,
        change_mm=change,
        change_sigma_mm=change_sigma,
        change_since_previous_mm=previous,
        change_since_previous_sigma_mm=previous_sigma,
    )


def robust_rate(
    days: FloatArray, width_mm: FloatArray, sigma_mm: FloatArray
) -> tuple[float | None, float | None, tuple[float, float] | None, float | None]:
    """(rate, its standard error, 95 % interval, propagated sigma) of the robust line.

    None where undefined: no rate for one time, no error or interval below
    three measurements. A sigma of zero (a break's reference, whose change is
    zero by definition) stands for the median of the others.
    """
    n = len(days)
    centred = days - days.mean()
    if n < 2 or not _dot(centred, centred) > 0.0:
        return None, None, None, None
    positive = sigma_mm[sigma_mm > 0]
    floor = float(np.median(positive)) if len(positive) else 1.0
    sigma = np.where(sigma_mm > 0, sigma_mm, floor)
    base = 1.0 / sigma**2
    huber = np.ones(n)
    for _ in range(MAX_ITERATIONS):
        weight = base * huber
        rate, residual = _weighted_line(days, width_mm, weight)
        if n < 3:
            break
        z = np.abs(residual) / sigma
        scale = max(1.0, MAD_TO_SIGMA * float(np.median(np.abs(z - np.median(z)))))
        updated = np.minimum(1.0, HUBER_K * scale / np.maximum(z, 1e-12))
        if np.allclose(updated, huber, atol=1e-6):
            break
        huber = updated
    weight = base * huber
    rate, residual = _weighted_line(days, width_mm, weight)
    t_mean = _dot(weight, days) / float(weight.sum())
    sxx = _dot(weight, (days - t_mean) ** 2)
    rate_sigma = float(np.sqrt(np.sum((weight * (days - t_mean) * sigma) ** 2))) / sxx
    if n < 3:
        return rate, None, None, rate_sigma
    chi2 = _dot(weight, residual**2) / (n - 2)
    se = math.sqrt(chi2 / sxx)
    half = t_quantile(n - 2) * se
    return rate, se, (rate - half, rate + half), rate_sigma


def _dot(a: FloatArray, b: FloatArray) -> float:
    """The dot product of two (n,) arrays by numpy's own loop, not BLAS: a threaded BLAS
    spends far longer waking its threads than summing a series on a busy machine, and
    the fit calls it a few times per iteration."""
    return float(np.einsum("i,i->", a, b))


def _weighted_line(
    days: FloatArray, width_mm: FloatArray, weight: FloatArray
) -> tuple[float, FloatArray]:
    """The weighted least-squares slope and the residuals of its line."""
    total = float(weight.sum())
    t_mean = _dot(weight, days) / total
    w_mean = _dot(weight, width_mm) / total
    dt_ = days - t_mean
    rate = _dot(weight, dt_ * (width_mm - w_mean)) / _dot(weight, dt_**2)
    return rate, width_mm - w_mean - rate * dt_
