"""A break's width, depth and section from its collapsed beams: the family fit, or the
three-shape fallback where the break is too few beams wide.

Where the break is at least FAMILY_SPACINGS point spacings and RESOLVE_WIDTHS
footprint sigmas across (`family_applies`), the continuous family of
`family.py` is fitted to the binned, collapsed beams: the width is the fitted
mouth, the depth the fitted deepest point, the width's uncertainty its spread
under the misfit's profile over the width (every member of the family the beams
cannot tell from the best, weighted by how well it fits). Nothing
is picked from a list and the intensities are not used.

Narrower (at the card's 7 mrad step every break under 14 mm), one or two beams
fall across the break at any station: their depths show its area and its
blurred spread, not its edges, and the family is degenerate there (a blurred
narrow section and a wider shallower one fit alike to within a footprint). The
width then comes from the integral of depth across (which no blur changes)
over the depth and fill factor of the best of three sections (`section.py`),
as before; the result says so (`BreakSection.method` "three-shape").

Not here: which beams are the break's and how they are collapsed (`profile.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackwatch.daemon.measure.breaks import BreakSection
from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.daemon.measure.family import FamilyFit, FamilyStart, fit_family, shape_label
from crackwatch.daemon.measure.section import RESOLVE_WIDTHS
from crackwatch.drivers.arrays import FloatArray

# Point spacings across a break from which its edges are sampled by more than two
# beams at every station, and the family's fit resolves them.
FAMILY_SPACINGS = 2.0


def family_applies(width_m: float, sigma_m: float, spacing_m: float) -> bool:
    """Whether a break `width_m` wide is measured by the family: at least
    FAMILY_SPACINGS spacings and RESOLVE_WIDTHS footprint sigmas `sigma_m` across."""
    return width_m >= max(FAMILY_SPACINGS * spacing_m, RESOLVE_WIDTHS * sigma_m)


@dataclass(frozen=True)
class FamilyWidth:
    """What the family fit gives the break.

    Attributes:
        fit: the fitted section.
        width_m, depth_m: the mouth width and the depth of the collapsed section.
        label: a word for its fill factor (`family.shape_label`).
        section: the result's description of it.
        blur_ratio: the fitted blur over the nominal footprint, None at its upper bound
            (where it says nothing of the beam; at the lower one the beam is sharp).
    """

    fit: FamilyFit
    width_m: float
    depth_m: float
    label: str
    section: BreakSection
    blur_ratio: float | None


def family_width(collapsed: CrossSection, start: FamilyStart, sigma0_m: float) -> FamilyWidth:
    """Fit the family to the `collapsed` section (each beam's offset and depth over
    its station's local width and depth factors, whose median is 1: the section of
    the break's median width); `sigma0_m` the nominal footprint's sigma."""
    fit = fit_family(collapsed, start)
    shape = fit.shape
    section = BreakSection(
        method="family",
        left_m=shape.left_m,
        right_m=shape.right_m,
        deepest_m=shape.deepest_m,
        depth_m=shape.depth_m,
        exponent=shape.exponent,
        exponent_right=shape.right_exponent,
        wall_share=shape.wall_share,
        fill=shape.fill,
        blur_m=fit.sigma_m,
        width_interval_m=fit.width_interval_m,
    )
    return FamilyWidth(
        fit=fit,
        width_m=shape.width_m,
        depth_m=shape.depth_m,
        label=shape_label(shape.fill),
        section=section,
        blur_ratio=None if fit.sigma_at_upper_bound else fit.sigma_m / sigma0_m,
    )


def fallback_section(shape: str, fill: float, depth_m: float, blur_m: float) -> BreakSection:
    """The result's description of a three-shape fit, marked as the fallback."""
    return BreakSection(
        method="three-shape",
        left_m=float("nan"),
        right_m=float("nan"),
        deepest_m=float("nan"),
        depth_m=depth_m,
        exponent=float("nan"),
        exponent_right=float("nan"),
        wall_share=float("nan"),
        fill=fill,
        blur_m=blur_m,
        width_interval_m=(float("nan"), float("nan")),
        note=f"fewer than {FAMILY_SPACINGS:g} point spacings or {RESOLVE_WIDTHS:g} "
        f"footprint sigmas across: width from the depth integral and the best of "
        f"three sections ({shape})",
    )


def scaled_profile(width_m: float, width_scale: FloatArray) -> FloatArray:
    """The width at each station: the section's width times the station's local width
    over the median (never negative)."""
    return np.maximum(width_m * width_scale / np.median(width_scale), 0.0)
