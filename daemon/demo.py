"""`crackwatch demo`: the daemon against the simulator, then the width history.

Two targets on a fast schedule, both the built-in scene with its first break
widening (0.4 mm a day) and its second break stable, so that the demo also shows
a break that raises no alert. The cycles run a few seconds apart, but the
simulator's clock stamps the scans a day apart (`--scan-interval-days`), ending
at the present time, so that the history and its rates read in mm/day as they
would on site:

- `demo-panel` through the simulator backend in-process;
- `demo-wire` through the real HDS 7000 driver, over a pseudo-terminal, to the
  simulator's virtual instrument, which loses its scan mid-transfer once (an
  injected fault): the daemon retries and the cycle is recorded.

It runs the real daemon (APScheduler, the store, raw scans kept, an alert
threshold) in the state directory, then prints the history of this run beside
the simulated truth, the alerts that fired, and how to open the dashboard on it.
Without --state-dir (or $CRACKWATCH_STATE_DIR) each run gets a fresh directory
under the user's data directory, so demo data never mixes with a real store; a
given directory that already holds demo scans is refused, since a second run's
back-dated scans would interleave with the first's.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import os
from collections.abc import Callable
from pathlib import Path

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.paths import ENV_STATE_DIR, default_state_dir, resolve_state_dir
from crackwatch.daemon.report import alerts_text, history_table
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import AlertThresholds, Store, open_alerts, open_store, upgrade
from crackwatch.daemon.store.health import HealthSettings
from crackwatch.daemon.store.history import growth_rates, history
from crackwatch.daemon.store.status import last_scan_times
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.hds7000.driver import HDS7000Scanner, HDS7000Settings
from crackwatch.drivers.scanner import Scanner
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.links import PtyServer, running
from crackwatch.sim.scene import Scene, default_scene
from crackwatch.sim.virtual import Faults, VirtualInstrument

DEMO_TARGET = "demo-panel"
WIRE_TARGET = "demo-wire"
DAY_S = 86400.0
# Widening rates of the built-in scene's two breaks in the demo, metres per second of
# simulated time: B1 0.4 mm a day.
DEMO_RATES_M_PER_S = (0.4e-3 / DAY_S, 0.0)
# B1 widens by 2 mm over six daily scans: an alert fires once its change since the
# first scan exceeds 0.5 mm by more than twice its uncertainty (about 0.25 mm a
# scan), which it does by the fourth scan with a wide margin, even when a loaded
# machine delays or loses a cycle. B2's change stays within noise, far (about 3.5
# sigma) from its alert.
DEMO_ALERTS = AlertThresholds(change_mm=0.5)
# The card's instrument: its footprint straddles each edge and returns mixed pixels, so
# a wall's position shows between the beams. The ideal single ray sees each wall only
# as a step between two beams, and a wall moving within that gap goes unseen.
DEMO_BEAM = "hds7000"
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


class DemoClock:
    """The simulated time of a target's scans: its k-th cycle is stamped k intervals on.

    The first cycle is stamped `cycles - 1` intervals before `end`, so the last is
    stamped at `end` (the present), however long each cycle takes on the machine.
    `cycle` tells which cycle of the target is running (the daemon's count of its
    finished ones), so a scan retried within a cycle keeps its cycle's stamp.
    """

    def __init__(
        self, end: dt.datetime, cycles: int, interval_s: float, cycle: Callable[[], int]
    ) -> None:
        self.start = end - dt.timedelta(seconds=interval_s * max(cycles - 1, 0))
        self.interval_s = interval_s
        self.cycle = cycle

    def __call__(self) -> dt.datetime:
        return self.start + dt.timedelta(seconds=self.interval_s * self.cycle())


def demo_state_dir(explicit: str | Path | None) -> Path:
    """The demo's state directory: the given one, $CRACKWATCH_STATE_DIR, or a fresh one."""
    if explicit or os.environ.get(ENV_STATE_DIR):
        return resolve_state_dir(explicit)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return default_state_dir() / f"demo-{stamp}"


def _refuse_earlier_demo(store: Store, state_dir: Path) -> None:
    earlier = sorted(set(last_scan_times(store)) & {DEMO_TARGET, WIRE_TARGET})
    if earlier:
        raise InputError(
            f"{state_dir}: already holds demo scans ({', '.join(earlier)}); the demo dates its "
            "scans back from now, so give it a new --state-dir"
        )


def run_demo(
    state_dir: Path,
    *,
    cycles: int,
    interval_s: float,
    step_mrad: float,
    scan_interval_s: float = DAY_S,
) -> None:
    if cycles < 1 or not interval_s > 0 or not scan_interval_s > 0:
        raise InputError(
            "demo: --cycles must be at least 1, --interval-s and --scan-interval-days positive"
        )
    store = open_store(state_dir)
    upgrade(store)
    _refuse_earlier_demo(store, state_dir)
    daemon: Daemon | None = None

    def clock_of(target: str) -> DemoClock:
        def cycle() -> int:
            return 0 if daemon is None else daemon.cycles.get(target, 0)

        return DemoClock(end, cycles, scan_interval_s, cycle)

    end = dt.datetime.now(dt.UTC)
    clocks = {name: clock_of(name) for name in (DEMO_TARGET, WIRE_TARGET)}
    start = clocks[DEMO_TARGET].start
    scene = demo_scene(start)
    config = Config(
        targets=(
            TargetConfig(name=DEMO_TARGET, backend="sim", interval_s=interval_s),
            TargetConfig(name=WIRE_TARGET, backend="hds7000", interval_s=interval_s),
        ),
        state_dir=state_dir,
        alerts=DEMO_ALERTS,
        # The scans are dated on the simulator's clock, days into the past, while the
        # cycles run seconds apart: "no scan for N intervals" reads the wall clock, so
        # it would fire at every cycle. The demo does not check it.
        health=HealthSettings(no_scan_intervals=math.inf),
    )
    print(
        f"crackwatch demo: {cycles} cycles every {interval_s:g} s on the simulator "
        f"({step_mrad:g} mrad steps), scans dated {_span(scan_interval_s)} apart from "
        f"{start:%Y-%m-%d %H:%M} UTC to now ({end:%H:%M}), targets {DEMO_TARGET} (in-process) and "
        f"{WIRE_TARGET} (HDS 7000 driver over a pty, one scan lost mid-transfer), "
        f"state in {state_dir}"
    )
    instrument = VirtualInstrument(
        # Its own noise seed, so the two targets are two independent instruments.
        SimScanner(
            scene=scene, step_mrad=step_mrad, seed=1, clock=clocks[WIRE_TARGET], beam=DEMO_BEAM
        ),
        DEMO_FAULT,
    )
    with running(PtyServer(instrument)) as server:

        def scanner_for(target: TargetConfig) -> Scanner:
            if target.name == WIRE_TARGET:
                return HDS7000Scanner(
                    HDS7000Settings(server.url, timeout_s=2.0, retries=2, backoff_s=0.05)
                )
            return SimScanner(
                scene=scene, step_mrad=step_mrad, clock=clocks[DEMO_TARGET], beam=DEMO_BEAM
            )

        daemon = Daemon(config, state_dir, store, scanner_factory=scanner_for, max_cycles=cycles)
        daemon.run()
    _report(store, state_dir, scene, start, instrument.injected["disconnects"], daemon)


def _report(
    store: Store, state_dir: Path, scene: Scene, start: dt.datetime, lost: int, daemon: Daemon
) -> None:
    """What the demo prints once its cycles have run: the measured histories, the
    simulated truth, the injected fault (`lost` scans), the open alerts."""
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
        f"injected fault: the virtual instrument lost {lost} "
        f"scan(s) mid-transfer; failed cycles: {sum(daemon.failures.values())}"
    )
    print(alerts_text(open_alerts(store)))
    store.close()
    print()
    print(
        f"see it in a browser: crackwatch serve --state-dir {state_dir}"
        "  (then open http://127.0.0.1:8080/; needs pip install 'crackwatch[web]')"
    )


def _span(seconds: float) -> str:
    if seconds >= DAY_S:
        return f"{seconds / DAY_S:g} day(s)"
    if seconds >= 3600:
        return f"{seconds / 3600:g} h"
    return f"{seconds:g} s"
