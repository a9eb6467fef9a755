"""`crackwatch demo`: the daemon against the simulator, then the width history.

Two targets on a fast schedule, both the built-in scene with its first break
widening fast (0.2 mm per second) so that a few cycles a few seconds apart show
growth, and its second break stable, so that the demo also shows a break that
raises no alert:

- `demo-panel` through the simulator backend in-process;
- `demo-wire` through the real HDS 7000 driver, over a pseudo-terminal, to the
  simulator's virtual instrument, which loses its scan mid-transfer once (an
  injected fault): the daemon retries and the cycle is recorded.

It runs the real daemon (APScheduler, the store, raw scans kept, an alert
threshold) in the state directory, then prints the history of this run beside
the simulated truth, and the alerts that fired.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.report import alerts_text, history_table
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import AlertThresholds, open_alerts, open_store, upgrade
from crackwatch.daemon.store.history import growth_rates, history
from crackwatch.drivers.hds7000.driver import HDS7000Scanner
from crackwatch.drivers.scanner import Scanner
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.scene import Scene, default_scene
from crackwatch.sim.virtual import Faults, PtyServer, VirtualInstrument, running

DEMO_TARGET = "demo-panel"
WIRE_TARGET = "demo-wire"
# Widening rates of the built-in scene's two breaks in the demo, metres per second.
DEMO_RATES_M_PER_S = (2.0e-4, 0.0)
# B1 widens by 2 mm over six cycles 2 s apart: an alert fires once its change
# since the first scan exceeds 0.5 mm by more than twice its uncertainty (about
# 0.25 mm a scan), which it does by the fourth scan with a wide margin, even when
# a loaded machine delays or loses a cycle. B2's change stays within noise, far
# (about 3.5 sigma) from its alert.
DEMO_ALERTS = AlertThresholds(change_mm=0.5)
# The virtual instrument restarts inside the third point block of its first
# scan and forgets it: the driver reports the scan incomplete, the daemon retries.
DEMO_FAULT = Faults(disconnect_after_blocks=2, forget_on_disconnect=True)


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
    upgrade(store)
    config = Config(
        targets=(
            TargetConfig(name=DEMO_TARGET, backend="sim", interval_s=interval_s),
            TargetConfig(name=WIRE_TARGET, backend="hds7000", interval_s=interval_s),
        ),
        state_dir=state_dir,
        alerts=DEMO_ALERTS,
    )
    print(
        f"crackwatch demo: {cycles} cycles every {interval_s:g} s on the simulator "
        f"({step_mrad:g} mrad steps), targets {DEMO_TARGET} (in-process) and {WIRE_TARGET} "
        f"(HDS 7000 driver over a pty, one scan lost mid-transfer), state in {state_dir}"
    )
    instrument = VirtualInstrument(SimScanner(scene=scene, step_mrad=step_mrad), DEMO_FAULT)
    with running(PtyServer(instrument)) as server:

        def scanner_for(target: TargetConfig) -> Scanner:
            if target.name == WIRE_TARGET:
                return HDS7000Scanner(server.url, timeout_s=2.0, retries=2, backoff_s=0.05)
            return SimScanner(scene=scene, step_mrad=step_mrad)

        daemon = Daemon(config, state_dir, store, scanner_factory=scanner_for, max_cycles=cycles)
        daemon.run()
    for target in (DEMO_TARGET, WIRE_TARGET):
        rows = history(store, target=target, since=start)
        print()
        print(f"measured width history of {target} (this run):")
        print(history_table(rows, growth_rates(rows)))
    rows = history(store, target=DEMO_TARGET, since=start)
    print()
    print(f"simulated truth at the scan times of {DEMO_TARGET}:")
    print(truth_table(scene, sorted({r.time for r in rows})))
    print()
    print(
        f"injected fault: the virtual instrument lost {instrument.injected['disconnects']} "
        f"scan(s) mid-transfer; failed cycles: {sum(daemon.failures.values())}"
    )
    print(alerts_text(open_alerts(store)))
    store.close()
