"""Cross-sections of the simulator's breaks: the depth across a break as a share of its depth.

A section maps the signed offset x across the centreline, in half-widths (-1 at the
right mouth edge, +1 at the left one, "left" being the tangent turned by +90 degrees in
the face plane), and the arc length s along the break to a depth fraction in [0, 1]; it
is 0 outside |x| <= 1, so every kind has its mouth exactly at the break's width. Kinds:

- `rect`: vertical walls, flat floor (1 everywhere inside).
- `v`: two planes meeting at the centreline, 1 - |x|.
- `rounded`: a half ellipse of the width and the depth, sqrt(1 - x^2).
- `semi-elliptical`: vertical walls from the mouth down to `wall_share` of the depth,
  then a half-elliptical floor across the whole width: w + (1 - w) sqrt(1 - x^2)
  (`rounded` is the case w = 0).
- `trapezoid`: a flat floor over `floor_share` of the width and plane walls,
  min(1, (1 - |x|) / (1 - f)) (f = 0 is the V).
- `asymmetric`: the deepest point at x = `apex` (off centre), walls 1 - q^p with q the
  offset from the apex scaled to 1 at each mouth edge, exponent `power_left` on the left
  side and `power_right` on the right: different steepness on each side.
- `jagged`: a trapezoid (floor share `floor_share`) whose depth is modulated by
  1 + `amplitude` n(x, s), n a seeded sum of three waves across and along the break
  (wavelengths 2-8 mm along), clipped at the full depth: irregular walls and floor,
  fixed by `seed` (the scene, not the noise). The mouth stays at |x| = 1 because the
  modulation multiplies a depth that vanishes there.

`Section` is the validated choice, built from a spec string (`trapezoid,floor_share=0.3`,
see `crackwatch.sim.spec`); `depth_fraction` evaluates any mix of sections at once for
the ray caster. No ray casting and no geometry of the centreline here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray, IntArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.spec import build, format_spec

SECTION_KINDS = ("rect", "v", "rounded", "semi-elliptical", "trapezoid", "asymmetric", "jagged")
# The parameters each kind accepts (the rest keep their defaults and do nothing).
SECTION_PARAMETERS: dict[str, tuple[str, ...]] = {
    "semi-elliptical": ("wall_share",),
    "trapezoid": ("floor_share",),
    "asymmetric": ("apex", "power_left", "power_right"),
    "jagged": ("floor_share", "amplitude", "seed"),
}
# Columns of `Section.coefficients`: three parameters, then the jagged waves' three
# cross frequencies (cycles per half-width), three along wavenumbers (rad/m), three phases.
N_COEFFICIENTS = 12
_JAG_WAVES = 3
_JAG_ALONG_M = (2e-3, 8e-3)
_JAG_ACROSS = (0.7, 2.0)


@dataclass(frozen=True)
class Section:
    """A break's cross-section: its kind and the parameters that kind uses."""

    kind: str = "rect"
    wall_share: float = 0.4
    floor_share: float = 0.4
    apex: float = 0.4
    power_left: float = 1.0
    power_right: float = 2.5
    amplitude: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in SECTION_KINDS:
            raise InputError(
                f"section {self.kind!r} is not supported; known: {', '.join(SECTION_KINDS)}"
            )
        _check(self, "wall_share", 0.0, 1.0, "[0, 1)")
        _check(self, "floor_share", 0.0, 1.0, "[0, 1)")
        if not (math.isfinite(self.apex) and -0.9 <= self.apex <= 0.9):
            raise InputError(f"section {self.kind!r}: apex must be in [-0.9, 0.9], got {self.apex}")
        for name in ("power_left", "power_right"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.5 <= value <= 8.0):
                raise InputError(f"section {self.kind!r}: {name} must be in [0.5, 8], got {value}")
        if not (math.isfinite(self.amplitude) and 0.0 <= self.amplitude <= 0.8):
            raise InputError(
                f"section {self.kind!r}: amplitude must be in [0, 0.8], got {self.amplitude}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"section {self.kind!r}: seed must be an integer >= 0")

    @classmethod
    def parse(cls, text: str, what: str = "section") -> Section:
        """A section from `KIND` or `KIND,key=value,...`; errors start with `what`."""
        return build(cls, text, what, SECTION_KINDS, SECTION_PARAMETERS)

    @property
    def code(self) -> int:
        return SECTION_KINDS.index(self.kind)

    @property
    def parameters(self) -> dict[str, float]:
        """The parameters this kind uses, by name."""
        values = asdict(self)
        return {k: values[k] for k in SECTION_PARAMETERS.get(self.kind, ())}

    @property
    def spec(self) -> str:
        return format_spec(self.kind, self.parameters)

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, **self.parameters}

    def coefficients(self) -> tuple[float, ...]:
        """The `N_COEFFICIENTS` numbers `depth_fraction` reads for this section."""
        first = {
            "semi-elliptical": (self.wall_share, 0.0, 0.0),
            "trapezoid": (self.floor_share, 0.0, 0.0),
            "asymmetric": (self.apex, self.power_left, self.power_right),
            "jagged": (self.floor_share, self.amplitude, 0.0),
        }.get(self.kind, (0.0, 0.0, 0.0))
        waves = np.zeros(3 * _JAG_WAVES)
        if self.kind == "jagged":
            rng = np.random.default_rng([self.seed, 0x5EC7])
            waves[:_JAG_WAVES] = rng.uniform(*_JAG_ACROSS, _JAG_WAVES)
            wavelength_m = rng.uniform(*_JAG_ALONG_M, _JAG_WAVES)
            waves[_JAG_WAVES : 2 * _JAG_WAVES] = 2 * math.pi / wavelength_m
            waves[2 * _JAG_WAVES :] = rng.uniform(0.0, 2 * math.pi, _JAG_WAVES)
        return (*first, *waves.tolist())

    def fraction(self, x: FloatArray, s_m: FloatArray | float = 0.0) -> FloatArray:
        """Depth fraction at offsets `x` (half-widths) and arc lengths `s_m` (metres)."""
        x = np.asarray(x, dtype=np.float64)
        s = np.broadcast_to(np.asarray(s_m, dtype=np.float64), x.shape)
        coef = np.broadcast_to(np.array(self.coefficients()), (*x.shape, N_COEFFICIENTS))
        return depth_fraction(np.full(x.shape, self.code), coef, x, s)


def _check(section: Section, name: str, low: float, high: float, text: str) -> None:
    value = getattr(section, name)
    if not (math.isfinite(value) and low <= value < high):
        raise InputError(f"section {section.kind!r}: {name} must be in {text}, got {value}")


def depth_fraction(code: IntArray, coef: FloatArray, x: FloatArray, s_m: FloatArray) -> FloatArray:
    """Depth fraction (...) of sections given by `code` (...) and `coefficients` rows
    (..., N_COEFFICIENTS) at signed offsets `x` (half-widths) and arc lengths `s_m`."""
    ax = np.abs(x)
    inside = ax <= 1.0
    out = np.zeros(x.shape)
    ellipse = np.sqrt(np.maximum(1.0 - x * x, 0.0))
    kinds = {name: code == i for i, name in enumerate(SECTION_KINDS)}
    out = np.where(kinds["rect"], 1.0, out)
    out = np.where(kinds["v"], 1.0 - ax, out)
    out = np.where(kinds["rounded"], ellipse, out)
    p0, p1, p2 = coef[..., 0], coef[..., 1], coef[..., 2]
    out = np.where(kinds["semi-elliptical"], p0 + (1.0 - p0) * ellipse, out)
    trapezoid = np.minimum(1.0, (1.0 - ax) / (1.0 - p0))
    out = np.where(kinds["trapezoid"], trapezoid, out)
    if kinds["asymmetric"].any():
        left = x >= p0
        q = np.where(left, (x - p0) / (1.0 - p0), (p0 - x) / (1.0 + p0))
        q = np.clip(q, 0.0, 1.0)
        out = np.where(kinds["asymmetric"], 1.0 - q ** np.where(left, p1, p2), out)
    if kinds["jagged"].any():
        n = np.zeros(x.shape)
        for k in range(_JAG_WAVES):
            across = coef[..., 3 + k]
            along = coef[..., 3 + _JAG_WAVES + k]
            phase = coef[..., 3 + 2 * _JAG_WAVES + k]
            n += np.sin(math.pi * across * x + along * s_m + phase)
        jag = np.minimum(1.0, trapezoid * (1.0 + p1 * n / _JAG_WAVES))
        out = np.where(kinds["jagged"], jag, out)
    return np.where(inside, np.clip(out, 0.0, 1.0), 0.0)


def section_of(shape: str | Section, what: str = "section") -> Section:
    """A `Section` from a spec string or a `Section`."""
    if isinstance(shape, Section):
        return shape
    return Section.parse(shape, what)
