"""Beam optics of the simulated HDS 7000: a Gaussian beam sampled by sub-rays, and mixing.

The beam's footprint (1/e^2 intensity diameter) is `footprint_m` at `footprint_range_m`
and grows linearly with range by the full-angle `divergence_rad` (the design card and the
paper: 3.5 mm at 0.1 m, 0.3 mrad). Each beam is sampled by `sub_rays` straight sub-rays of
equal energy on a fixed sunflower pattern whose radii follow the Gaussian's radial
distribution (rescaled so the pattern's second moment is exactly the Gaussian's); a
sub-ray starts at its offset in the exit aperture and leaves with the divergence, so its
offset from the beam axis is that of the footprint at every range. `combine` turns the
sub-rays' hits into one return per beam: the power of each sub-ray is its energy share x
reflectance x |cos incidence| x (reference range / range)^2 (a Lambertian target), the
beam's range and power come from its sub-rays' by the range mixing of
`crackwatch.sim.mixing` (power-weighted mean by default, or a phase-based scanner's
phasor sum, or the strongest echo), and the beam is a mixed pixel when its returning
sub-rays hit more than one surface (the face, one break, the panel's side, the
background). Inside a break the wood reflects the scene's `interior_reflectance` times
what the face does.

Not modelled: speckle, multiple returns reported together, near-field optics of the
receiver, polarisation, a sub-ray pattern that turns with the mirror.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.mixing import Mixing
from crackwatch.sim.raycast import Hits, Surface
from crackwatch.sim.scene import Scene

_GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))
# Identity codes of `combine`: surfaces keep their code, break k becomes this + k.
_BREAK_IDENTITY = 16


@dataclass(frozen=True)
class BeamProfile:
    """The beam and receiver of the instrument (defaults: the HDS 7000 of the card).

    Attributes:
        footprint_m: 1/e^2 diameter of the footprint at `footprint_range_m`.
        footprint_range_m: where `footprint_m` holds.
        divergence_rad: full-angle divergence; the diameter grows by this times range.
        sub_rays: sub-rays per beam. 64 by default: the smallest count whose footprint,
            projected across a break of any direction, has the Gaussian's standard
            deviation to within 5 % (16: -10 % to +9 %; 64: +-3 %; docs/simulator.md).
        reference_range_m: range at which a normal, fully reflecting target returns
            power 1 (the intensity scale; the PTX intensity is this power, clipped to 1).
        noise_reference_power: power at which the range sigma is the scene's sigma.
        dropout_power: power at which a return is lost with probability 1/e.
    """

    footprint_m: float = 3.5e-3
    footprint_range_m: float = 0.1
    divergence_rad: float = 0.3e-3
    sub_rays: int = 64
    reference_range_m: float = 1.0
    noise_reference_power: float = 0.8
    dropout_power: float = 0.005

    def __post_init__(self) -> None:
        for name in (
            "footprint_m",
            "footprint_range_m",
            "reference_range_m",
            "noise_reference_power",
            "dropout_power",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"beam {name} must be positive, got {value}")
        if not (math.isfinite(self.divergence_rad) and self.divergence_rad >= 0.0):
            raise InputError(f"beam divergence_rad must be >= 0, got {self.divergence_rad}")
        if self.aperture_m <= 0.0:
            raise InputError("beam footprint shrinks to nothing before the scanner")
        if (
            isinstance(self.sub_rays, bool)
            or not isinstance(self.sub_rays, int)
            or self.sub_rays < 1
        ):
            raise InputError(f"beam sub_rays must be a positive integer, got {self.sub_rays}")

    @property
    def aperture_m(self) -> float:
        """The footprint diameter extrapolated back to the scanner's origin."""
        return self.footprint_m - self.divergence_rad * self.footprint_range_m

    def diameter_at(self, range_m: npt.ArrayLike) -> FloatArray:
        """1/e^2 footprint diameter at `range_m`."""
        return self.aperture_m + self.divergence_rad * np.asarray(range_m, dtype=np.float64)

    def pattern(self) -> FloatArray:
        """(sub_rays, 2) sub-ray offsets in units of the Gaussian's sigma (D / 4).

        Equal-energy rings: radius k is the Gaussian's radial quantile at (k + 1/2) / n,
        turned by the golden angle; rescaled so the mean squared radius is 2, the
        second moment of a 2D unit Gaussian.
        """
        n = self.sub_rays
        k = np.arange(n)
        radius = np.sqrt(-2.0 * np.log1p(-(k + 0.5) / n))
        radius *= math.sqrt(2.0 / np.mean(radius**2))
        angle = k * _GOLDEN_ANGLE_RAD
        return np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)


def transverse_basis(directions: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit vectors across each beam (n, 3): horizontal (azimuth) and elevation."""
    horizontal = np.hypot(directions[:, 0], directions[:, 1])
    e_az = np.stack([directions[:, 1], -directions[:, 0], np.zeros(len(directions))], -1)
    e_az /= horizontal[:, None]
    e_el = np.cross(e_az, directions)
    return e_az, e_el


def sub_rays(directions: FloatArray, beam: BeamProfile) -> tuple[FloatArray, FloatArray]:
    """Origins and unit directions (n * sub_rays, 3) of the sub-rays of beams along unit
    `directions` (n, 3), beam-major (the sub-rays of beam i are rows i*k .. i*k + k-1)."""
    q = beam.pattern()
    e_az, e_el = transverse_basis(directions)
    offset = e_az[:, None, :] * q[None, :, 0, None] + e_el[:, None, :] * q[None, :, 1, None]
    origins = (beam.aperture_m / 4.0) * offset
    spread = directions[:, None, :] + (beam.divergence_rad / 4.0) * offset
    spread /= np.linalg.norm(spread, axis=-1, keepdims=True)
    return origins.reshape(-1, 3), spread.reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class BeamReturns:
    """Per-beam results of `combine`.

    Attributes:
        range_m: (n,) the mixed range, NaN where no sub-ray returned (or a phasor sum
            cancelled).
        power: (n,) received power of that return (reference target at the reference
            range = 1).
        mixed: (n,) the returning sub-rays hit more than one surface.
        spread_m: (n,) max - min range over returning sub-rays (0 when unmixed and flat).
    """

    range_m: FloatArray
    power: FloatArray
    mixed: BoolArray
    spread_m: FloatArray


def combine(
    hits: Hits, reflectance: FloatArray, beam: BeamProfile, mixing: Mixing | None = None
) -> BeamReturns:
    """Mix the sub-ray `hits` (beam-major, `beam.sub_rays` per beam) into beam returns by
    `mixing` (None: the power-weighted mean)."""
    k = beam.sub_rays
    r = hits.range_m.reshape(-1, k)
    returned = np.isfinite(r)
    safe_r = np.where(returned, r, 1.0)
    power = np.where(
        returned,
        reflectance.reshape(-1, k)
        * hits.cos_incidence.reshape(-1, k)
        * (beam.reference_range_m / safe_r) ** 2
        / k,
        0.0,
    )
    returned &= power > 0.0
    range_m, total = (mixing or Mixing()).mix(safe_r, power)
    identity = np.where(
        hits.groove >= 0, _BREAK_IDENTITY + hits.groove.astype(np.int32), hits.surface
    ).reshape(-1, k)
    big = np.iinfo(np.int32).max
    mixed = np.where(returned, identity, big).min(1) != np.where(returned, identity, -1).max(1)
    mixed &= returned.any(axis=1)
    spread = np.where(returned, safe_r, -np.inf).max(1) - np.where(returned, safe_r, np.inf).min(1)
    spread = np.where(np.isfinite(spread), spread, 0.0)
    return BeamReturns(range_m=range_m, power=total, mixed=mixed, spread_m=spread)


def reflectance_of(hits: Hits, scene: Scene) -> FloatArray:
    """Reflectance (n,) of each hit: the wood's with its grain (times the interior factor
    inside a break), or the wall's; 0 for none."""
    out = np.zeros(hits.range_m.shape[0])
    panel = np.flatnonzero(np.isfinite(hits.face_ab_m[:, 0]))
    out[panel] = scene.wood_reflectance_at(hits.face_ab_m[panel])
    if scene.interior_reflectance != 1.0:
        out[hits.groove >= 0] *= scene.interior_reflectance
    out[hits.surface == Surface.BACKGROUND] = scene.background_reflectance
    return out
