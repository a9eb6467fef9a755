"""The pipeline and the scheduler: cycles recorded, scans kept, faults survived."""

from __future__ import annotations

import dataclasses
import datetime as dt
import time
from pathlib import Path

import pytest
from apscheduler.events import EVENT_JOB_MAX_INSTANCES, EVENT_JOB_SUBMITTED, JobSubmissionEvent

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.pipeline import keep_scan, process_pending, run_cycle, sha256_of
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import KeptScan, open_store, upgrade
from crackwatch.daemon.store.cycles import INTERRUPTED
from crackwatch.daemon.store.history import history
from crackwatch.daemon.store.record import record_scan, scans_to_process
from crackwatch.daemon.store.status import status
from crackwatch.drivers.errors import ScannerError, StoreError
from crackwatch.drivers.ptx import read_ptx, write_ptx
from crackwatch.drivers.scanner import Scanner
from crackwatch.sim.backend import SimScanner


class Clock:
    """A fake UTC clock that advances one hour per reading."""

    def __init__(self, start: dt.datetime) -> None:
        self.now = start

    def __call__(self) -> dt.datetime:
        self.now += dt.timedelta(hours=1)
        return self.now


@pytest.fixture
def store(tmp_path: Path):
    s = open_store(tmp_path)
    upgrade(s)
    yield s
    s.close()


def growing_scanner(scene, clock):
    g = dataclasses.replace(scene.grooves[0], width_rate_m_per_s=0.5e-3 / 3600)
    s = dataclasses.replace(scene, grooves=(g,))
    return SimScanner(scene=s, step_mrad=3.0, clock=clock)


@pytest.mark.slow
def test_a_cycle_keeps_the_raw_scan_and_records_the_width(tmp_path, store, scene):
    clock = Clock(scene.epoch)
    with growing_scanner(scene, clock) as scanner:
        for _ in range(3):
            run_cycle(store, tmp_path, "panel", scanner)
    rows = history(store, target="panel")
    assert [r.break_label for r in rows] == ["B1"] * 3
    assert rows[2].width_mm - rows[0].width_mm == pytest.approx(1.0, abs=0.35)
    files = sorted((tmp_path / "scans" / "panel").glob("*.ptx"))
    assert len(files) == 3
    assert read_ptx(files[0]).points.shape[0] > 1000


def test_kept_but_unprocessed_scans_are_finished_on_start(tmp_path, store, scene):
    """A crash after the raw scan was kept: the next start processes it."""
    with SimScanner(scene=scene, step_mrad=3.0) as scanner:
        scan = scanner.scan()
    path, digest = keep_scan(scan, tmp_path, "panel")
    assert digest == sha256_of(path)
    scan_id = record_scan(
        store, KeptScan("panel", scan.time, str(path.relative_to(tmp_path)), digest, 1, None)
    )
    assert scans_to_process(store) == [(scan_id, "panel", str(path.relative_to(tmp_path)))]
    assert process_pending(store, tmp_path) == 1
    assert scans_to_process(store) == []
    assert {r.break_label for r in history(store)} == {"B1", "B2"}


def _cycles(store) -> list[tuple[str, int, str | None]]:
    """(state, attempts, error) of every recorded cycle, oldest first."""
    from sqlalchemy import select

    from crackwatch.daemon.store.models import Cycle

    with store.session() as session:
        rows = session.execute(
            select(Cycle.state, Cycle.attempts, Cycle.error).order_by(Cycle.id)
        ).all()
    return [tuple(r) for r in rows]


class FlakyScanner(Scanner):
    """Fails its first `failures` scans with a ScannerError, then delegates."""

    def __init__(self, inner: Scanner, failures: list[int]) -> None:
        self.inner, self.failures = inner, failures

    def connect(self) -> None:
        self.inner.connect()

    def identify(self) -> str:
        return "flaky"

    def scan(self):
        if self.failures[0] > 0:
            self.failures[0] -= 1
            raise ScannerError("link dropped")
        return self.inner.scan()


def _run_flaky(tmp_path, store, scene, faults: int, interval_s: float) -> Daemon:
    """Two cycles of a daemon whose scanner fails its first `faults` scans."""
    failures = [faults]
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=interval_s),))
    daemon = Daemon(
        config, tmp_path, store,
        scanner_factory=lambda t: FlakyScanner(SimScanner(scene=scene, step_mrad=4.0), failures),
        max_cycles=2,
    )  # fmt: skip
    daemon.run()
    return daemon


def test_daemon_retries_scanner_faults_and_keeps_its_schedule(tmp_path, store, scene, monkeypatch):
    monkeypatch.setattr("crackwatch.daemon.scheduler.BACKOFF_S", 0.01)
    # Two faults: the first cycle succeeds on its third attempt.
    daemon = _run_flaky(tmp_path, store, scene, faults=2, interval_s=0.5)
    assert daemon.cycles == {"panel": 2} and daemon.failures == {"panel": 0}
    (s,) = status(store)
    assert s["scans"] == 2 and s["processed"] == 2
    assert _cycles(store) == [("recorded", 3, None), ("recorded", 1, None)]


def test_a_cycle_that_keeps_failing_is_counted_and_the_daemon_goes_on(
    tmp_path, store, scene, monkeypatch
):
    monkeypatch.setattr("crackwatch.daemon.scheduler.BACKOFF_S", 0.01)
    # Three faults: the whole first cycle fails; the second succeeds.
    daemon = _run_flaky(tmp_path, store, scene, faults=3, interval_s=0.3)
    assert daemon.failures == {"panel": 1}
    assert status(store)[0]["processed"] == 1
    assert _cycles(store) == [("failed", 3, "link dropped"), ("recorded", 1, None)]


def test_recovery_adopts_unrecorded_scans_and_removes_unfinished_writes(tmp_path, store, scene):
    """The two crash windows: mid-write (a temp file) and after the rename, before the record."""
    from crackwatch.daemon.recovery import adopt_orphan_scans, remove_partial_writes

    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        scan = scanner.scan()
    path, digest = keep_scan(scan, tmp_path, "panel")
    partial = path.parent / f".{path.name}.abc.tmp"
    partial.write_text("7\n3\n0 0")
    assert remove_partial_writes(tmp_path) == 1 and not partial.exists()
    assert adopt_orphan_scans(store, tmp_path) == 1
    assert adopt_orphan_scans(store, tmp_path) == 0, "adopted once only"
    ((_, target, rel),) = scans_to_process(store)
    assert (target, rel) == ("panel", str(path.relative_to(tmp_path)))
    assert process_pending(store, tmp_path) == 1
    rows = history(store)
    assert rows and all(r.time == scan.time for r in rows)
    assert sha256_of(path) == digest


def test_a_kill_between_writing_and_recording_a_scan_finishes_its_cycle(tmp_path, store, scene):
    """The scan file reached the disk, its record did not: the restart finishes that cycle."""
    from crackwatch.daemon.store.cycles import advance_cycle, start_cycle

    written = start_cycle(store, "panel")
    advance_cycle(store, written, "acquiring", attempts=1)
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        keep_scan(scanner.scan(), tmp_path, "panel")
    lost = start_cycle(store, "other")
    advance_cycle(store, lost, "acquiring", attempts=1)
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=3600),))
    daemon = Daemon(config, tmp_path, store, max_cycles=1)
    daemon.start()
    daemon.stop()
    daemon.wait()
    assert _cycles(store) == [("recorded", 1, None), ("failed", 1, INTERRUPTED)]
    assert {s["target"]: s["processed"] for s in status(store)} == {"other": 0, "panel": 1}
    assert {r.break_label for r in history(store)} == {"B1", "B2"}


class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs, and no handler catches it."""


@pytest.mark.slow
def test_a_kill_between_measurements_and_scan_result_leaves_neither(
    tmp_path, store, scene, monkeypatch
):
    """The measurements, the dashboard's result and the cycle's end are one transaction:
    killed in between, none of them is kept and the restart records them all."""
    from sqlalchemy import func, select

    from crackwatch.daemon import pipeline
    from crackwatch.daemon.store.cycles import start_cycle
    from crackwatch.daemon.store.models import Break, Measurement, ScanResult

    def killed(session, *_args):
        session.flush()
        raise Killed

    cycle = start_cycle(store, "panel")
    with monkeypatch.context() as patch:
        patch.setattr(pipeline, "record_scan_result", killed)
        with SimScanner(scene=scene, step_mrad=4.0) as scanner, pytest.raises(Killed):
            run_cycle(store, tmp_path, "panel", scanner, cycle_id=cycle)

    def count(model) -> int:
        with store.session() as session:
            return int(session.scalar(select(func.count()).select_from(model)))

    assert [count(m) for m in (Measurement, Break, ScanResult)] == [0, 0, 0]
    ((scan_id, _, _),) = scans_to_process(store)
    assert _cycles(store)[0][0] == "measured", "not recorded"
    assert process_pending(store, tmp_path) == 1
    assert count(ScanResult) == 1 and count(Break) == 2
    assert {r.break_label for r in history(store)} == {"B1", "B2"}
    assert {r.scan_id for r in history(store)} == {scan_id}


@pytest.mark.slow
def test_recovery_reconstructs_with_the_targets_configured_alpha(tmp_path, scene):
    """A scan a crash left kept is finished with its target's alpha, not "auto"."""
    from sqlalchemy import select

    from crackwatch.daemon.store.models import Reconstruction

    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        scan = scanner.scan()
    alphas = {}
    for name, alpha in (("auto", "auto"), ("fixed", None)):
        state = tmp_path / name
        store = open_store(state)
        upgrade(store)
        path, digest = keep_scan(scan, state, "panel")
        rel = str(path.relative_to(state))
        kept = KeptScan("panel", scan.time, rel, digest, len(scan.points), scan.settings.step_rad)
        record_scan(store, kept)
        if alpha is None:
            # Clearly off the automatic choice, and still one that reconstructs the panel.
            alpha = 1.5 * alphas["auto"]
        config = Config(targets=(TargetConfig("panel", "sim", interval_s=3600, alpha=alpha),))
        daemon = Daemon(config, state, store, max_cycles=1)
        daemon.start()
        daemon.stop()
        daemon.wait()
        with store.session() as session:
            alphas[name] = session.scalar(
                select(Reconstruction.alpha_m).order_by(Reconstruction.id)
            )
        store.close()
    assert alphas["fixed"] == pytest.approx(1.5 * alphas["auto"], rel=1e-12)


def test_a_folder_scan_kept_before_a_kill_is_neither_lost_nor_measured_twice(
    tmp_path, store, scene, monkeypatch
):
    """Killed after the scan was kept, before the folder file moved: it is given again."""
    from crackwatch.drivers.folder import FolderScanner, FolderSettings

    watch = tmp_path / "watch"
    watch.mkdir()
    with SimScanner(scene=scene, step_mrad=4.0) as sim:
        write_ptx(watch / "export.ptx", sim.scan())
    state = tmp_path / "state"

    def killed(self, scan):
        raise Killed

    with monkeypatch.context() as patch:
        patch.setattr(FolderScanner, "acknowledge", killed)
        with pytest.raises(Killed):
            run_cycle(store, state, "panel", FolderScanner(FolderSettings(watch, stable_s=0)))
    assert (watch / "export.ptx").exists(), "not given up before it was kept"
    assert process_pending(store, state) == 1  # the restart finishes the kept scan
    scan_id, labels = run_cycle(
        store, state, "panel", FolderScanner(FolderSettings(watch, stable_s=0))
    )
    assert labels == ["B1", "B2"]
    assert (watch / "processed" / "export.ptx").exists() and not (watch / "export.ptx").exists()
    rows = history(store)
    assert len(rows) == 2 and {r.scan_id for r in rows} == {scan_id}, "measured once"
    assert len(list((state / "scans" / "panel").iterdir())) == 1


def test_a_different_scan_at_the_same_time_never_replaces_a_kept_one(tmp_path, scene):
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        first = scanner.scan()
    path, digest = keep_scan(first, tmp_path, "panel")
    assert keep_scan(first, tmp_path, "panel") == (path, digest), "the same scan again"
    other = dataclasses.replace(first, xyz=first.xyz + 0.001)
    with pytest.raises(StoreError, match="already holds a different scan"):
        keep_scan(other, tmp_path, "panel")
    assert sha256_of(path) == digest
    assert [p.name for p in path.parent.iterdir()] == [path.name], "no temporary file left"


def test_a_restart_waits_for_the_next_due_cycle(tmp_path, store, scene):
    """A cycle recorded just now: restarting does not run another one at once."""
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        run_cycle(store, tmp_path, "panel", scanner)
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=3600),))
    daemon = Daemon(config, tmp_path, store, max_cycles=1)
    daemon.start()
    try:
        job = daemon._scheduler.get_job("panel")
        assert job.next_run_time > dt.datetime.now(dt.UTC) + dt.timedelta(minutes=59)
    finally:
        daemon.stop()
        daemon.wait()


def test_an_unwritable_state_directory_stops_acquisition(tmp_path, store, scene):
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "panel").write_text("a file where the scan folder should be")
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=0.2),))
    daemon = Daemon(
        config, tmp_path, store,
        scanner_factory=lambda t: SimScanner(scene=scene, step_mrad=5.0), max_cycles=5,
    )  # fmt: skip
    with pytest.raises(StoreError, match="cannot create the scan folder"):
        daemon.run()
    assert daemon.failures == {"panel": 1} and daemon.cycles == {"panel": 0}
    assert status(store)[0]["scans"] == 0
    ((state, attempts, error),) = _cycles(store)
    assert (state, attempts) == ("failed", 1) and "cannot create the scan folder" in error


def test_reload_adds_and_removes_targets_and_keeps_the_old_config_on_error(tmp_path, store):
    from crackwatch.drivers.errors import InputError

    first = Config(targets=(TargetConfig("a", "sim", interval_s=3600),))
    second = Config(targets=(TargetConfig("b", "sim", interval_s=60), TargetConfig("c", "sim", 60)))
    configs = [second]

    def reloader() -> Config:
        if not configs:
            raise InputError("c.toml: target[0].interval_s: must be positive")
        return configs.pop()

    daemon = Daemon(first, tmp_path, store, reloader=reloader)
    daemon._scheduler.start(paused=True)
    daemon._schedule(first)
    daemon.reload()
    assert sorted(j.id for j in daemon._scheduler.get_jobs()) == ["b", "c"]
    daemon.reload()
    assert daemon.config is second
    daemon._scheduler.shutdown(wait=False)


def test_systemd_notify_ready_watchdog_and_stopping(tmp_path, store, scene, monkeypatch):
    import socket
    import threading

    address = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(address)
    server.settimeout(0.2)
    messages: list[str] = []
    done = threading.Event()

    def read() -> None:  # as systemd does, all along: the queue holds a few datagrams only
        while not done.is_set():
            try:
                messages.append(server.recv(64).decode())
            except TimeoutError:
                continue

    reader = threading.Thread(target=read)
    reader.start()
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    monkeypatch.setenv("WATCHDOG_USEC", "200000")
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=0.5),))
    daemon = Daemon(
        config, tmp_path, store,
        scanner_factory=lambda t: SimScanner(scene=scene, step_mrad=5.0), max_cycles=2,
    )  # fmt: skip
    try:
        daemon.run()
        time.sleep(0.3)  # the last datagram read
    finally:
        done.set()
        reader.join()
        server.close()
    assert messages[0] == "READY=1" and messages[-1] == "STOPPING=1"
    assert "WATCHDOG=1" in messages


class HangingScanner(SimScanner):
    """A scan that blocks until released, as a read without a timeout would."""

    def __init__(self, release, **kwargs) -> None:
        super().__init__(**kwargs)
        self.release = release

    def scan(self):
        self.release.wait(10)
        return super().scan()


def test_a_hung_cycle_stops_the_watchdog_and_a_finished_one_feeds_it(tmp_path, store, scene):
    import threading

    release = threading.Event()
    config = Config(targets=(TargetConfig("panel", "sim", interval_s=60, max_cycle_s=0.3),))
    daemon = Daemon(
        config, tmp_path, store, max_cycles=1,
        scanner_factory=lambda t: HangingScanner(release, scene=scene, step_mrad=6.0),
    )  # fmt: skip
    daemon.start()
    try:
        deadline = time.monotonic() + 5
        while not daemon._running and time.monotonic() < deadline:
            time.sleep(0.01)
        assert daemon.healthy(), "a cycle that has just started is not hung"
        time.sleep(0.4)
        assert not daemon.healthy(), "running past max_cycle_s: hung"
        release.set()
        daemon.wait()
        assert daemon.healthy() and daemon.cycles == {"panel": 1}
    finally:
        release.set()
        daemon.stop()


def test_a_notify_socket_nobody_reads_never_blocks_the_daemon(tmp_path, monkeypatch):
    import socket

    from crackwatch.daemon.notify import notify

    address = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(address)
        monkeypatch.setenv("NOTIFY_SOCKET", address)
        sent = [notify("WATCHDOG=1") for _ in range(3000)]  # far past any queue length
        assert sent[0] and not sent[-1], "the first is delivered; once full, dropped"
        assert server.recv(64) == b"WATCHDOG=1"


@pytest.mark.slow
def test_link_dropped_mid_scan_is_retried_and_the_next_cycle_runs_on_time(
    tmp_path, store, scene, monkeypatch, caplog
):
    """The virtual instrument on a pty loses its scan mid-transfer once (a restart)."""
    from crackwatch.drivers.hds7000.driver import HDS7000Scanner, HDS7000Settings
    from crackwatch.sim.links import PtyServer, running
    from crackwatch.sim.virtual import Faults, VirtualInstrument

    monkeypatch.setattr("crackwatch.daemon.scheduler.BACKOFF_S", 0.01)
    instrument = VirtualInstrument(
        SimScanner(scene=scene, step_mrad=3.0),
        Faults(disconnect_after_blocks=3, forget_on_disconnect=True),
        1024,
    )
    interval_s = 2.0
    config = Config(targets=(TargetConfig("panel", "hds7000", interval_s=interval_s),))
    # The scheduler's own events: when each run was due, and each due run skipped
    # because the one before was still running (a loaded machine's slow cycle).
    due: list[dt.datetime] = []
    skipped: list[dt.datetime] = []

    def listen(event: JobSubmissionEvent) -> None:
        (due if event.code == EVENT_JOB_SUBMITTED else skipped).extend(event.scheduled_run_times)

    with running(PtyServer(instrument)) as server:
        link = HDS7000Settings(server.url, timeout_s=2.0, retries=1, backoff_s=0.01)
        daemon = Daemon(
            config, tmp_path, store,
            scanner_factory=lambda t: HDS7000Scanner(link),
            max_cycles=2,
        )  # fmt: skip
        daemon._scheduler.add_listener(listen, EVENT_JOB_SUBMITTED | EVENT_JOB_MAX_INSTANCES)
        daemon.run()
    assert instrument.injected["disconnects"] == 1, "the fault really happened"
    retries = [r for r in caplog.records if "scanner error (attempt 1/3)" in r.getMessage()]
    assert len(retries) == 1 and "after 3 of" in retries[0].getMessage()
    assert daemon.failures == {"panel": 0} and daemon.cycles == {"panel": 2}
    rows = history(store, target="panel", break_label="B1")
    assert len(rows) == 2 and rows[0].time < rows[1].time
    # The second cycle was due one interval after the first (the retry inside the first
    # did not push it back), or a whole number of intervals when the first was still
    # running at the due times between: the schedule stays on its grid.
    assert len(due) == 2
    intervals = (due[1] - due[0]).total_seconds() / interval_s
    assert intervals == pytest.approx(round(intervals), abs=0.05)
    assert round(intervals) == 1 + len([t for t in skipped if due[0] < t < due[1]])


def test_measurements_the_store_refuses_fail_the_scan_not_the_daemon(
    tmp_path, store, scene, monkeypatch
):
    """A scan whose measurements cannot be recorded is marked failed with the reason,
    so recovery does not trip over it again at every start."""
    from crackwatch.daemon import pipeline
    from crackwatch.drivers.errors import InputError

    def refuse(*_args, **_kwargs):
        raise InputError("break 1 of scan 1: widths and width_sigma_m must not be negative")

    monkeypatch.setattr(pipeline, "record_measurements", refuse)
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        _, labels = run_cycle(store, tmp_path, "panel", scanner)
    assert labels == []
    (s,) = status(store)
    assert s["failed"] == 1 and "measurements not recorded" in s["last_error"]
    assert process_pending(store, tmp_path) == 0


def test_a_measurement_the_store_cannot_hold_fails_its_scan_not_the_daemon(
    tmp_path, store, scene, monkeypatch
):
    """A centreline spanning kilometres (a wrong measurement) is past the stored range:
    the scan is kept and marked failed; acquisition goes on, and the next scan records."""
    import dataclasses

    from crackwatch.daemon import pipeline

    record = pipeline.record_measurements
    calls = []

    def stretched(session, scan_id, breaks, **kwargs):
        calls.append(scan_id)
        if len(calls) == 1:
            first = breaks[0]
            far = first.centerline_m.copy()
            far[-1, 0] += 3000.0
            breaks = [dataclasses.replace(first, centerline_m=far), *breaks[1:]]
        return record(session, scan_id, breaks, **kwargs)

    monkeypatch.setattr(pipeline, "record_measurements", stretched)
    with SimScanner(scene=scene, step_mrad=4.0) as scanner:
        _, first = run_cycle(store, tmp_path, "panel", scanner)
        _, second = run_cycle(store, tmp_path, "panel", scanner)
    assert first == [] and second
    (s,) = status(store)
    assert s["failed"] == 1 and "beyond the stored range" in s["last_error"]
    assert len(list((tmp_path / "scans").rglob("*.ptx*"))) == 2, "both scans kept"
