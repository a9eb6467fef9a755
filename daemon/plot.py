"""Pictures: `history --plot` (width against time with its uncertainty band, one line
per break) and `analyze --plot` (the panel's depth map with each break's centreline).

matplotlib is an optional extra (`pip install crackwatch[plot]`); without it
this raises a clear error instead of breaking import.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crackwatch.daemon.store.history import HistoryRow
from crackwatch.drivers.atomic import atomic_write
from crackwatch.drivers.errors import InputError

if TYPE_CHECKING:
    from crackwatch.daemon.pipeline import Analysis


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install 'crackwatch[plot]'") from None
    return plt


def _save(fig: Any, plt: Any, path: str | Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    with atomic_write(path, binary=True) as f:
        f.write(buffer.getvalue())


def plot_history(rows: Sequence[HistoryRow], path: str | Path) -> None:
    """Draw the widths of `rows` against time to the PNG `path` (written atomically)."""
    plt = _pyplot()
    if not rows:
        raise InputError("nothing to plot: no measurements match")
    fig, ax = plt.subplots(figsize=(8, 4.5))
    series: dict[tuple[str, str], list[HistoryRow]] = {}
    for r in rows:
        series.setdefault((r.target, r.break_label), []).append(r)
    for (target, label), block in sorted(series.items()):
        t = [r.time for r in block]
        w = [r.width_mm for r in block]
        s = [r.width_sigma_mm for r in block]
        (line,) = ax.plot(t, w, marker="o", ms=3, label=f"{target} {label}")
        ax.fill_between(
            t,
            [a - 2 * b for a, b in zip(w, s, strict=True)],
            [a + 2 * b for a, b in zip(w, s, strict=True)],
            color=line.get_color(),
            alpha=0.2,
        )
    ax.set_xlabel("time (UTC)")
    ax.set_ylabel("width (mm), band ±2σ")
    ax.legend()
    fig.autofmt_xdate()
    _save(fig, plt, path)


def plot_analysis(analysis: Analysis, path: str | Path) -> None:
    """The panel's depth map on its reference plane, each break's centreline and id drawn on it."""
    plt = _pyplot()
    panel = analysis.measurement.panel
    uv = panel.mouths.uv[panel.on_panel] * 1e3
    depth = panel.depth_m[panel.on_panel] * 1e3
    fig, ax = plt.subplots(figsize=(8, 6))
    size = max(1.0, 4e4 / max(len(uv), 1))
    art = ax.scatter(uv[:, 0], uv[:, 1], c=depth, s=size, cmap="viridis_r", linewidths=0)
    fig.colorbar(art, ax=ax, label="depth below the reference plane (mm)")
    for i, b in enumerate(analysis.measurement.breaks):
        line = panel.plane.uv(b.centerline_m - analysis.frame.offset_m) * 1e3
        ax.plot(line[:, 0], line[:, 1], color="red", lw=1.2)
        ax.annotate(
            f"B{i + 1} {b.width_median_m * 1e3:.2f} mm",
            line[len(line) // 2],
            color="red",
            xytext=(6, 6),
            textcoords="offset points",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("u on the reference plane (mm)")
    ax.set_ylabel("v on the reference plane (mm)")
    ax.set_title(
        f"{len(analysis.measurement.breaks)} break(s), alpha {analysis.shape.alpha * 1e3:.1f} mm"
    )
    _save(fig, plt, path)
