"""Surface texture of the wooden panel: roughness (a height field) and grain-like reflectance.

Roughness is a sum of a few plane waves with random directions, wavelengths spread around a
correlation length and random phases, drawn from the scene's texture seed and scaled to a
given RMS height. It is smooth and analytic, so the ray caster can intersect it exactly and
get its slope for the incidence angle. Grain is a reflectance modulation: wavy stripes
running along the panel's width, like the annual rings on a sawn board.

Not modelled: roughness with a measured spectrum, knots, moisture, colour, subsurface
scattering of the laser into the wood (which biases real ranges on wood slightly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray

# Few waves keep the height field cheap to evaluate on millions of sub-rays (its cosines
# are most of the cost of a scan); four already look random at the scale of a footprint.
ROUGHNESS_WAVES = 4


@dataclass(frozen=True, eq=False)
class Roughness:
    """Height of the face above its nominal plane (toward the scanner), metres.

    h(a, b) = sum_k amplitude_k cos(wavevector_k . (a, b) + phase_k).
    """

    amplitude_m: FloatArray
    wavevector_per_m: FloatArray
    phase_rad: FloatArray

    @property
    def bound_m(self) -> float:
        """An upper bound of |h| anywhere."""
        return float(np.abs(self.amplitude_m).sum())

    @property
    def curvature_bound_per_m(self) -> float:
        """An upper bound of |second derivative| of h along any unit direction."""
        k2 = np.einsum("ij,ij->i", self.wavevector_per_m, self.wavevector_per_m)
        return float(np.abs(self.amplitude_m) @ k2)

    def _phase(self, ab: FloatArray) -> FloatArray:
        # (waves, n), one contiguous row per wave, by broadcasting rather than a matrix
        # product: BLAS threads on an inner dimension of 2 cost more than they bring.
        k = self.wavevector_per_m
        return (
            np.multiply.outer(k[:, 0], ab[:, 0])
            + np.multiply.outer(k[:, 1], ab[:, 1])
            + self.phase_rad[:, None]
        )

    def height_m(self, ab: FloatArray) -> FloatArray:
        """h at face points (n, 2)."""
        return (self.amplitude_m[:, None] * np.cos(self._phase(ab))).sum(axis=0)

    def height_and_gradient(self, ab: FloatArray) -> tuple[FloatArray, FloatArray]:
        """h (n,) and its gradient (n, 2) at face points (n, 2)."""
        phase = self._phase(ab)
        slope = -(self.amplitude_m[:, None] * np.sin(phase))
        k = self.wavevector_per_m
        gradient = np.stack(
            [(k[:, 0, None] * slope).sum(axis=0), (k[:, 1, None] * slope).sum(axis=0)], -1
        )
        return (self.amplitude_m[:, None] * np.cos(phase)).sum(axis=0), gradient


def make_roughness(rms_m: float, length_m: float, seed: int) -> Roughness | None:
    """Roughness of RMS height `rms_m` and correlation length about `length_m`; None for 0."""
    if rms_m == 0.0:
        return None
    rng = np.random.default_rng([seed % 2**64, 0x52])
    # Wavelengths log-uniform over [0.5, 2] x length give a band-limited, isotropic texture.
    wavelength = length_m * np.exp(rng.uniform(math.log(0.5), math.log(2.0), ROUGHNESS_WAVES))
    angle = rng.uniform(0.0, math.pi, ROUGHNESS_WAVES)
    k = (2 * math.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    # Each cosine carries variance amp^2 / 2; equal amplitudes sum to rms^2.
    amplitude = np.full(ROUGHNESS_WAVES, rms_m * math.sqrt(2.0 / ROUGHNESS_WAVES))
    phase = rng.uniform(0.0, 2 * math.pi, ROUGHNESS_WAVES)
    return Roughness(amplitude_m=amplitude, wavevector_per_m=k, phase_rad=phase)


def grain_reflectance(
    ab: FloatArray, base: float, contrast: float, period_m: float, seed: int
) -> FloatArray:
    """Reflectance (n,) of wood at face points (n, 2): `base` modulated by +-`contrast`
    (relative) in wavy stripes `period_m` apart running along a, clipped to [0, 1]."""
    if contrast == 0.0:
        return np.full(ab.shape[0], base)
    rng = np.random.default_rng([seed % 2**64, 0x47])
    p1, p2 = rng.uniform(0.0, 2 * math.pi, 2)
    # The stripes wander across by about a period over a few tens of periods along a.
    wander = period_m * (
        0.8 * np.sin(2 * math.pi * ab[:, 0] / (17 * period_m) + p1)
        + 0.5 * np.sin(2 * math.pi * ab[:, 0] / (7.3 * period_m) + p2)
    )
    stripes = np.sin(2 * math.pi * (ab[:, 1] + wander) / period_m)
    return np.clip(base * (1.0 + contrast * stripes), 0.0, 1.0)
