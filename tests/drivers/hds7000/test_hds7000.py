"""The hds7000 driver against the virtual instrument, through a real pty (and TCP, and
in-process), with every fault the link and the instrument can inject.

Each fault either yields the complete scan, equal beam for beam to the simulator's own
scan at the same time and seed, or raises the driver's error for it. Faults are counted
in frames and commands, so no test races one sleep against another; timeouts are short
only where a timeout is how the driver notices the fault.
"""

from __future__ import annotations

import datetime as dt
import os
import queue
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from crackwatch.drivers.errors import (
    DeviceBusy,
    DeviceError,
    Disconnected,
    IncompleteScan,
    InputError,
    LinkError,
    ProtocolError,
    ScannerError,
    ScannerTimeout,
)
from crackwatch.drivers.hds7000.driver import HDS7000Scanner, HDS7000Settings
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import backend_options, make_scanner
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.links import PtyServer, TcpServer, attach, detach, running, serve
from crackwatch.sim.virtual import Faults, VirtualInstrument, parse_faults

T0 = dt.datetime(2026, 3, 1, 12, 0, 0, 123456, tzinfo=dt.UTC)
SEED = 5
BLOCK_BEAMS = 200  # the 49 x 63 grid at 7 mrad in 16 blocks
# Short where a timeout is how a lost frame is noticed; the happy path does not wait.
FAULT_TIMEOUT_S = 0.25


def clock() -> dt.datetime:
    return T0


@pytest.fixture(scope="module")
def reference() -> Scan:
    scanner = SimScanner(seed=SEED, clock=clock)
    scanner.connect()
    return scanner.scan()


def instrument(faults: Faults | None = None) -> VirtualInstrument:
    return VirtualInstrument(SimScanner(seed=SEED, clock=clock), faults, BLOCK_BEAMS)


@contextmanager
def pty_instrument(faults: Faults | None = None) -> Iterator[PtyServer]:
    with running(PtyServer(instrument(faults))) as server:
        assert isinstance(server, PtyServer)
        yield server


def driver(port: str, **options: float) -> HDS7000Scanner:
    settings: dict[str, float] = {"timeout_s": FAULT_TIMEOUT_S, "retries": 3, "backoff_s": 0.01}
    settings.update(options)
    return HDS7000Scanner(HDS7000Settings(port, **settings))  # type: ignore[arg-type]


def assert_same_scan(got: Scan, want: Scan) -> None:
    assert got.shape == want.shape
    np.testing.assert_array_equal(got.valid, want.valid)
    np.testing.assert_array_equal(got.xyz, want.xyz)  # NaN where invalid, in both
    np.testing.assert_array_equal(got.intensity, want.intensity)
    np.testing.assert_array_equal(got.pose, want.pose)
    assert got.time == want.time
    assert got.settings == want.settings


def test_clean_pty_scan_is_the_simulators_scan(reference: Scan) -> None:
    with pty_instrument() as server, driver(server.url, timeout_s=5.0) as scanner:
        assert "HDS 7000" in scanner.identify()
        assert scanner.status()["ready"] is True
        scan = scanner.scan()
        assert scanner.stats.resent == 0 and scanner.stats.bad_frames == 0
        assert scanner.status()["held_scans"] == []  # DONE released it
    assert_same_scan(scan, reference)


@pytest.mark.parametrize(
    ("faults", "counter"),
    [
        (Faults(latency_s=0.01), None),
        (Faults(drop_every=3, seed=1), "dropped_bytes"),
        (Faults(corrupt_every=4, seed=2), "corrupted_frames"),
        (Faults(drop_every=5, corrupt_every=7, latency_s=0.002, seed=3), "corrupted_frames"),
        (Faults(disconnect_after_blocks=6, outage_commands=2), "disconnects"),
        (Faults(busy_scans=3), "busy"),
        (Faults(scan_polls=4), None),
    ],
    ids=["latency", "dropped-bytes", "corrupted", "mixed", "outage", "busy", "slow-scan"],
)
def test_recoverable_faults_give_the_complete_scan(
    reference: Scan, faults: Faults, counter: str | None
) -> None:
    with pty_instrument(faults) as server, driver(server.url) as scanner:
        scan = scanner.scan()
    assert_same_scan(scan, reference)
    if counter is not None:
        assert server.instrument.injected[counter] > 0  # the fault really happened
    if faults.drop_every or faults.corrupt_every:
        assert scanner.stats.bad_frames + scanner.stats.resent > 0


def test_outage_longer_than_the_retries_is_bridged_by_reconnecting(reference: Scan) -> None:
    faults = Faults(disconnect_after_blocks=3, outage_commands=5)
    with pty_instrument(faults) as server, driver(server.url, retries=2) as scanner:
        scan = scanner.scan()
    assert_same_scan(scan, reference)
    assert scanner.reconnects >= 1
    assert server.instrument.injected["ignored_commands"] == 5


def test_instrument_losing_the_scan_mid_transfer_is_reported_not_returned() -> None:
    faults = Faults(disconnect_after_blocks=5, forget_on_disconnect=True)
    with (
        pty_instrument(faults) as server,
        driver(server.url) as scanner,
        pytest.raises(IncompleteScan, match=r"after \d+ of 16 blocks") as caught,
    ):
        scanner.scan()
    assert isinstance(caught.value.__cause__, DeviceError)
    assert server.instrument.injected["disconnects"] == 1


def test_pty_that_vanishes_mid_transfer_is_reported_not_returned() -> None:
    faults = Faults(disconnect_after_blocks=4, hangup=True)
    with pty_instrument(faults) as server:
        scanner = driver(server.url, retries=1)
        scanner.connect()
        with pytest.raises(IncompleteScan) as caught:
            scanner.scan()
        assert server.hung_up and not os.path.exists(server.url)
    assert isinstance(caught.value.__cause__, LinkError)
    assert "cannot open scanner port" in str(caught.value)  # the reopen failed, and why


def test_tcp_hangup_mid_transfer_reconnects_and_resumes(reference: Scan) -> None:
    faults = Faults(disconnect_after_blocks=7, hangup=True)
    with running(TcpServer(instrument(faults))) as server, driver(server.url) as scanner:
        scan = scanner.scan()
    assert_same_scan(scan, reference)
    assert isinstance(server, TcpServer) and server.connections == 2
    assert any("link lost" in fault for fault in scanner.stats.faults)


def test_busy_for_longer_than_the_scan_timeout_raises_device_busy() -> None:
    with (
        pty_instrument(Faults(busy_scans=10**6)) as server,
        driver(server.url, scan_timeout_s=0.2) as scanner,
        pytest.raises(DeviceBusy, match="still busy"),
    ):
        scanner.scan()


def test_device_error_state_raises_device_error_with_its_code() -> None:
    faults = Faults(error_code=42, error_message="tilt out of range")
    with pty_instrument(faults) as server, driver(server.url) as scanner:
        with pytest.raises(DeviceError, match="tilt out of range") as caught:
            scanner.scan()
        assert scanner.status()["state"] == "error"
    assert caught.value.code == 42
    assert scanner.stats.resent == 0  # the instrument's verdict is not retried


def test_silent_instrument_times_out_within_the_retry_budget() -> None:
    server = PtyServer(instrument())  # never started: nobody answers
    try:
        scanner = driver(server.url, timeout_s=0.05, retries=1, backoff_s=0.0)
        start = time.monotonic()
        with pytest.raises(ScannerTimeout, match="no reply"):
            scanner.connect()
        # (1 + retries) reconnects of (1 + retries) sends, each waiting one timeout
        assert time.monotonic() - start < 2.0
    finally:
        server.stop()


def test_missing_port_raises_link_error() -> None:
    scanner = driver("/dev/crackwatch-no-such-port", retries=0)
    with pytest.raises(LinkError, match="cannot open"):
        scanner.connect()


class NonsenseInstrument(VirtualInstrument):
    """Answers SCAN with something that is not a scan id."""

    def _command(self, name: str, args: list[str]):  # type: ignore[no-untyped-def]
        if name == "SCAN":
            return "OK", "the laser says hello", None
        return super()._command(name, args)


def test_reply_that_makes_no_sense_raises_protocol_error() -> None:
    fake = NonsenseInstrument(SimScanner(seed=SEED, clock=clock))
    with (
        running(PtyServer(fake)) as server,
        driver(server.url, retries=0) as scanner,
        pytest.raises(ProtocolError, match="SCAN reply: not JSON"),
    ):
        scanner.scan()


def test_in_process_url_through_the_registry(reference: Scan) -> None:
    name = "test-in-process"
    url = attach(name, instrument(Faults(corrupt_every=5, seed=4)))
    try:
        options = {"port": url, "timeout_s": 0.05, "retries": 3, "backoff_s": 0.0}
        with make_scanner("hds7000", **options) as scanner:
            scan = scanner.scan()
    finally:
        detach(name)
    assert_same_scan(scan, reference)


def test_url_query_builds_an_instrument_and_step_is_configured() -> None:
    with make_scanner("hds7000", port="hds7000sim://query-test?seed=2", step_mrad=14.0) as s:
        scan = s.scan()
    detach("query-test")
    assert scan.settings.step_rad == pytest.approx(14e-3)
    assert scan.valid.any()


def test_backend_options_are_the_factorys_keywords() -> None:
    assert {"port", "timeout_s", "retries", "step_mrad"} <= backend_options("hds7000")
    with pytest.raises(InputError, match="retries"):
        HDS7000Scanner(HDS7000Settings("loop://", retries=-1))
    with pytest.raises(InputError, match="timeout_s"):
        HDS7000Scanner(HDS7000Settings("loop://", timeout_s=0))


def test_every_driver_error_is_a_scanner_error() -> None:
    # the daemon retries ScannerError: every failure of the link must be one
    for error in (DeviceBusy, DeviceError, Disconnected, IncompleteScan, LinkError, ProtocolError):
        assert issubclass(error, ScannerError)


def test_serve_runs_until_stopped_and_announces_its_port() -> None:
    announced: queue.SimpleQueue[str] = queue.SimpleQueue()
    stop = threading.Event()
    options = {"faults": Faults(corrupt_every=6), "announce": announced.put, "stop": stop}
    thread = threading.Thread(target=serve, args=(SimScanner(seed=2),), kwargs=options, daemon=True)
    thread.start()
    try:
        line = announced.get(timeout=10.0)
        port = line.split("port = ")[1].strip("'")
        assert port.startswith("socket://127.0.0.1:")
        with driver(port) as scanner:
            scan = scanner.scan()
        assert scan.valid.any() and scan.settings.scanner == "sim-hds7000"
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()


def test_parse_faults_for_the_command_line() -> None:
    faults = parse_faults("latency_s=0.01, corrupt_every=5,hangup=true")
    assert faults == Faults(latency_s=0.01, corrupt_every=5, hangup=True)
    with pytest.raises(InputError, match="KEY=VALUE"):
        parse_faults("wobble=3")
    with pytest.raises(InputError, match="bad value"):
        parse_faults("drop_every=often")
