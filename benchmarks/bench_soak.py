"""Soak: hundreds of fast daemon cycles with small scans; memory and file handles stay flat.

Runs the real daemon (APScheduler, store, raw scans kept) in-process against the
simulator at a coarse step, and prints the resident memory and the number of
open file descriptors every 50 cycles, then the growth from the first sample
(after warm-up) to the last.

    .venv/bin/python benchmarks/bench_soak.py [--cycles 400]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import open_store, upgrade
from crackwatch.sim.backend import SimScanner


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=400)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp)
        store = open_store(state)
        upgrade(store)
        config = Config(targets=(TargetConfig("soak", "sim", interval_s=0.05),))
        daemon = Daemon(
            config,
            state,
            store,
            scanner_factory=lambda _t: SimScanner(step_mrad=12.0),
            max_cycles=args.cycles,
        )
        samples: list[tuple[int, float, int, float]] = []
        start = time.perf_counter()

        def sample() -> None:
            next_mark = 50
            while not daemon._stop.is_set():
                done = daemon.cycles["soak"]
                if done >= next_mark:
                    samples.append((done, rss_mb(), open_fds(), time.perf_counter() - start))
                    next_mark += 50
                time.sleep(0.01)

        watcher = threading.Thread(target=sample, daemon=True)
        watcher.start()
        daemon.run()
        watcher.join(timeout=1)
        print(f"{'cycles':>7} {'RSS MB':>8} {'open fds':>9} {'elapsed s':>10}")
        for cycles, rss, fds, elapsed in samples:
            print(f"{cycles:>7} {rss:>8.1f} {fds:>9} {elapsed:>10.1f}")
        if len(samples) >= 2:
            (c0, r0, f0, _), (c1, r1, f1, _) = samples[0], samples[-1]
            print(
                f"from cycle {c0} to {c1}: RSS {r1 - r0:+.1f} MB "
                f"({(r1 - r0) / (c1 - c0) * 1024:+.1f} kB/cycle), open fds {f1 - f0:+d}; "
                f"failures {daemon.failures['soak']}, scans kept "
                f"{len(list((state / 'scans' / 'soak').glob('*.ptx')))}"
            )
        store.close()


if __name__ == "__main__":
    main()
