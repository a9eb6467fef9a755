"""Range mixing: how a beam's sub-ray returns become the one range and power it reports.

A footprint that straddles surfaces at different ranges returns a mix; what the
instrument reports depends on how it measures range. Three kinds, `Mixing.kind`:

- `mean`: the power-weighted mean range, the power the sum (an idealised detector that
  integrates the whole return; the simulator's model from the start).
- `phasor`: a phase-based scanner (the HDS 7000 is one). The detector sums the sub-rays'
  modulated signals, each of amplitude P_i and phase 4 pi r_i / lambda (the round trip at
  the modulation wavelength lambda), so the beam's phase is that of the complex sum
  S = sum P_i exp(i 4 pi r_i / lambda), its range lambda / (4 pi) arg S and its power |S|.
  The coarse tones of a real instrument resolve the ambiguity of lambda / 2: the phase is
  unwrapped about the power-weighted mean range. Default lambda = 0.6 m, a 500 MHz fine
  tone, the order of the finest modulation of phase-based terrestrial scanners; over a
  crack's few millimetres of range the phases differ by a few hundredths of a turn, so
  this is close to `mean` inside a crack, and far from it across a panel edge onto the
  wall behind (metres apart). A shorter `wavelength_mm` makes the nonlinearity bite
  sooner. Two equal returns a quarter wavelength apart in range (half a wavelength of
  round trip) cancel: no return.
- `strongest`: a pulsed scanner that reports the strongest echo. The sub-ray ranges are
  split into echoes where consecutive ranges (sorted) lie more than `gate_mm` apart (the
  pulse's range resolution, default 2 mm); the echo with the most power wins, its range
  the power-weighted mean of its sub-rays and its power theirs.

Inputs are per beam and sub-ray arrays (n, k); no ray casting, no noise here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.spec import build, format_spec

MIXING_KINDS = ("mean", "phasor", "strongest")
MIXING_PARAMETERS: dict[str, tuple[str, ...]] = {
    "phasor": ("wavelength_mm",),
    "strongest": ("gate_mm",),
}


@dataclass(frozen=True)
class Mixing:
    """How sub-ray returns mix into one (see the module docstring)."""

    kind: str = "mean"
    wavelength_mm: float = 600.0
    gate_mm: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in MIXING_KINDS:
            raise InputError(
                f"mixing {self.kind!r} is not supported; known: {', '.join(MIXING_KINDS)}"
            )
        if not (math.isfinite(self.wavelength_mm) and self.wavelength_mm >= 1.0):
            raise InputError(f"mixing wavelength_mm must be >= 1, got {self.wavelength_mm}")
        if not (math.isfinite(self.gate_mm) and self.gate_mm > 0.0):
            raise InputError(f"mixing gate_mm must be positive, got {self.gate_mm}")

    @classmethod
    def parse(cls, text: str) -> Mixing:
        """A mixing from `KIND` or `KIND,key=value,...`."""
        return build(cls, text, "mixing", MIXING_KINDS, MIXING_PARAMETERS)

    @property
    def spec(self) -> str:
        keys = MIXING_PARAMETERS.get(self.kind, ())
        return format_spec(self.kind, {k: getattr(self, k) for k in keys})

    def mix(self, range_m: FloatArray, power: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Range (n,) and power (n,) of beams from sub-ray ranges and powers (n, k);
        sub-rays without a return have power 0 (their range is ignored). Beams that
        return nothing get NaN and 0."""
        r = np.where(power > 0.0, range_m, 0.0)
        total = power.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(total > 0.0, (power * r).sum(axis=1) / total, np.nan)
        if self.kind == "mean":
            return mean, total
        if self.kind == "phasor":
            return _phasor(r, power, mean, self.wavelength_mm * 1e-3)
        return _strongest(r, power, self.gate_mm * 1e-3)


def _phasor(
    r: FloatArray, power: FloatArray, mean: FloatArray, wavelength_m: float
) -> tuple[FloatArray, FloatArray]:
    centre = np.where(np.isfinite(mean), mean, 0.0)
    k = 4.0 * math.pi / wavelength_m
    phase = k * (r - centre[:, None])
    total = (power * np.exp(1j * phase)).sum(axis=1)
    amplitude = np.abs(total)
    # Cancellation to rounding is no signal: the receiver sees no modulation.
    amplitude = np.where(amplitude > 1e-12 * power.sum(axis=1), amplitude, 0.0)
    range_m = np.where(amplitude > 0.0, centre + np.angle(total) / k, np.nan)
    return range_m, amplitude


def _strongest(r: FloatArray, power: FloatArray, gate_m: float) -> tuple[FloatArray, FloatArray]:
    n, k = r.shape
    returned = power > 0.0
    # Sub-rays without a return sort last and never join an echo.
    order = np.argsort(np.where(returned, r, np.inf), axis=1, kind="stable")
    rs = np.take_along_axis(r, order, 1)
    ps = np.take_along_axis(power, order, 1)
    gap = np.diff(rs, axis=1) > gate_m
    label = np.concatenate([np.zeros((n, 1), dtype=np.intp), np.cumsum(gap, axis=1)], axis=1)
    flat = (np.arange(n)[:, None] * k + label).ravel()
    echo_power = np.bincount(flat, weights=ps.ravel(), minlength=n * k).reshape(n, k)
    echo_range = np.bincount(flat, weights=(ps * rs).ravel(), minlength=n * k).reshape(n, k)
    best = np.argmax(echo_power, axis=1)
    rows = np.arange(n)
    best_power = echo_power[rows, best]
    with np.errstate(invalid="ignore", divide="ignore"):
        range_m = np.where(best_power > 0.0, echo_range[rows, best] / best_power, np.nan)
    return range_m, best_power
