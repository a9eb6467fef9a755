"""`history --plot`: width against time with its uncertainty band, one line per break.

matplotlib is an optional extra (`pip install crackwatch[plot]`); without it
this raises a clear error instead of breaking import.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

from crackwatch.daemon.store.history import HistoryRow
from crackwatch.drivers.atomic import atomic_write
from crackwatch.drivers.errors import InputError


def plot_history(rows: Sequence[HistoryRow], path: str | Path) -> None:
    """Draw the widths of `rows` against time to the PNG `path` (written atomically)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install 'crackwatch[plot]'") from None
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
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    with atomic_write(path, binary=True) as f:
        f.write(buffer.getvalue())
