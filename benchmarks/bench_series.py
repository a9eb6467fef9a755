"""Benchmark of a monitoring series: daily scans of growing and still breaks, through the daemon.

A scene of four breaks (V, semi-elliptical-like "rounded", rectangular; some
growing, one still) is scanned once a day by the simulated HDS 7000 (its
footprint and mixed pixels, fresh noise every scan) and each scan goes through
the monitoring cycle (keep, reconstruct, measure, record, alerts with the
monitoring targets' thresholds: change 0.5 mm, rate 0.03 mm/day). Per break it prints the
labels it got, the raw widths, the trend widths (reference width plus the
measured change), their scatter about the robust trend, the rate against the
truth and the alerts raised, and how many changes lie within 2 sigma of the
true change.

With `--move-mrad`/`--move-mm` the scanner jumps before scan `--move-after` (0-based)
and the panel gets a floor and a side wall to register on (`with_room`); the health
alerts ("moved") are checked after each cycle and listed with the others.

Not a test: run it by hand,
`python benchmarks/bench_series.py [--days 8] [--step-mrad 2] [--seed 0]
[--move-after 4 --move-mrad 5 --move-mm 10]`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import tempfile
from pathlib import Path

import numpy as np

from crackwatch.daemon.pipeline import Processing, run_cycle
from crackwatch.daemon.store import AlertThresholds, break_series, open_alerts, open_store, upgrade
from crackwatch.daemon.store.health import HealthSettings, update_health
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.moves import ScannerMove, with_room
from crackwatch.sim.scene import Groove, Panel, Scene

EPOCH = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
DAY_S = 86400.0
THRESHOLDS = AlertThresholds(change_mm=0.5, rate_mm_per_day=0.03)
# (start, end, width, depth in mm, growth mm/day, shape)
BREAKS = (
    ((-100, 60), (80, 75), 4.0, 4.0, 0.05, "v"),
    ((-100, -10), (80, 5), 5.0, 4.0, 0.0, "rounded"),
    ((-100, -80), (80, -65), 3.0, 3.0, 0.1, "rect"),
    ((110, -80), (120, 80), 6.0, 4.0, 0.0, "v"),
)


def scene() -> Scene:
    grooves = tuple(
        Groove(
            (a[0] * 1e-3, a[1] * 1e-3),
            (b[0] * 1e-3, b[1] * 1e-3),
            w * 1e-3,
            d * 1e-3,
            width_rate_m_per_s=rate * 1e-3 / DAY_S,
            shape=shape,
        )
        for a, b, w, d, rate, shape in BREAKS
    )
    return Scene(
        panel=Panel(0.3, 0.2, 0.03, 1.0, yaw_rad=0.1),
        grooves=grooves,
        background_distance_m=2.5,
        epoch=EPOCH,
    )


class DailyClock:
    def __init__(self) -> None:
        self.now = EPOCH - dt.timedelta(days=1)

    def __call__(self) -> dt.datetime:
        self.now += dt.timedelta(days=1)
        return self.now


def run_series(state: Path, days: int, step_mrad: float, seed: int, move: ScannerMove) -> None:
    """The daily cycles, with the alert checks (and the health checks of a moving scanner)."""
    store = open_store(state)
    upgrade(store)
    the_scene = scene() if move.still else with_room(scene())
    clock = DailyClock()
    with SimScanner(
        scene=the_scene, step_mrad=step_mrad, clock=clock, seed=seed, beam="hds7000"
    ) as scanner:
        scanner.configure(move=move)
        for _ in range(days):
            run_cycle(store, state, "panel", scanner, Processing(alerts=THRESHOLDS))
            if not move.still:
                update_health(store, "panel", HealthSettings(), now=clock.now)
    store.close()


def report(state: Path) -> None:
    store = open_store(state)
    the_scene = scene()
    alerts = open_alerts(store)
    covered = total = 0
    found = break_series(store, target="panel")
    print(f"{len(found)} identities for {len(BREAKS)} breaks")
    for series in found:
        days, width, _ = series.trend_widths()
        times = series.datetimes()
        # The scene's break this one is: nearest nominal width at the first scan.
        truth = np.array([the_scene.widths_at(t) for t in times]) * 1e3
        k = int(np.argmin(np.abs(truth[0] - series.width_mm[0])))
        trend = series.trend()
        fitted = width[0] + (trend.rate_mm_per_day or 0.0) * (days - days[0])
        offset = float(np.median(width - fitted))
        scatter = float(np.sqrt(np.mean((width - fitted - offset) ** 2)))
        true_rate = BREAKS[k][4]
        true_change = truth[:, k] - truth[0, k]
        change = series.change_mm
        ok = np.abs(change[1:] - true_change[1:]) <= 2 * series.change_sigma_mm[1:]
        covered += int(np.count_nonzero(ok))
        total += len(ok)
        raised = [a.kind for a in alerts if a.break_label == series.break_label]
        print(
            f"{series.break_label} ({BREAKS[k][5]}, {BREAKS[k][2]} mm, {true_rate} mm/day, "
            f"method {series.method}): {len(series)} scans"
        )
        print("  raw widths   ", " ".join(f"{w:.2f}" for w in series.width_mm))
        print("  change       ", " ".join(f"{c:+.3f}" for c in change))
        print("  change sigma ", " ".join(f"{s:.3f}" for s in series.change_sigma_mm))
        print("  true change  ", " ".join(f"{c:+.3f}" for c in true_change))
        rate = trend.rate_mm_per_day or 0.0
        allowed = max(0.2 * true_rate, 0.03)
        print(
            f"  scatter about the trend {scatter:.3f} mm (target <= 0.10); rate {rate:+.4f} "
            f"mm/day vs {true_rate} (allowed +-{allowed:.3f}: "
            f"{'ok' if abs(rate - true_rate) <= allowed else 'MISS'}); alerts: "
            f"{', '.join(raised) or 'none'}"
        )
    print(f"changes within 2 sigma of the truth: {covered} of {total}")
    health = [a for a in alerts if a.break_label is None]
    print(f"health alerts: {'; '.join(a.message for a in health) or 'none'}")
    store.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=8)
    parser.add_argument("--step-mrad", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, help="keep the state directory here")
    parser.add_argument("--move-after", type=int, default=4)
    parser.add_argument("--move-mrad", type=float, default=0.0)
    parser.add_argument("--move-mm", type=float, default=0.0)
    args = parser.parse_args()
    moving = args.move_mrad or args.move_mm
    move = ScannerMove(args.move_after, args.move_mrad, args.move_mm) if moving else ScannerMove()
    with tempfile.TemporaryDirectory() as tmp:
        state = args.keep or Path(tmp)
        run_series(state, args.days, args.step_mrad, args.seed, move)
        report(state)


if __name__ == "__main__":
    main()
