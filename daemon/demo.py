"""`crackwatch demo`: the daemon against the simulator, then the width history.

The demo scene is the built-in one with its breaks widening fast (tenths of a
millimetre per second), so that a few cycles a few seconds apart show growth.
It runs the real daemon (APScheduler, the store, raw scans kept) in the state
directory, then prints the history of this run next to the simulated truth.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.report import alerts_text, history_table
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import AlertThresholds, open_alerts, open_store
from crackwatch.daemon.store.history import growth_rates, history
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.scene import Scene, default_scene

DEMO_TARGET = "demo-panel"
# Widening rates of the built-in scene's two breaks in the demo, metres per second.
DEMO_RATES_M_PER_S = (1.0e-4, 0.5e-4)
# B1 widens by 1 mm over the demo: an alert fires once its change since the
# first scan exceeds 0.5 mm by more than twice its uncertainty.
DEMO_ALERTS = AlertThresholds(change_mm=0.5)


def demo_scene(start: dt.datetime) -> Scene:
    """The built-in scene, its grooves widening at DEMO_RATES_M_PER_S from `start`."""
    scene = default_scene()
    grooves = tuple(
        dataclasses.replace(g, width_rate_m_per_s=rate, epoch=start)
        for g, rate in zip(scene.grooves, DEMO_RATES_M_PER_S, strict=False)
    )
    return dataclasses.replace(scene, grooves=grooves, epoch=start)


def truth_table(scene: Scene, times: list[dt.datetime]) -> str:
    """The simulated width of each groove at each scan time."""
    names = " ".join(f"{f'groove {i + 1} mm':>12}" for i in range(len(scene.grooves)))
    lines = [f"{'time (UTC)':<26} {names}"]
    for t in times:
        widths = " ".join(f"{w * 1e3:>12.3f}" for w in scene.widths_at(t))
        lines.append(f"{t.strftime('%Y-%m-%d %H:%M:%S.%f')[:-3]:<26} {widths}")
    return "\n".join(lines)


def run_demo(state_dir: Path, *, cycles: int, interval_s: float, step_mrad: float) -> None:
    start = dt.datetime.now(dt.UTC)
    scene = demo_scene(start)
    store = open_store(state_dir)
    store.create_all()
    config = Config(
        targets=(TargetConfig(name=DEMO_TARGET, backend="sim", interval_s=interval_s),),
        state_dir=state_dir,
        alerts=DEMO_ALERTS,
    )
    print(
        f"crackwatch demo: {cycles} cycles every {interval_s:g} s on the simulator "
        f"({step_mrad:g} mrad steps), state in {state_dir}"
    )
    daemon = Daemon(
        config,
        state_dir,
        store,
        scanner_factory=lambda _target: SimScanner(scene=scene, step_mrad=step_mrad),
        max_cycles=cycles,
    )
    daemon.run()
    rows = history(store, target=DEMO_TARGET, since=start)
    print()
    print("measured width history (this run):")
    print(history_table(rows, growth_rates(rows)))
    print()
    print("simulated truth at the same times:")
    print(truth_table(scene, sorted({r.time for r in rows})))
    print()
    print(alerts_text(open_alerts(store, target=DEMO_TARGET)))
    store.close()
