"""Scenes for the simulator: a wooden panel with straight grooves (breaks), in front of a wall.

A scene is plain, validated geometry: a `Panel` (a box), its `Groove`s (boxes cut into the
panel's face, widening linearly over time), an optional background wall and the range noise.
`load_scene` reads one from TOML; `default_scene` is the packaged example. The panel frame
(`PanelFrame`) maps face coordinates (a, b, depth) to the scanner frame and back.

This module does no ray casting and no I/O besides reading scene files.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import InputError

FloatArray = npt.NDArray[np.float64]

GROOVE_SHAPES = ("rect",)


@dataclass(frozen=True)
class Groove:
    """A straight break cut into the panel's face, with a rectangular cross-section.

    Attributes:
        start_m, end_m: centreline endpoints in face coordinates (a, b), metres; a along
            the panel's width, b along its height, origin at the face centre.
        width_m: width across the centreline at `epoch`.
        depth_m: depth below the face.
        width_rate_m_per_s: linear widening rate (negative closes the groove).
        shape: cross-section; only "rect" exists so far.
        epoch: when the groove has `width_m`; None means the scene's epoch, which
            `Scene` fills in.
    """

    start_m: tuple[float, float]
    end_m: tuple[float, float]
    width_m: float
    depth_m: float
    width_rate_m_per_s: float = 0.0
    shape: str = "rect"
    epoch: dt.datetime | None = None

    def __post_init__(self) -> None:
        start = _pair(self.start_m, "start_m")
        end = _pair(self.end_m, "end_m")
        object.__setattr__(self, "start_m", start)
        object.__setattr__(self, "end_m", end)
        for name in ("width_m", "depth_m", "width_rate_m_per_s"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"groove {name} must be finite, got {getattr(self, name)}")
        if self.shape not in GROOVE_SHAPES:
            raise InputError(
                f"groove shape {self.shape!r} is not supported; known: {', '.join(GROOVE_SHAPES)}"
            )
        if self.width_m <= 0.0:
            raise InputError(f"groove width_m must be positive, got {self.width_m}")
        if self.depth_m <= 0.0:
            raise InputError(f"groove depth_m must be positive, got {self.depth_m}")
        if self.length_m <= 0.0:
            raise InputError(f"groove start_m and end_m must differ, both are {start}")
        if self.epoch is not None and self.epoch.tzinfo is None:
            raise InputError("groove epoch must be timezone-aware (UTC)")

    @property
    def length_m(self) -> float:
        return math.dist(self.start_m, self.end_m)

    def width_at(self, t: dt.datetime) -> float:
        """Width at time `t` (timezone-aware), linear in time from the epoch."""
        if self.width_rate_m_per_s == 0.0:
            return self.width_m
        if self.epoch is None:
            raise InputError("groove has a width rate but no epoch; put it in a Scene")
        if t.tzinfo is None:
            raise InputError("time must be timezone-aware (UTC)")
        return self.width_m + self.width_rate_m_per_s * (t - self.epoch).total_seconds()

    def corners_m(self, width_m: float) -> FloatArray:
        """(4, 2) face coordinates of the mouth's corners for a given width."""
        start = np.array(self.start_m)
        along = (np.array(self.end_m) - start) / self.length_m
        across = np.array([-along[1], along[0]]) * (width_m / 2.0)
        end = start + along * self.length_m
        return np.array([start - across, end - across, end + across, start + across])


@dataclass(frozen=True)
class PanelFrame:
    """The panel's face frame in the scanner frame.

    Origin at the face centre; `e_a` along the width, `e_b` along the height (up), `n` the
    face normal pointing toward the scanner; (e_a, e_b, n) is right-handed. Depth is
    measured along -n, into the panel.
    """

    origin_m: FloatArray
    e_a: FloatArray
    e_b: FloatArray
    n: FloatArray

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) rows map scanner-frame vectors to (a, b, depth) components."""
        return np.stack([self.e_a, self.e_b, -self.n])

    def to_scanner(
        self, a: npt.ArrayLike, b: npt.ArrayLike, depth: npt.ArrayLike = 0.0
    ) -> FloatArray:
        """Scanner-frame points (..., 3) of panel coordinates (broadcast together)."""
        abd = np.stack(np.broadcast_arrays(*(np.asarray(v, float) for v in (a, b, depth))), -1)
        return self.origin_m + abd @ self.rotation

    def from_scanner(self, xyz: npt.ArrayLike) -> FloatArray:
        """Panel coordinates (..., 3) as (a, b, depth) of scanner-frame points (..., 3)."""
        return (np.asarray(xyz, float) - self.origin_m) @ self.rotation.T


@dataclass(frozen=True)
class Panel:
    """A rectangular panel (a box), its face toward the scanner.

    The face centre is at (center_x_m, distance_m, center_z_m). `yaw_rad` turns the panel
    about the vertical axis through the face centre; positive yaw moves its right edge
    (+a) away from the scanner, giving oblique incidence.
    """

    width_m: float
    height_m: float
    thickness_m: float
    distance_m: float
    yaw_rad: float = 0.0
    center_z_m: float = 0.0
    center_x_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_m", "height_m", "thickness_m", "distance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"panel {name} must be positive and finite, got {value}")
        for name in ("yaw_rad", "center_z_m", "center_x_m"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"panel {name} must be finite, got {getattr(self, name)}")
        if abs(self.yaw_rad) >= math.pi / 2:
            raise InputError(f"panel yaw_rad must be within ±pi/2, got {self.yaw_rad}")

    def frame(self) -> PanelFrame:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return PanelFrame(
            origin_m=np.array([self.center_x_m, self.distance_m, self.center_z_m]),
            e_a=np.array([c, s, 0.0]),
            e_b=np.array([0.0, 0.0, 1.0]),
            n=np.array([s, -c, 0.0]),
        )

    def corners_m(self) -> FloatArray:
        """(8, 3) scanner-frame corners of the panel box."""
        a, b, d = np.meshgrid(
            [-self.width_m / 2, self.width_m / 2],
            [-self.height_m / 2, self.height_m / 2],
            [0.0, self.thickness_m],
            indexing="ij",
        )
        return self.frame().to_scanner(a.ravel(), b.ravel(), d.ravel())


@dataclass(frozen=True)
class Scene:
    """A panel with grooves, a background wall at y = background_distance_m (None: no
    return where the panel is missed), the time origin of groove growth, and the
    Gaussian range noise (sigma along the beam, metres).

    Grooves without an epoch of their own get this one when the scene is built; a later
    `dataclasses.replace(scene, epoch=...)` therefore leaves the grooves' epochs alone.
    """

    panel: Panel
    grooves: tuple[Groove, ...]
    background_distance_m: float | None
    epoch: dt.datetime
    range_noise_m: float = 0.0003
    frame: PanelFrame = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.epoch.tzinfo is None:
            raise InputError("scene epoch must be timezone-aware (UTC)")
        object.__setattr__(self, "epoch", self.epoch.astimezone(dt.UTC))
        grooves = tuple(
            g if g.epoch is not None else replace(g, epoch=self.epoch) for g in self.grooves
        )
        object.__setattr__(self, "grooves", grooves)
        object.__setattr__(self, "frame", self.panel.frame())
        if not (math.isfinite(self.range_noise_m) and self.range_noise_m >= 0.0):
            raise InputError(f"range_noise_m must be >= 0, got {self.range_noise_m}")
        if float(self.frame.origin_m @ self.frame.n) >= 0.0:
            raise InputError("the scanner must be in front of the panel's face")
        if self.background_distance_m is not None:
            far_y = float(self.panel.corners_m()[:, 1].max())
            if not self.background_distance_m > far_y:
                raise InputError(
                    f"background_distance_m {self.background_distance_m} must be beyond the "
                    f"panel (its farthest corner is at y = {far_y:.4f} m)"
                )
        for i, g in enumerate(self.grooves):
            if g.depth_m >= self.panel.thickness_m:
                raise InputError(
                    f"groove[{i}]: depth {g.depth_m} m must be less than the panel thickness "
                    f"{self.panel.thickness_m} m"
                )
        self.validate_at(self.epoch)

    def widths_at(self, t: dt.datetime) -> tuple[float, ...]:
        return tuple(g.width_at(t) for g in self.grooves)

    def validate_at(self, t: dt.datetime) -> None:
        """Check that at time `t` every groove has a positive width, lies inside the face
        and overlaps no other groove (growth can break what held at the epoch)."""
        half = np.array([self.panel.width_m, self.panel.height_m]) / 2.0
        corners = []
        for i, (g, width_m) in enumerate(zip(self.grooves, self.widths_at(t), strict=True)):
            if width_m <= 0.0:
                raise InputError(f"groove[{i}]: width at {t.isoformat()} is {width_m} m (<= 0)")
            c = g.corners_m(width_m)
            if np.any(np.abs(c) > half * (1.0 + 1e-12)):
                raise InputError(
                    f"groove[{i}]: runs outside the panel face at {t.isoformat()} "
                    f"(corners {np.round(c, 4).tolist()} m, face half-size {half.tolist()} m)"
                )
            corners.append(c)
        for i in range(len(corners)):
            for j in range(i + 1, len(corners)):
                if _rectangles_overlap(corners[i], corners[j]):
                    raise InputError(f"groove[{i}] and groove[{j}] overlap at {t.isoformat()}")


def _rectangles_overlap(p: FloatArray, q: FloatArray) -> bool:
    """Separating-axis test for two rectangles given as (4, 2) corners in order;
    touching rectangles do not overlap."""
    for rect in (p, q):
        for k in range(2):
            edge = rect[k + 1] - rect[k]
            axis = np.array([-edge[1], edge[0]])
            pp, qq = p @ axis, q @ axis
            if pp.max() <= qq.min() or qq.max() <= pp.min():
                return False
    return True


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"groove {name} must be two numbers (a, b), got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InputError(f"groove {name} must be finite, got {value!r}")
    return (a, b)


# TOML schema. Users write a unit in each key (width_mm or width_m); each field has a
# kind, and the kind lists the accepted unit suffixes with their factor to SI.
_UNITS: dict[str, dict[str, float]] = {
    "length": {"_m": 1.0, "_mm": 1e-3},
    "angle": {"_rad": 1.0, "_deg": math.pi / 180.0},
    "rate": {"_m_per_s": 1.0, "_mm_per_day": 1e-3 / 86400.0, "_mm_per_hour": 1e-3 / 3600.0},
    "point": {"_m": 1.0, "_mm": 1e-3},
}
# field -> (kind, required); kind None means a unitless value taken as is.
_PANEL_FIELDS: dict[str, tuple[str, bool]] = {
    "width": ("length", True),
    "height": ("length", True),
    "thickness": ("length", True),
    "distance": ("length", True),
    "yaw": ("angle", False),
    "center_x": ("length", False),
    "center_z": ("length", False),
}
_GROOVE_FIELDS: dict[str, tuple[str, bool]] = {
    "start": ("point", True),
    "end": ("point", True),
    "width": ("length", True),
    "depth": ("length", True),
    "width_rate": ("rate", False),
    "shape": ("string", False),
    "epoch": ("datetime", False),
}
_SCENE_FIELDS: dict[str, tuple[str, bool]] = {
    "epoch": ("datetime", True),
    "background_distance": ("length", False),
    "range_noise": ("length", False),
}
_SCENE_TABLES = ("panel", "groove")


def load_scene(path: str | Path) -> Scene:
    """Read a scene from a TOML file; every error names the file and the key."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"{path}: cannot read scene file: {e.strerror}") from None
    return _scene_from_toml(text, str(path))


def default_scene() -> Scene:
    """The packaged example: a 0.4 m x 0.3 m panel at 1 m with two grooves."""
    ref = resources.files("crackwatch.sim").joinpath("scenes/default.toml")
    return _scene_from_toml(ref.read_text(encoding="utf-8"), "crackwatch.sim:scenes/default.toml")


def _scene_from_toml(text: str, where: str) -> Scene:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{where}: not valid TOML: {e}") from None
    top = {k: v for k, v in doc.items() if k not in _SCENE_TABLES}
    values = _read_fields(top, _SCENE_FIELDS, "", where)
    panel_doc = doc.get("panel")
    if not isinstance(panel_doc, dict):
        raise InputError(f"{where}: missing table [panel]")
    grooves_doc = doc.get("groove", [])
    if not isinstance(grooves_doc, list) or not all(isinstance(g, dict) for g in grooves_doc):
        raise InputError(f"{where}: 'groove' must be an array of tables ([[groove]])")
    panel_values = _read_fields(panel_doc, _PANEL_FIELDS, "panel.", where)
    groove_values = [
        _read_fields(g, _GROOVE_FIELDS, f"groove[{i}].", where) for i, g in enumerate(grooves_doc)
    ]
    try:
        grooves = []
        for i, fields in enumerate(groove_values):
            try:
                grooves.append(Groove(**fields))
            except InputError as e:
                raise InputError(f"groove[{i}]: {e}") from None
        return Scene(
            panel=Panel(**panel_values),
            grooves=tuple(grooves),
            background_distance_m=values.get("background_distance_m"),
            epoch=values["epoch"],
            **({"range_noise_m": values["range_noise_m"]} if "range_noise_m" in values else {}),
        )
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _read_fields(
    table: Mapping[str, Any], schema: Mapping[str, tuple[str, bool]], prefix: str, where: str
) -> dict[str, Any]:
    """Map TOML keys with units to SI keyword arguments (`width_mm` -> `width_m`)."""
    out: dict[str, Any] = {}
    seen: dict[str, str] = {}
    for key, raw in table.items():
        name, kind, factor = _match_key(key, schema)
        if name is None:
            raise InputError(f"{where}: {prefix}{key}: unknown key")
        if name in seen:
            raise InputError(f"{where}: {prefix}{key}: {name} already given as {seen[name]}")
        seen[name] = key
        convert = _CONVERTERS[kind]
        try:
            value = convert(raw, factor)
        except _WrongType as e:
            got = _toml_type(raw)
            raise InputError(f"{where}: {prefix}{key}: expected {e}, got {got}") from None
        out[name + _SI_SUFFIX[kind]] = value
    for name, (kind, required) in schema.items():
        if required and name not in seen:
            spellings = " or ".join(prefix + name + s for s in _UNITS.get(kind, {"": 1.0}))
            raise InputError(f"{where}: missing key {spellings}")
    return out


_SI_SUFFIX = {
    "length": "_m",
    "angle": "_rad",
    "rate": "_m_per_s",
    "point": "_m",
    "string": "",
    "datetime": "",
}


def _match_key(key: str, schema: Mapping[str, tuple[str, bool]]) -> tuple[str | None, str, float]:
    # Longest field name first so that "width_rate_mm_per_day" is not read as "width".
    for name in sorted(schema, key=len, reverse=True):
        kind = schema[name][0]
        units = _UNITS.get(kind)
        if units is None:
            if key == name:
                return name, kind, 1.0
            continue
        for suffix, factor in units.items():
            if key == name + suffix:
                return name, kind, factor
    return None, "", 1.0


class _WrongType(Exception):
    """Internal: a TOML value of the wrong type; the message says what was expected."""


def _number(raw: Any, factor: float) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise _WrongType("a number")
    return float(raw) * factor


def _point(raw: Any, factor: float) -> tuple[float, float]:
    if not (isinstance(raw, list) and len(raw) == 2):
        raise _WrongType("an array of two numbers [a, b]")
    return (_number(raw[0], factor), _number(raw[1], factor))


def _string(raw: Any, factor: float) -> str:
    if not isinstance(raw, str):
        raise _WrongType("a string")
    return raw


def _datetime(raw: Any, factor: float) -> dt.datetime:
    if not isinstance(raw, dt.datetime) or raw.tzinfo is None:
        raise _WrongType("an offset date-time such as 2026-12-01T00:00:00Z")
    return raw.astimezone(dt.UTC)


def _toml_type(raw: Any) -> str:
    if isinstance(raw, dt.datetime) and raw.tzinfo is None:
        return "a local date-time (no offset)"
    return type(raw).__name__


_CONVERTERS: dict[str, Callable[[Any, float], Any]] = {
    "length": _number,
    "angle": _number,
    "rate": _number,
    "point": _point,
    "string": _string,
    "datetime": _datetime,
}
