"""Trend figures of one break's width series: growth rate and changes, with uncertainties.

- growth rate: ordinary least squares of width against time, its standard
  error from the residuals, and the 95 % confidence interval from Student's t
  with n - 2 degrees of freedom; also the rate's uncertainty propagated from
  the measurements' own width_sigma (which the residuals miss when a few
  points happen to line up);
- change since the first and since the previous measurement, each with the
  uncertainty sqrt(sigma_a^2 + sigma_b^2) of a difference of two independent
  measurements.

`FitSums` holds the running sums a break's row keeps, from which the same
growth rate follows without reading its measurements again (`FitSums.rate`);
`fit_trend` on the arrays is the reference it is tested against.

Plain numpy/scipy on arrays; no database, no formatting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from crackwatch.drivers.arrays import FloatArray

CONFIDENCE = 0.95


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


@dataclass(frozen=True)
class FitSums:
    """Running sums over a break's measurements for its least-squares growth rate.

    With t in days since a fixed origin (the break's first measurement, so the
    sums stay small and cancel little), w the width and s its sigma in mm:
    n, and the sums of t, t^2, w, w^2, t*w, s^2, t*s^2, t^2*s^2. Adding a
    measurement adds its terms, in any order, so a break's row can keep them
    up to date at the cost of one measurement.
    """

    n: int = 0
    t: float = 0.0
    tt: float = 0.0
    w: float = 0.0
    ww: float = 0.0
    tw: float = 0.0
    ss: float = 0.0
    tss: float = 0.0
    tts: float = 0.0

    @classmethod
    def of(cls, days: FloatArray, width_mm: FloatArray, sigma_mm: FloatArray) -> FitSums:
        """The sums of (n,) measurements, t in days since the origin."""
        t = np.asarray(days, dtype=np.float64)
        w = np.asarray(width_mm, dtype=np.float64)
        ss = np.asarray(sigma_mm, dtype=np.float64) ** 2
        return cls(
            len(t),
            *(float(v) for v in (t.sum(), t @ t, w.sum(), w @ w, t @ w, ss.sum(), t @ ss)),
            float((t * t) @ ss),
        )

    def rate(self) -> RateFit:
        """The figures `fit_trend` gives for the same measurements (to rounding)."""
        n = self.n
        if n < 2:
            return RateFit(n, None, None, None, None)
        t_mean = self.t / n
        sxx = self.tt - self.t * t_mean
        # Rounding leaves sxx a few ulps from zero when every t is the same.
        if sxx <= 1e-12 * max(self.tt, 1.0):
            return RateFit(n, None, None, None, None)
        sxy = self.tw - self.w * t_mean
        rate = sxy / sxx
        spread_ss = self.tts - 2.0 * t_mean * self.tss + t_mean * t_mean * self.ss
        rate_sigma = math.sqrt(max(spread_ss, 0.0)) / sxx
        if n < 3:
            return RateFit(n, rate, None, None, rate_sigma)
        syy = self.ww - self.w * self.w / n
        residual = max(syy - rate * sxy, 0.0)
        se = math.sqrt(residual / (n - 2) / sxx)
        half = t_quantile(n - 2) * se
        return RateFit(n, rate, se, (rate - half, rate + half), rate_sigma)


def t_quantile(dof: int, confidence: float = CONFIDENCE) -> float:
    """Two-sided Student's t factor for `dof` degrees of freedom."""
    return float(stats.t.ppf(0.5 + confidence / 2, dof))


def fit_trend(days: FloatArray, width_mm: FloatArray, sigma_mm: FloatArray) -> Trend:
    """The trend of one break from (n,) times in days (any origin), widths and their sigmas.

    The arrays are taken in time order (sorted here if they are not).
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

    centred = days - days.mean()
    sxx = float(centred @ centred)
    rate = se = ci = rate_sigma = None
    # One measurement, or several at one instant, give no slope.
    if n >= 2 and sxx > 0.0:
        rate = float(centred @ (width - width.mean())) / sxx
        rate_sigma = float(np.sqrt(np.sum((centred * sigma) ** 2))) / sxx
        if n >= 3:
            residual = width - width.mean() - rate * centred
            se = math.sqrt(float(residual @ residual) / (n - 2) / sxx)
            half = t_quantile(n - 2) * se
            ci = (rate - half, rate + half)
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
