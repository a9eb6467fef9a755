"""Time the hds7000 driver's transfer of one scan from the virtual instrument (best of 3).

A 1 mrad scan of the default scene (about 122k beams, 4 MB on the wire) is taken once
by the virtual instrument; then the driver fetches its blocks over a pty, loopback TCP
and the in-process `hds7000sim://` URL. Only the transfer is timed (not the simulation).
Run with `.venv/bin/python benchmarks/bench_hds7000.py [RUNS]`. Not a test: it asserts
nothing.
"""

from __future__ import annotations

import datetime as dt
import sys
import time

from crackwatch.drivers.hds7000.driver import HDS7000Scanner, HDS7000Settings
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.links import PtyServer, TcpServer, attach, detach
from crackwatch.sim.virtual import VirtualInstrument

AT = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
STEP_MRAD = 1.0


def transfer_s(url: str, runs: int) -> tuple[float, int]:
    """Best transfer time of one held scan over `url`, and its number of beams."""
    with HDS7000Scanner(HDS7000Settings(url, timeout_s=10.0, backoff_s=0.05)) as scanner:
        scan_id = scanner._start_scan()
        header = scanner._await_header(scan_id)
        best = float("inf")
        for _ in range(runs):
            start = time.perf_counter()
            scanner._transfer(header)
            best = min(best, time.perf_counter() - start)
    return best, header.beams


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    for link in ("pty", "tcp", "in-process"):
        scanner = SimScanner(step_mrad=STEP_MRAD, seed=1, clock=lambda: AT)
        instrument = VirtualInstrument(scanner)
        server: PtyServer | TcpServer | None = None
        if link == "in-process":
            url = attach("bench", instrument)
        else:
            server = (PtyServer if link == "pty" else TcpServer)(instrument).start()
            url = server.url
        try:
            seconds, beams = transfer_s(url, runs)
        finally:
            if server is not None:
                server.stop()
            detach("bench")
        print(
            f"{link:10s} {beams} beams {beams * 33 / 1e6:.1f} MB  {seconds * 1e3:7.1f} ms  "
            f"{beams / seconds / 1e6:.2f} M beams/s"
        )


if __name__ == "__main__":
    main()
