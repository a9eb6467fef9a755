"""Intensity transfer: the number a scan's intensity column holds for a returned power.

Real scanners report an uncalibrated, nonlinear, range-dependent intensity. The
simulator's returned power P is 1 for a fully reflecting target seen face-on at the
reference range (1 m); `IntensityTransfer` maps it to the intensity column, in [0, 1]:

- `linear`: I = clip(gain P, 0, 1) (gain 1: the simulator's model from the start).
- `saturating`: I = min(1, P / knee): linear up to the `knee` power and clipped above,
  a receiver that saturates on bright returns (default knee 0.5, below the power of the
  default wood seen face-on at 1 m, so the face clips and only dark returns vary).
- `logarithmic`: I = clip(1 + log10(P) / decades, 0, 1): a compressed scale spanning
  `decades` decades of power below full scale (default 3).

Every kind reads P x (range / 1 m)^`range_exponent` instead of P (default 0): with 2
the instrument compensates the inverse-square fall of power with range, with 1 it does
so half way, negative exponents dim far returns further; such range dependence is how
real intensities differ between setups. The ideal single-ray beam's power has no range
fall (reflectance x cos incidence), so there the exponent alone sets the range
dependence.

Only the intensity column changes: the range noise and the dropouts follow the power.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.spec import build, format_spec

INTENSITY_KINDS = ("linear", "saturating", "logarithmic")
INTENSITY_PARAMETERS: dict[str, tuple[str, ...]] = {
    "linear": ("gain", "range_exponent"),
    "saturating": ("knee", "range_exponent"),
    "logarithmic": ("decades", "range_exponent"),
}


@dataclass(frozen=True)
class IntensityTransfer:
    """The intensity column as a function of returned power and range."""

    kind: str = "linear"
    gain: float = 1.0
    knee: float = 0.5
    decades: float = 3.0
    range_exponent: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in INTENSITY_KINDS:
            raise InputError(
                f"intensity {self.kind!r} is not supported; known: {', '.join(INTENSITY_KINDS)}"
            )
        for name in ("gain", "knee", "decades"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"intensity {self.kind!r}: {name} must be positive, got {value}")
        if not (math.isfinite(self.range_exponent) and abs(self.range_exponent) <= 4.0):
            raise InputError(
                f"intensity {self.kind!r}: range_exponent must be in [-4, 4], got "
                f"{self.range_exponent}"
            )

    @classmethod
    def parse(cls, text: str) -> IntensityTransfer:
        """A transfer from `KIND` or `KIND,key=value,...`."""
        return build(cls, text, "intensity", INTENSITY_KINDS, INTENSITY_PARAMETERS)

    @property
    def spec(self) -> str:
        keys = INTENSITY_PARAMETERS[self.kind]
        default = IntensityTransfer(self.kind)
        changed = {k: getattr(self, k) for k in keys if getattr(self, k) != getattr(default, k)}
        return format_spec(self.kind, changed)

    def __call__(self, power: FloatArray, range_m: FloatArray) -> FloatArray:
        """Intensity (n,) of returns of `power` (n,) at `range_m` (n,); 0 where no power."""
        p = np.asarray(power, dtype=np.float64)
        if self.range_exponent != 0.0:
            r = np.where(np.isfinite(range_m) & (range_m > 0.0), range_m, 1.0)
            p = p * r**self.range_exponent
        if self.kind == "linear":
            out = self.gain * p
        elif self.kind == "saturating":
            out = p / self.knee
        else:
            with np.errstate(divide="ignore"):
                out = 1.0 + np.log10(np.where(p > 0.0, p, 1e-300)) / self.decades
        return np.clip(np.where(p > 0.0, out, 0.0), 0.0, 1.0)
