"""Range noise and dropouts of the simulated HDS 7000, as functions of the returned power.

The range sigma falls with the square root of the returned power (shot-noise limited
ranging): sigma = scene sigma x sqrt(reference power / power). With power proportional to
reflectance x cos(incidence) / range^2, sigma grows linearly with range and falls with
intensity; the scene's sigma holds for the reference return (wood of reflectance 0.8
seen face-on at the reference range of 1 m). A return is lost with probability
exp(-(power / dropout power)^2): never on wood at a few metres, often for grazing or
dark, far targets.

Not modelled: range-dependent bias, cyclic phase errors, angular jitter of the mirror,
noise correlated between neighbouring beams, saturation of the receiver.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import FloatArray
from crackwatch.sim.optics import BeamProfile


def range_sigma_m(power: npt.ArrayLike, scene_sigma_m: float, beam: BeamProfile) -> FloatArray:
    """Range sigma (metres) of returns of `power` (> 0)."""
    p = np.asarray(power, dtype=np.float64)
    return scene_sigma_m * np.sqrt(beam.noise_reference_power / p)


def dropout_probability(power: npt.ArrayLike, beam: BeamProfile) -> FloatArray:
    """Probability that a return of `power` is lost."""
    p = np.asarray(power, dtype=np.float64)
    return np.exp(-((p / beam.dropout_power) ** 2))
