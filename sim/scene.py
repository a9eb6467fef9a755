"""Scenes for the simulator: a wooden panel with breaks cut into its face, before a wall.

A scene is plain, validated geometry: a `Panel` (a box; pose by distance, centre, yaw and
roll), its breaks (`Groove`: a polyline centreline with a width and a depth profile along
it, a cross-section shape, optional branch of another break, growth over time), the face's
roughness and grain, an optional background wall, other planes around the panel
(`surroundings`: a floor, a side wall) and the range noise. `load_scene` reads
one from TOML (or names a built-in scene); `default_scene` is the packaged example. The
panel frame (`PanelFrame`) maps face coordinates (a, b, depth) to the scanner frame.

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

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.groove import GROOVE_SHAPES, Groove
from crackwatch.sim.polyline import clip_to_face, distance_to_polyline, polylines_overlap
from crackwatch.sim.surroundings import Plane, check_in_front
from crackwatch.sim.texture import Roughness, grain_reflectance, make_roughness

__all__ = [
    "BUILTIN_SCENES",
    "GROOVE_SHAPES",
    "Groove",
    "Panel",
    "PanelFrame",
    "Scene",
    "builtin_scene",
    "clip_to_face",
    "default_scene",
    "load_scene",
    "scene_names",
]
# Built-in scenes: name -> packaged TOML file.
BUILTIN_SCENES = {
    "default": "default.toml",
    "paper-scan1": "paper_scan1.toml",
    "paper-scan2": "paper_scan2.toml",
    "fork-shallow": "fork_shallow.toml",
    "fork-mid": "fork_mid.toml",
    "fork-steep": "fork_steep.toml",
    "crossing": "crossing.toml",
    "column": "column.toml",
}


@dataclass(frozen=True)
class PanelFrame:
    """The panel's face frame in the scanner frame.

    Origin at the face centre; `e_a` along the width, `e_b` along the height (up when the
    panel is not rolled), `n` the face normal pointing toward the scanner; (e_a, e_b, n) is
    right-handed. Depth is measured along -n, into the panel.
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
    (+a) away from the scanner, giving oblique incidence. `roll_rad` turns the panel in
    its own plane (about the face normal), so breaks running along a can be laid across
    or along the scanner's vertical scan lines (the paper's Scan 1 and Scan 2).
    """

    width_m: float
    height_m: float
    thickness_m: float
    distance_m: float
    yaw_rad: float = 0.0
    center_z_m: float = 0.0
    center_x_m: float = 0.0
    roll_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_m", "height_m", "thickness_m", "distance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"panel {name} must be positive and finite, got {value}")
        for name in ("yaw_rad", "center_z_m", "center_x_m", "roll_rad"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"panel {name} must be finite, got {getattr(self, name)}")
        if abs(self.yaw_rad) >= math.pi / 2:
            raise InputError(f"panel yaw_rad must be within ±pi/2, got {self.yaw_rad}")

    def frame(self) -> PanelFrame:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        e_a = np.array([c, s, 0.0])
        e_b = np.array([0.0, 0.0, 1.0])
        cr, sr = math.cos(self.roll_rad), math.sin(self.roll_rad)
        return PanelFrame(
            origin_m=np.array([self.center_x_m, self.distance_m, self.center_z_m]),
            e_a=cr * e_a + sr * e_b,
            e_b=-sr * e_a + cr * e_b,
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
    """A panel with breaks, a background wall at y = background_distance_m (None: no
    return where the panel is missed), the time origin of growth, and the surfaces.

    `range_noise_m` is the Gaussian range sigma: constant for the ideal single-ray model,
    and the sigma of a reference return (see `crackwatch.sim.noise`) for the beam model.
    The face has RMS roughness `roughness_m` with correlation length `roughness_length_m`;
    wood reflects `wood_reflectance` modulated by grain stripes of relative amplitude
    `grain_contrast`, `grain_period_m` apart; the wall reflects `background_reflectance`.
    Inside a break the wood reflects `interior_reflectance` times what the face does
    (dirt, moisture, shade: 0.3-1.5).
    `texture_seed` fixes roughness and grain (they are the scene, not the noise).
    `surroundings` are planes besides the wall behind (`crackwatch.sim.surroundings`),
    with the scanner and the panel in front of each.

    Grooves without an epoch of their own get this one when the scene is built; a later
    `dataclasses.replace(scene, epoch=...)` therefore leaves the grooves' epochs alone.
    """

    panel: Panel
    grooves: tuple[Groove, ...]
    background_distance_m: float | None
    epoch: dt.datetime
    range_noise_m: float = 0.0003
    roughness_m: float = 0.0
    roughness_length_m: float = 0.003
    grain_contrast: float = 0.0
    grain_period_m: float = 0.004
    wood_reflectance: float = 0.8
    interior_reflectance: float = 1.0
    background_reflectance: float = 0.35
    texture_seed: int = 0
    surroundings: tuple[Plane, ...] = ()
    frame: PanelFrame = field(init=False, repr=False, compare=False)
    roughness: Roughness | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.epoch.tzinfo is None:
            raise InputError("scene epoch must be timezone-aware (UTC)")
        object.__setattr__(self, "epoch", self.epoch.astimezone(dt.UTC))
        grooves = tuple(
            g if g.epoch is not None else replace(g, epoch=self.epoch) for g in self.grooves
        )
        object.__setattr__(self, "grooves", grooves)
        object.__setattr__(self, "frame", self.panel.frame())
        for name in ("range_noise_m", "roughness_m", "grain_contrast"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(f"{name} must be >= 0, got {value}")
        for name in ("roughness_length_m", "grain_period_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"{name} must be positive, got {value}")
        for name in ("wood_reflectance", "background_reflectance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise InputError(f"{name} must be in (0, 1], got {value}")
        interior = self.interior_reflectance
        if not (math.isfinite(interior) and 0.3 <= interior <= 1.5):
            raise InputError(
                f"interior_reflectance must be in [0.3, 1.5] (times the face's), got "
                f"{self.interior_reflectance}"
            )
        if self.grain_contrast >= 1.0:
            raise InputError(f"grain_contrast must be below 1, got {self.grain_contrast}")
        object.__setattr__(
            self,
            "roughness",
            make_roughness(self.roughness_m, self.roughness_length_m, self.texture_seed),
        )
        if float(self.frame.origin_m @ self.frame.n) >= 0.0:
            raise InputError("the scanner must be in front of the panel's face")
        corners = np.vstack([np.zeros(3), self.panel.corners_m()])
        check_in_front(self.surroundings, corners, "the scanner or the panel")
        if self.background_distance_m is not None:
            far_y = float(self.panel.corners_m()[:, 1].max())
            if not self.background_distance_m > far_y:
                raise InputError(
                    f"background_distance_m {self.background_distance_m} must be beyond the "
                    f"panel (its farthest corner is at y = {far_y:.4f} m)"
                )
        for i, g in enumerate(self.grooves):
            if g.max_depth_m >= self.panel.thickness_m:
                raise InputError(
                    f"groove[{i}]: depth {g.max_depth_m} m must be less than the panel "
                    f"thickness {self.panel.thickness_m} m"
                )
            if g.parent is not None and not (0 <= g.parent < len(self.grooves) and g.parent != i):
                raise InputError(f"groove[{i}]: parent {g.parent} is not another break")
            if g.crosses is not None and not (
                0 <= g.crosses < len(self.grooves) and g.crosses != i
            ):
                raise InputError(f"groove[{i}]: crosses {g.crosses} is not another break")
        self.validate_at(self.epoch)

    @property
    def face_half_m(self) -> FloatArray:
        """(2,) half width and half height of the face."""
        return np.array([self.panel.width_m, self.panel.height_m]) / 2.0

    def widths_at(self, t: dt.datetime) -> tuple[float, ...]:
        """Nominal width of every groove at time `t`."""
        return tuple(g.width_at(t) for g in self.grooves)

    def wood_reflectance_at(self, ab: FloatArray) -> FloatArray:
        """Reflectance (n,) of the wood at face points (n, 2), grain included."""
        return grain_reflectance(
            ab, self.wood_reflectance, self.grain_contrast, self.grain_period_m, self.texture_seed
        )

    def validate_at(self, t: dt.datetime) -> None:
        """Check that at time `t` every groove has a positive width, a tip that has not
        shrunk past its last vertex, some part on the face, a branch start in its parent's
        mouth, and no overlap with an unrelated groove (growth can break what held at the
        epoch)."""
        half = self.face_half_m
        profiles = []
        for i, g in enumerate(self.grooves):
            width_m = g.width_at(t)
            if width_m <= 0.0:
                raise InputError(f"groove[{i}]: width at {t.isoformat()} is {width_m} m (<= 0)")
            last = math.dist(g.vertices_m[-2], g.vertices_m[-1])
            if g.length_at(t) - g.length_m <= -last:
                raise InputError(
                    f"groove[{i}]: length at {t.isoformat()} shrinks past its last vertex"
                )
            vertices, widths, _ = g.profile_at(t)
            if not clip_to_face(vertices, half):
                raise InputError(
                    f"groove[{i}]: runs outside the panel face at {t.isoformat()} "
                    f"(vertices {np.round(vertices, 4).tolist()} m, face half-size "
                    f"{half.tolist()} m)"
                )
            profiles.append((vertices, widths))
        for i, g in enumerate(self.grooves):
            if g.parent is None:
                continue
            vertices, widths = profiles[g.parent]
            gap, width = distance_to_polyline(profiles[i][0][0], vertices, widths)
            if gap > width / 2.0:
                raise InputError(
                    f"groove[{i}]: branch start is {gap * 1e3:.2f} mm from the centreline of "
                    f"its parent groove[{g.parent}], outside its mouth"
                )
        for i in range(len(profiles)):
            for j in range(i + 1, len(profiles)):
                gi, gj = self.grooves[i], self.grooves[j]
                if j in (gi.parent, gi.crosses) or i in (gj.parent, gj.crosses):
                    continue
                if polylines_overlap(profiles[i], profiles[j]):
                    raise InputError(f"groove[{i}] and groove[{j}] overlap at {t.isoformat()}")


_DAY_S = 86400.0
_UNITS: dict[str, dict[str, float]] = {
    "length": {"_m": 1.0, "_mm": 1e-3},
    "profile": {"_m": 1.0, "_mm": 1e-3},
    "angle": {"_rad": 1.0, "_deg": math.pi / 180.0},
    "rate": {"_m_per_s": 1.0, "_mm_per_day": 1e-3 / _DAY_S, "_mm_per_hour": 1e-3 / 3600.0},
    "accel": {"_m_per_s2": 1.0, "_mm_per_day2": 1e-3 / _DAY_S**2},
    "point": {"_m": 1.0, "_mm": 1e-3},
    "points": {"_m": 1.0, "_mm": 1e-3},
}
# field -> (kind, required); kinds without units are keys taken as they are.
_PANEL_FIELDS: dict[str, tuple[str, bool]] = {
    "width": ("length", True),
    "height": ("length", True),
    "thickness": ("length", True),
    "distance": ("length", True),
    "yaw": ("angle", False),
    "roll": ("angle", False),
    "center_x": ("length", False),
    "center_z": ("length", False),
}
_GROOVE_FIELDS: dict[str, tuple[str, bool]] = {
    "start": ("point", False),
    "end": ("point", False),
    "points": ("points", False),
    "width": ("profile", True),
    "depth": ("profile", True),
    "width_rate": ("rate", False),
    "width_accel": ("accel", False),
    "length_rate": ("rate", False),
    "length_accel": ("accel", False),
    "shape": ("string", False),
    "epoch": ("datetime", False),
    "parent": ("integer", False),
    "crosses": ("integer", False),
}
_SCENE_FIELDS: dict[str, tuple[str, bool]] = {
    "epoch": ("datetime", True),
    "background_distance": ("length", False),
    "range_noise": ("length", False),
    "roughness": ("length", False),
    "roughness_length": ("length", False),
    "grain_contrast": ("number", False),
    "grain_period": ("length", False),
    "wood_reflectance": ("number", False),
    "interior_reflectance": ("number", False),
    "background_reflectance": ("number", False),
    "texture_seed": ("integer", False),
}
_SCENE_TABLES = ("panel", "groove")


def scene_names() -> list[str]:
    """The names of the built-in scenes."""
    return sorted(BUILTIN_SCENES)


def builtin_scene(name: str) -> Scene:
    """A packaged scene by name (see `scene_names`)."""
    try:
        filename = BUILTIN_SCENES[name]
    except KeyError:
        raise InputError(
            f"unknown built-in scene {name!r}; known: {', '.join(scene_names())}"
        ) from None
    ref = resources.files("crackwatch.sim").joinpath(f"scenes/{filename}")
    return _scene_from_toml(ref.read_text(encoding="utf-8"), f"crackwatch.sim:scenes/{filename}")


def load_scene(path: str | Path) -> Scene:
    """Read a scene from a TOML file, or a built-in scene by name (when no such file
    exists); every error names the file and the key."""
    path = Path(path)
    if str(path) in BUILTIN_SCENES and not path.exists():
        return builtin_scene(str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"{path}: cannot read scene file: {e.strerror}") from None
    return _scene_from_toml(text, str(path))


def default_scene() -> Scene:
    """The packaged example: a 0.4 m x 0.3 m panel at 1 m with two straight grooves."""
    return builtin_scene("default")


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
        _groove_kwargs(_read_fields(g, _GROOVE_FIELDS, f"groove[{i}].", where), f"groove[{i}]")
        for i, g in enumerate(grooves_doc)
    ]
    try:
        grooves = []
        for i, fields in enumerate(groove_values):
            try:
                grooves.append(Groove(**fields))
            except InputError as e:
                raise InputError(f"groove[{i}]: {e}") from None
        background = values.pop("background_distance_m", None)
        return Scene(
            panel=Panel(**panel_values),
            grooves=tuple(grooves),
            background_distance_m=background,
            **values,
        )
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _groove_kwargs(fields: dict[str, Any], name: str) -> dict[str, Any]:
    """Groove keyword arguments from TOML fields: points or start/end, and profiles given
    as arrays become a nominal value (the largest) times per-vertex factors."""
    points = fields.pop("points_m", None)
    if points is not None:
        if "start_m" in fields or "end_m" in fields:
            raise InputError(f"{name}: give points or start and end, not both")
        if len(points) < 2:
            raise InputError(f"{name}.points: needs at least two points")
        fields["start_m"], fields["end_m"] = points[0], points[-1]
        fields["via_m"] = tuple(points[1:-1])
    elif "start_m" not in fields or "end_m" not in fields:
        raise InputError(f"{name}: missing key start_mm and end_mm (or points_mm)")
    n_vertices = len(fields.get("via_m", ())) + 2
    for key, profile in (("width_m", "width_profile"), ("depth_m", "depth_profile")):
        value = fields[key]
        if isinstance(value, tuple):
            if len(value) != n_vertices or min(value) <= 0.0:
                raise InputError(
                    f"{name}: {key[:-2]} array must have one positive value per centreline "
                    f"point ({n_vertices}), got {list(value)}"
                )
            nominal = max(value)
            fields[key] = nominal
            fields[profile] = tuple(v / nominal for v in value)
    return fields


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
    "profile": "_m",
    "angle": "_rad",
    "rate": "_m_per_s",
    "accel": "_m_per_s2",
    "point": "_m",
    "points": "_m",
    "string": "",
    "datetime": "",
    "number": "",
    "integer": "",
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


def _integer(raw: Any, factor: float) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise _WrongType("an integer")
    return raw


def _profile(raw: Any, factor: float) -> float | tuple[float, ...]:
    try:
        if isinstance(raw, list):
            return tuple(_number(v, factor) for v in raw)
        return _number(raw, factor)
    except _WrongType:
        raise _WrongType("a number or an array of numbers") from None


def _point(raw: Any, factor: float) -> tuple[float, float]:
    if not (isinstance(raw, list) and len(raw) == 2):
        raise _WrongType("an array of two numbers [a, b]")
    return (_number(raw[0], factor), _number(raw[1], factor))


def _points(raw: Any, factor: float) -> list[tuple[float, float]]:
    if not isinstance(raw, list):
        raise _WrongType("an array of points [[a, b], ...]")
    try:
        return [_point(p, factor) for p in raw]
    except _WrongType:
        raise _WrongType("an array of points [[a, b], ...]") from None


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
    "profile": _profile,
    "angle": _number,
    "rate": _number,
    "accel": _number,
    "point": _point,
    "points": _points,
    "string": _string,
    "datetime": _datetime,
    "number": _number,
    "integer": _integer,
}
