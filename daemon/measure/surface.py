"""A smooth height field over the reference plane: the face of a bowed, cupped, twisted
or bulging panel.

Timber bows and cups, masonry bulges: a plane leaves such a face metres of residual
noise-free curvature, and a break's depth below the plane is then its depth plus the
bow. The height field h(u, v) is a polynomial of total degree at most MAX_DEGREE in
the plane's coordinates, fitted by least squares to the face's points (the caller
passes only the inliers: breaks excluded), on coordinates scaled to [-1, 1] over the
face so that the fit is well conditioned at any size. Outside the fitted extent the
field is held at its edge value (clamped coordinates): a background far behind the
panel must not meet an extrapolated polynomial.

What it does not model: a surface that is not a height field over one plane (a column
seen round more than a few tens of degrees, a corner), or curvature finer than the
degree allows (a local dent reads as depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray

MAX_DEGREE = 4


def exponents(degree: int) -> tuple[tuple[int, int], ...]:
    """(i, j) powers of u^i v^j with 1 <= i + j <= degree (no constant: the plane has it)."""
    return tuple((i, t - i) for t in range(1, degree + 1) for i in range(t, -1, -1))


@dataclass(frozen=True)
class HeightField:
    """h(u, v) = sum c_k x^i_k y^j_k + c_0, x = (u - centre_u) / half_u (clamped to [-1, 1]).

    Attributes:
        degree: total degree of the polynomial.
        coefficients: (k + 1,) constant first, then one per `exponents(degree)`, metres.
        centre_m: (2,) centre of the fitted extent in plane coordinates (u, v), metres.
        half_m: (2,) half extent of the fitted face, metres.
    """

    degree: int
    coefficients: FloatArray
    centre_m: FloatArray
    half_m: FloatArray

    def _scaled(self, uv: FloatArray) -> FloatArray:
        return np.clip((uv - self.centre_m) / self.half_m, -1.0, 1.0)

    def value(self, uv: FloatArray) -> FloatArray:
        """(n,) height above the plane (along its normal, into the panel) at (n, 2) uv."""
        return _design(self._scaled(uv), self.degree) @ self.coefficients

    def gradient(self, uv: FloatArray) -> FloatArray:
        """(n, 2) dh/du, dh/dv at (n, 2) uv; zero outside the fitted extent."""
        xy = self._scaled(uv)
        inside = np.abs((uv - self.centre_m) / self.half_m) < 1.0
        out = np.zeros_like(xy)
        for k, (i, j) in enumerate(exponents(self.degree), start=1):
            c = self.coefficients[k]
            if i:
                out[:, 0] += c * i * xy[:, 0] ** (i - 1) * xy[:, 1] ** j
            if j:
                out[:, 1] += c * j * xy[:, 0] ** i * xy[:, 1] ** (j - 1)
        return np.where(inside, out / self.half_m, 0.0)

    def amplitude_m(self, uv: FloatArray) -> float:
        """Largest |h| over (n, 2) points: how far the face departs from its plane."""
        return float(np.max(np.abs(self.value(uv)))) if len(uv) else 0.0


def _design(xy: FloatArray, degree: int) -> FloatArray:
    columns = [np.ones(len(xy))]
    columns += [xy[:, 0] ** i * xy[:, 1] ** j for i, j in exponents(degree)]
    return np.column_stack(columns)


def fit_height_field(uv: FloatArray, height_m: FloatArray, degree: int) -> HeightField:
    """Least-squares height field of total `degree` through (n, 2) `uv` and (n,) heights."""
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-9)
    design = _design(np.clip((uv - centre) / half, -1.0, 1.0), degree)
    coefficients, *_ = np.linalg.lstsq(design, height_m, rcond=None)
    return HeightField(degree=degree, coefficients=coefficients, centre_m=centre, half_m=half)
