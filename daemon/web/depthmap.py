"""A kept scan's depth map as SVG: depth below the reference plane, breaks and ids on top.

The panel is found again in the raw scan (`detect_panel`), its beams binned on
the reference plane into cells no finer than the beam spacing (one numpy
bincount), coloured by depth, and embedded as a PNG (encoded here with zlib)
under vector centrelines with their labels. The picture is the same the
`analyze --plot` PNG shows, without matplotlib.

This module reads a scan file it is given; it does not query the store.
"""

from __future__ import annotations

import base64
import math
import struct
import zlib
from collections.abc import Sequence
from html import escape

import numpy as np

from crackwatch.daemon.measure.analysis import detect_panel
from crackwatch.daemon.web.queries import ScanBreak
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.scan import Scan

MAX_CELLS = 480
DISPLAY_PX = 640
# A perceptually ordered ramp (viridis' anchors), shallow = light, deep = dark.
_RAMP = np.array(
    [
        [253, 231, 37],
        [180, 222, 44],
        [109, 205, 89],
        [53, 183, 121],
        [31, 158, 137],
        [38, 130, 142],
        [49, 104, 142],
        [62, 74, 137],
        [72, 40, 120],
        [68, 1, 84],
    ],
    dtype=np.float64,
)


def png_rgba(rgba: np.ndarray) -> bytes:
    """A PNG file of an (h, w, 4) uint8 image."""
    h, w, _ = rgba.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgba.reshape(h, w * 4)], axis=1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
        + chunk(b"IEND", b"")
    )


def colour(depth_mm: FloatArray, deepest_mm: float) -> np.ndarray:
    """(n, 3) uint8 colours of depths on the ramp from 0 to `deepest_mm`."""
    x = np.clip(depth_mm / max(deepest_mm, 1e-9), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(x.astype(np.int64), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return np.round(_RAMP[i] * (1 - f) + _RAMP[i + 1] * f).astype(np.uint8)


def depth_map_svg(scan: Scan, breaks: Sequence[ScanBreak], title: str) -> str:
    """The scan's depth map with each break's centreline and label, as an SVG element."""
    panel = detect_panel(scan)
    uv = panel.mouths.uv[panel.on_panel]
    depth_mm = panel.depth_m[panel.on_panel] * 1e3
    if len(uv) == 0:
        return "<p>no panel points in this scan</p>"
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    extent = np.maximum(hi - lo, 1e-6)
    cell = max(panel.mouths.spacing_m, float(extent.max()) / MAX_CELLS)
    nx, ny = (math.ceil(e / cell) + 1 for e in extent)
    ix = ((uv[:, 0] - lo[0]) / cell).astype(np.int64)
    iy = ((hi[1] - uv[:, 1]) / cell).astype(np.int64)
    flat = iy * nx + ix
    counts = np.bincount(flat, minlength=nx * ny)
    sums = np.bincount(flat, weights=depth_mm, minlength=nx * ny)
    filled = counts > 0
    mean = np.zeros(nx * ny)
    mean[filled] = sums[filled] / counts[filled]
    deepest = float(np.quantile(depth_mm, 0.995)) if len(depth_mm) else 1.0
    rgba = np.zeros((nx * ny, 4), np.uint8)
    rgba[filled, :3] = colour(mean[filled], deepest)
    rgba[filled, 3] = 255
    png = png_rgba(rgba.reshape(ny, nx, 4))

    scale = DISPLAY_PX / (nx * cell)
    width, height = DISPLAY_PX, math.ceil(ny * cell * scale)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="depthmap" role="img" '
        f'aria-label="{escape(title)}" viewBox="0 0 {width} {height + 40}" '
        f'width="{width}" height="{height + 40}">',
        f"<title>{escape(title)}</title>",
        f'<image x="0" y="0" width="{width}" height="{height}" preserveAspectRatio="none" '
        f'style="image-rendering:pixelated" '
        f'href="data:image/png;base64,{base64.b64encode(png).decode()}"/>',
    ]
    for b in breaks:
        uv = panel.plane.uv(np.asarray(b.centerline_m, dtype=np.float64))
        x = (uv[:, 0] - lo[0]) * scale
        y = (hi[1] - uv[:, 1]) * scale
        points = " ".join(f"{a:.1f},{c:.1f}" for a, c in zip(x.tolist(), y.tolist(), strict=True))
        mid = len(x) // 2
        parts.append(
            f'<g class="break" data-break="{escape(b.label)}">'
            f'<polyline points="{points}" fill="none" stroke="#e4002b" stroke-width="2"/>'
            f'<text x="{x[mid] + 6:.1f}" y="{y[mid] - 6:.1f}" font-size="14" font-weight="bold" '
            f'fill="#e4002b" stroke="#fff" stroke-width="3" paint-order="stroke">'
            f"{escape(b.label)} {b.width_mm:.2f} mm</text></g>"
        )
    parts += _legend(height, width, deepest, cell * 1e3)
    parts.append("</svg>")
    return "\n".join(parts)


def _legend(top: int, width: int, deepest_mm: float, cell_mm: float) -> list[str]:
    steps = 10
    ramp = colour(np.linspace(0, deepest_mm, steps), deepest_mm)
    out = [
        f'<rect x="{10 + i * 20}" y="{top + 10}" width="20" height="12" fill="rgb({r},{g},{b})"/>'
        for i, (r, g, b) in enumerate(ramp.tolist())
    ]
    out.append(
        f'<text x="{20 + steps * 20}" y="{top + 21}" font-size="12">depth below the reference '
        f"plane, 0 to {deepest_mm:.1f} mm; cells of {cell_mm:.1f} mm</text>"
    )
    return out
