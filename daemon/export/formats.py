"""Writing the breaks' geometry: GeoJSON (centrelines, frame stated) and DXF (unrolled surface).

GeoJSON: a FeatureCollection of 3D LineStrings, one per break, in the scan frame
(metres), with the frame stated in a top-level `frame` member and repeated in each
feature's properties (RFC 7946 assumes WGS 84; these coordinates are not). DXF:
the target's reference plane as the drawing plane, in millimetres, one layer per
break (its centreline and label) and a PANEL layer with the panel's outline;
written with ezdxf (the `dxf` extra).

Files are written atomically; nothing is half-written on an error.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.daemon.export.geometry import SCAN_FRAME, BreakGeometry, Unrolled
from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import InputError


def geojson(geometries: Sequence[BreakGeometry]) -> dict[str, Any]:
    """The FeatureCollection of the breaks' latest centrelines."""
    features = [
        {
            "type": "Feature",
            "id": f"{g.target}/{g.label}",
            "geometry": {
                "type": "LineString",
                "coordinates": np.round(g.centerline_m, 6).tolist(),
            },
            "properties": {
                "target": g.target,
                "break": g.label,
                "status": g.status,
                "scan": g.scan_id,
                "time": g.time.isoformat(),
                "width_mm": round(g.width_mm, 3),
                "width_sigma_mm": round(g.width_sigma_mm, 3),
                "length_mm": round(g.length_mm, 3),
                "depth_mm": round(g.depth_mm, 3),
                "width_profile_mm": np.round(g.width_profile_mm, 3).tolist(),
                "frame": SCAN_FRAME["name"],
            },
        }
        for g in geometries
    ]
    return {"type": "FeatureCollection", "frame": SCAN_FRAME, "features": features}


def write_geojson(path: str | Path, geometries: Sequence[BreakGeometry]) -> None:
    atomic_write_text(path, json.dumps(geojson(geometries), indent=1) + "\n")


def write_dxf(path: str | Path, flat: Unrolled, widths_mm: dict[str, float]) -> None:
    """The unrolled surface of one target as a DXF drawing in mm."""
    try:
        import ezdxf
    except ImportError:
        raise InputError("DXF export needs ezdxf: pip install 'crackwatch[dxf]'") from None
    doc = ezdxf.new("R2010", setup=True)
    doc.units = ezdxf.units.MM
    space = doc.modelspace()
    doc.layers.add("PANEL", color=8)
    if len(flat.outline_mm):
        space.add_lwpolyline(flat.outline_mm.tolist(), dxfattribs={"layer": "PANEL"})
    for i, (label, line) in enumerate(flat.lines_mm.items()):
        doc.layers.add(label, color=1 + i % 6)
        space.add_lwpolyline(line.tolist(), dxfattribs={"layer": label})
        middle = line[len(line) // 2]
        width = widths_mm.get(label)
        text = label if width is None else f"{label} {width:.2f} mm"
        space.add_text(text, height=5.0, dxfattribs={"layer": label}).set_placement(
            (float(middle[0]) + 3.0, float(middle[1]) + 3.0)
        )
    space.add_text(
        f"{flat.target}: breaks on the reference plane of scan {flat.scan_id}, mm",
        height=4.0,
        dxfattribs={"layer": "PANEL"},
    ).set_placement(_title_place(flat))
    out = io.StringIO()
    doc.write(out)
    atomic_write_text(path, out.getvalue())


def _title_place(flat: Unrolled) -> tuple[float, float]:
    pts = [flat.outline_mm, *flat.lines_mm.values()]
    allpts = np.vstack([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 2))
    return float(allpts[:, 0].min()), float(allpts[:, 1].min()) - 10.0
