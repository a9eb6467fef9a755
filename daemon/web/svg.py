"""Inline SVG plots for the dashboard: a break's width history with its band and trend line.

Drawn as text on the server (no plotting library, nothing for the browser to
fetch): points and band coordinates are computed in one numpy pass and
formatted into path data. The band is width ± 2 sigma; the trend line has the
break's growth rate (`BreakSeries.trend`) and passes through the means.

This module reads no store; it takes arrays and returns markup.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from html import escape

import numpy as np

from crackwatch.daemon.store.history import BreakSeries
from crackwatch.drivers.arrays import FloatArray

_US_PER_DAY = 86400e6


@dataclass(frozen=True)
class Frame:
    """A plot area in pixels inside an SVG of `width` x `height`."""

    width: int = 760
    height: int = 320
    left: int = 64
    right: int = 44
    top: int = 16
    bottom: int = 44

    @property
    def inner_w(self) -> int:
        return self.width - self.left - self.right

    @property
    def inner_h(self) -> int:
        return self.height - self.top - self.bottom


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values (1, 2 or 5 times a power of ten apart) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / max(count, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _path(x: FloatArray, y: FloatArray) -> str:
    """SVG path data through the points, two decimals."""
    pairs = np.char.add(np.char.add(np.char.mod("%.2f", x), ","), np.char.mod("%.2f", y))
    return "M" + " L".join(pairs.tolist())


def _time_label(t: np.datetime64, span_days: float) -> str:
    value = t.astype("datetime64[us]").item()
    if span_days > 3:
        return value.strftime("%Y-%m-%d")
    if span_days > 1 / 24:
        return value.strftime("%m-%d %H:%M")
    return value.strftime("%H:%M:%S")


def width_history_svg(
    series: BreakSeries, frame: Frame | None = None, rate_mm_per_day: float | None = None
) -> str:
    """The series' widths against time: ±2 sigma band, points, trend line, axes.

    The trend line has the slope `rate_mm_per_day` when given (the whole history's,
    for a plot of its latest part), else the series' own growth rate.
    """
    f = frame or Frame()
    title = f"width of {series.target} {series.break_label} against time"
    if len(series) == 0:
        return (
            f'<svg xmlns="http://www.w3.org/2000/svg" role="img" aria-label="{escape(title)}" '
            f'width="{f.width}" height="60"><text x="10" y="30">no measurements</text></svg>'
        )
    days = series.days()
    w, s = series.width_mm, series.width_sigma_mm
    lo, hi = float(np.min(w - 2 * s)), float(np.max(w + 2 * s))
    pad = max((hi - lo) * 0.08, 0.01)
    lo, hi = lo - pad, hi + pad
    span = float(days[-1]) if days[-1] > 0 else 1.0

    def px(d: FloatArray) -> FloatArray:
        return f.left + np.asarray(d) / span * f.inner_w

    def py(v: FloatArray) -> FloatArray:
        return f.top + (hi - np.asarray(v)) / (hi - lo) * f.inner_h

    x = px(days)
    band = _path(np.r_[x, x[::-1]], np.r_[py(w + 2 * s), py((w - 2 * s)[::-1])]) + " Z"
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" role="img" '
        f'aria-label="{escape(title)}" viewBox="0 0 {f.width} {f.height}" '
        f'width="{f.width}" height="{f.height}">',
        f"<title>{escape(title)}</title>",
        f'<rect x="{f.left}" y="{f.top}" width="{f.inner_w}" height="{f.inner_h}" '
        'fill="#fff" stroke="#999"/>',
    ]
    parts += _y_axis(f, lo, hi, py)
    parts += _x_axis(f, series, span, px)
    parts.append(f'<path class="band" d="{band}" fill="#4a7ab8" fill-opacity="0.2" stroke="none"/>')
    parts.append(
        f'<path class="widths" d="{_path(x, py(w))}" fill="none" stroke="#1f4e8c" '
        'stroke-width="1.2"/>'
    )
    if len(series) <= 400:
        parts += [
            f'<circle cx="{a:.2f}" cy="{b:.2f}" r="2.5" fill="#1f4e8c"/>'
            for a, b in zip(x.tolist(), py(w).tolist(), strict=True)
        ]
    rate = series.trend().rate_mm_per_day if rate_mm_per_day is None else rate_mm_per_day
    if rate is not None:
        intercept = float(w.mean() - rate * days.mean())
        ends = np.array([0.0, span])
        line = _path(px(ends), py(intercept + rate * ends))
        parts.append(
            f'<path class="trend" d="{line}" stroke="#c0392b" stroke-width="1.5" '
            'stroke-dasharray="6 4" fill="none"/>'
        )
    parts.append(
        f'<text x="{f.left + 8}" y="{f.top + 14}" font-size="12" fill="#333">'
        "width (mm), band ±2σ, dashed: growth-rate trend</text>"
    )
    parts.append("</svg>")
    return "\n".join(parts)


def _y_axis(f: Frame, lo: float, hi: float, py: object) -> list[str]:
    out = []
    for v in nice_ticks(lo, hi):
        y = float(py(v))  # type: ignore[operator]
        out.append(
            f'<line x1="{f.left}" x2="{f.left + f.inner_w}" y1="{y:.2f}" y2="{y:.2f}" '
            'stroke="#e3e3e3"/>'
            f'<text x="{f.left - 6}" y="{y + 4:.2f}" font-size="11" text-anchor="end">'
            f"{v:.4g}</text>"
        )
    return out


def _x_axis(f: Frame, series: BreakSeries, span: float, px: object) -> list[str]:
    out = []
    base = series.time[0]
    for d in nice_ticks(0.0, span, 6):
        x = float(px(d))  # type: ignore[operator]
        t = base + np.timedelta64(round(d * _US_PER_DAY), "us")
        out.append(
            f'<text x="{x:.2f}" y="{f.top + f.inner_h + 16}" font-size="11" '
            f'text-anchor="middle">{escape(_time_label(t, span))}</text>'
        )
    out.append(
        f'<text x="{f.left + f.inner_w / 2:.0f}" y="{f.height - 6}" font-size="11" '
        f'text-anchor="middle">time (UTC) from {_time_label(base, 10)} '
        f"{base.astype('datetime64[us]').item():%H:%M}</text>"
    )
    return out


def fmt_time(value: dt.datetime | None) -> str:
    """A UTC time for a page: date and time to the second."""
    return "-" if value is None else value.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
