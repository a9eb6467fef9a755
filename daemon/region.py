"""Regions of interest: which part of a scan is the monitored surface.

A region is given in the scan file's frame, as

- a box, `xmin,ymin,zmin,xmax,ymax,zmax` (metres, axis-aligned), or
- a polygon file: JSON `{"polygon": [[x, y, z], ...], "thickness_m": 0.1}`, at least
  three vertices in order around an area of the surface (metres); a point is inside
  where its projection on the polygon's plane falls inside the polygon and, if
  `thickness_m` is given, it lies within half of it of that plane (without it the
  region is the whole prism through the polygon). `"name"` may label it.

`crop` keeps the beams inside (the rest become missing returns) and trims the grid to
the rows and columns that hold them, so the measurement sees only the region, with its
beams' neighbours as the scan had them. Every flaw names the file and field, or the
option's text. Geometry and parsing only: it measures nothing.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.drivers.arrays import BoolArray, FloatArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan


@dataclass(frozen=True, eq=False)
class Region:
    """A box (`box_m`, (2, 3) min and max) or a polygon (`polygon_m`, (k, 3)), file frame.

    `thickness_m` bounds a polygon's prism (None: unbounded); `label` says how the region
    was given, for the result."""

    label: str
    box_m: FloatArray | None = None
    polygon_m: FloatArray | None = None
    thickness_m: float | None = None

    def contains(self, points: FloatArray) -> BoolArray:
        """(n,) whether each of the (n, 3) points, file frame, is inside."""
        if self.box_m is not None:
            return ((points >= self.box_m[0]) & (points <= self.box_m[1])).all(axis=1)
        assert self.polygon_m is not None
        origin = self.polygon_m.mean(axis=0)
        vertices = self.polygon_m - origin
        basis = np.linalg.svd(vertices, full_matrices=False)[2]
        rel = points - origin
        inside = _in_polygon(rel @ basis[:2].T, vertices @ basis[:2].T)
        if self.thickness_m is not None:
            inside &= np.abs(rel @ basis[2]) <= self.thickness_m / 2
        return inside

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"given": self.label}
        if self.box_m is not None:
            doc["box_m"] = self.box_m.ravel().tolist()
        if self.polygon_m is not None:
            doc["polygon_m"] = self.polygon_m.tolist()
            doc["thickness_m"] = self.thickness_m
        return doc


def _in_polygon(points: FloatArray, polygon: FloatArray) -> BoolArray:
    """Even-odd rule: a ray from each point along +u crosses the polygon's edges an odd
    number of times where the point is inside. One pass per edge, vectorised over points."""
    inside = np.zeros(len(points), dtype=bool)
    u, v = points[:, 0], points[:, 1]
    for (u0, v0), (u1, v1) in zip(polygon, np.roll(polygon, -1, axis=0), strict=True):
        straddles = (v0 > v) != (v1 > v)
        with np.errstate(divide="ignore", invalid="ignore"):
            crossing = u0 + (v - v0) * (u1 - u0) / (v1 - v0)
        inside ^= straddles & (u < crossing)
    return inside


def parse_region(text: str, base: Path | None = None) -> Region:
    """A region from `--region` text (six numbers, or a polygon file's path, relative to
    `base` where given)."""
    parts = text.split(",")
    if len(parts) == 6:
        try:
            values = np.array([float(p) for p in parts])
        except ValueError:
            values = np.array([])
        if values.size != 6 or not np.isfinite(values).all():
            raise InputError(f"region {text!r}: expected xmin,ymin,zmin,xmax,ymax,zmax (metres)")
        box = values.reshape(2, 3)
        if (box[0] >= box[1]).any():
            axis = "xyz"[int(np.argmax(box[0] >= box[1]))]
            raise InputError(f"region {text!r}: {axis}min must be less than {axis}max")
        return Region(label=text, box_m=box)
    path = Path(text).expanduser()
    if base is not None and not path.is_absolute():
        path = base / path
    if not path.exists() and len(parts) > 1:
        raise InputError(
            f"region {text!r}: expected six numbers xmin,ymin,zmin,xmax,ymax,zmax or a polygon "
            f"file, got {len(parts)} comma-separated values"
        )
    return read_region_file(path)


def read_region_file(path: Path) -> Region:
    """The polygon region of a JSON file (see the module's docstring)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read the region file: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        where = f":{exc.lineno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise InputError(f"{path}{where}: not a JSON region file: {exc}") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: a region file holds a JSON object with a 'polygon'")
    unknown = set(doc) - {"polygon", "thickness_m", "name"}
    if unknown:
        raise InputError(f"{path}: {sorted(unknown)[0]}: unknown key (polygon, thickness_m, name)")
    if "polygon" not in doc:
        raise InputError(f"{path}: polygon: missing")
    raw = doc["polygon"]
    if not isinstance(raw, list) or len(raw) < 3:
        raise InputError(f"{path}: polygon: expected a list of at least 3 [x, y, z] vertices")
    for i, vertex in enumerate(raw):
        if (
            not isinstance(vertex, list)
            or len(vertex) != 3
            or not all(_finite_number(c) for c in vertex)
        ):
            raise InputError(f"{path}: polygon[{i}]: expected [x, y, z], three finite numbers")
    polygon = np.array(raw, dtype=np.float64)
    centred = polygon - polygon.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[1] <= 1e-9 * max(singular[0], 1e-300):
        raise InputError(f"{path}: polygon: its vertices lie on one line, enclosing no area")
    thickness = doc.get("thickness_m")
    if thickness is not None and (not _finite_number(thickness) or thickness <= 0):
        raise InputError(f"{path}: thickness_m: must be a positive number of metres")
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise InputError(f"{path}: name: must be a string")
    return Region(
        label=str(path) if name is None else f"{name} ({path})",
        polygon_m=polygon,
        thickness_m=None if thickness is None else float(thickness),
    )


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def crop(scan: Scan, region: Region, source: str) -> Scan:
    """`scan` with only the beams inside `region`, on the grid's rows and columns that
    hold them. InputError when none is inside."""
    inside = np.zeros(scan.shape, dtype=bool)
    inside[scan.valid] = region.contains(scan.points)
    if not inside.any():
        raise InputError(f"{source}: no point of the scan lies inside the region {region.label}")
    rows = np.flatnonzero(inside.any(axis=1))
    cols = np.flatnonzero(inside.any(axis=0))
    keep = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    xyz = np.where(inside[..., None], scan.xyz, np.nan)[keep]
    return dataclasses.replace(scan, xyz=xyz, intensity=scan.intensity[keep], valid=inside[keep])
