"""The daemon: APScheduler running one monitoring cycle per target on its interval.

The schedule's truth is the configuration: each target's job has a fixed id,
an interval trigger and runs once at start. APScheduler keeps jobs in memory
only (its SQLAlchemy job store pickles jobs and drops those it cannot unpickle
after an upgrade), so there is nothing to go stale between versions.

- `max_instances=1`, `coalesce=True`: a slow cycle never overlaps the next, and
  missed runs collapse into one.
- `misfire_grace_time` is the whole interval: a run that is late by less than
  an interval still runs (APScheduler's default of 1 s would skip it).
- Scanner errors are retried with backoff inside the cycle, then the cycle is
  logged as failed; the schedule goes on. A scanner with nothing new (NoNewScan:
  an empty watch folder) makes the cycle idle: not retried, not failed, tallied
  in the state directory (idle.py). Nothing a cycle raises stops the daemon.
- After every cycle (recorded, failed or idle) the target's health alerts are
  raised or cleared (store/health.py: no scan for N intervals, scanner
  unreachable N cycles, few points, a scan that could not be measured); the
  schedule of each target is written to the store, so that `status` and the
  dashboard tell an overdue target while the daemon is dead.
- With `[notify]`, new and escalated alerts and cleared health alerts are
  queued for every channel once each and delivered in the background, retried
  until taken (notifications/).
- SIGTERM and SIGINT stop it after the running cycle; SIGHUP reloads the
  configuration (a bad new one is logged and the old one kept).
- A StoreError (state directory unwritable, disk full, database unusable)
  stops acquisition: scanning on without keeping the scans would lose them.
- Under systemd, the watchdog is fed only while no cycle has run longer than
  its target's `max_cycle_s` (a read that never returns): then systemd
  restarts the service, and recovery finishes what the hung cycle kept.

On start, the daemon claims its targets (`store.ownership`: one daemon a
target, so several daemons can share one database, each on its own targets;
a target another daemon holds stops this one with who holds it), then the
state directory and the store are reconciled for those targets only
(`recovery.py`) and scans that were kept but not processed (a crash) are
finished first. Each cycle first checks that the claim still holds.
Each target's first run is its last recorded scan plus its interval, or at once
when that is past (or there is none): a restart neither skips nor repeats a cycle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from apscheduler.schedulers.background import BackgroundScheduler
from apscheduler.triggers.interval import IntervalTrigger

from crackwatch.daemon.config import Config, TargetConfig
from crackwatch.daemon.idle import note_idle
from crackwatch.daemon.notifications.channels import read_urls
from crackwatch.daemon.notifications.outbox import Notifier
from crackwatch.daemon.notify import notify, watchdog_interval_s
from crackwatch.daemon.pipeline import Processing, Sharer, process_pending, run_cycle
from crackwatch.daemon.recovery import (
    adopt_orphan_scans,
    remove_partial_writes,
    share_missed_scans,
)
from crackwatch.daemon.store import Store, open_alerts
from crackwatch.daemon.store.cycles import (
    advance_cycle,
    discard_cycle,
    fail_cycle,
    settle_interrupted_cycles,
    start_cycle,
    targets_with_open_cycles,
)
from crackwatch.daemon.store.db import retry_conflicts
from crackwatch.daemon.store.health import recently_cleared, set_schedule, update_health
from crackwatch.daemon.store.ownership import Claim, claim_targets
from crackwatch.daemon.store.status import last_scan_times
from crackwatch.daemon.store.summaries import refresh_missing
from crackwatch.drivers.errors import CrackwatchError, NoNewScan, ScannerError, StoreError
from crackwatch.drivers.scanner import Scanner, make_scanner

log = logging.getLogger(__name__)

SCANNER_ATTEMPTS = 3
# A health alert cleared this recently, and not told yet (a restart in between), is told.
CLEARED_TOLD_FOR = dt.timedelta(days=1)
BACKOFF_S = 0.5

ScannerFactory = Callable[[TargetConfig], Scanner]


def _default_factory(target: TargetConfig) -> Scanner:
    return make_scanner(target.backend, **target.scanner)


class Daemon:
    """Scheduled monitoring of every configured target."""

    def __init__(
        self,
        config: Config,
        state_dir: Path,
        store: Store,
        *,
        scanner_factory: ScannerFactory = _default_factory,
        max_cycles: int | None = None,
        reloader: Callable[[], Config] | None = None,
    ) -> None:
        self.config = config
        self.state_dir = state_dir
        self.store = store
        self.scanner_factory = scanner_factory
        self.max_cycles = max_cycles
        self.cycles: dict[str, int] = {t.name: 0 for t in config.targets}
        self.failures: dict[str, int] = {t.name: 0 for t in config.targets}
        self.reloader = reloader
        self.fatal: StoreError | None = None
        self.claim: Claim | None = None
        self._running: dict[str, float] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._scheduler = BackgroundScheduler(timezone=dt.UTC)
        self.notifier: Notifier | None = None
        if config.notify is not None:
            self.notifier = Notifier(
                state_dir, read_urls(config.notify), retry_s=config.notify.retry_s
            )

    def _acquire_and_process(self, target: TargetConfig) -> None:
        if self.claim is not None:
            self.claim.check()
        cycle_id = start_cycle(self.store, target.name)
        for attempt in range(1, SCANNER_ATTEMPTS + 1):
            advance_cycle(self.store, cycle_id, "acquiring", attempts=attempt)
            try:
                with self.scanner_factory(target) as scanner:
                    run_cycle(
                        self.store,
                        self.state_dir,
                        target.name,
                        scanner,
                        self._processing(target),
                        cycle_id,
                    )
                return
            except NoNewScan as exc:
                # Nothing new to scan (an empty watch folder): idle, not failed, not retried.
                discard_cycle(self.store, cycle_id)
                tally = note_idle(self.state_dir, target.name)
                log.info("target %s: idle cycle (%d so far): %s", target.name, tally.cycles, exc)
                return
            except ScannerError as exc:
                log.warning(
                    "target %s: scanner error (attempt %d/%d): %s",
                    target.name,
                    attempt,
                    SCANNER_ATTEMPTS,
                    exc,
                )
                if attempt == SCANNER_ATTEMPTS:
                    fail_cycle(self.store, cycle_id, str(exc), attempts=attempt)
                    raise
                time.sleep(BACKOFF_S * 2 ** (attempt - 1))
            except StoreError as exc:
                with contextlib.suppress(StoreError):
                    fail_cycle(self.store, cycle_id, str(exc), attempts=attempt)
                raise

    def _processing(self, target: TargetConfig) -> Processing:
        """How `target`'s scans are processed, and those of the targets sharing them."""
        sharers = tuple(
            Sharer(t.name, Processing(t.alpha, self.config.alerts_of(t), t.view()))
            for t in self.config.sharers_of(target)
        )
        return Processing(target.alpha, self.config.alerts_of(target), target.view(), sharers)

    def _cycle(self, target: TargetConfig) -> None:
        if self._stop.is_set():
            return
        self._running[target.name] = time.monotonic()
        try:
            self._acquire_and_process(target)
        except StoreError as exc:
            self.failures[target.name] += 1
            self.fatal = exc
            log.critical("stopping acquisition: cannot keep scans: %s", exc)
            self._stop.set()
            return
        except CrackwatchError as exc:
            self.failures[target.name] += 1
            log.error("target %s: cycle failed: %s", target.name, exc)
        except Exception:
            self.failures[target.name] += 1
            log.exception("target %s: unexpected error in cycle", target.name)
        finally:
            self._running.pop(target.name, None)
        sharing = [target.name, *(t.name for t in self.config.sharers_of(target))]
        for name in sharing:
            self._check_health(name)
        with self._lock:
            for name in sharing:
                self.cycles[name] += 1
            if self.max_cycles is not None and all(
                n >= self.max_cycles for n in self.cycles.values()
            ):
                self._stop.set()
            elif self.max_cycles is not None and self.cycles[target.name] >= self.max_cycles:
                self._scheduler.remove_job(target.name)

    def _check_health(self, target: str) -> None:
        """Raise or clear the target's health alerts; queue what is new to tell."""
        try:
            update_health(self.store, target, self.config.health)
            if self.notifier is not None:
                self._post_alerts()
        except CrackwatchError as exc:
            log.error("target %s: health not checked or not told: %s", target, exc)

    def _post_alerts(self) -> None:
        """Every open alert of this daemon's targets not posted yet, and every escalation.

        An alert's first message is `alert:ID`, its escalation to an alarm
        `alert:ID:alarm`: each once (the outbox keeps the keys), so a level is never
        told twice; a first message that already tells the alarm covers both.
        """
        assert self.notifier is not None
        mine = {t.name for t in self.config.targets}
        since = dt.datetime.now(dt.UTC) - CLEARED_TOLD_FOR
        for alert in recently_cleared(self.store, since, sorted(mine)):
            where = f"{alert.target} {alert.scanner or ''}".rstrip()
            self.notifier.post(
                f"cleared:{alert.id}",
                f"crackwatch cleared: {alert.target} {alert.kind}",
                f"{where}: back to normal since {alert.cleared_at:%Y-%m-%d %H:%M:%S} UTC "
                f"(alert {alert.id}: {alert.message})",
            )
        for alert in reversed(open_alerts(self.store)):
            if alert.target not in mine:
                continue  # another daemon's target, on a shared database: its to tell
            first, escalation = f"alert:{alert.id}", f"alert:{alert.id}:alarm"
            escalated = alert.escalated_at is not None
            where = " ".join(p for p in (alert.target, alert.break_label) if p)
            if escalated and self.notifier.was_posted(first):
                self.notifier.post(
                    escalation,
                    f"crackwatch alarm (was a warning): {where} {alert.kind}",
                    alert.message,
                )
                continue
            self.notifier.post(
                first,
                f"crackwatch {alert.level}: {where} {alert.kind}",
                alert.message,
                covers=(escalation,) if alert.level == "alarm" else (),
            )

    def _schedule(self, config: Config) -> None:
        """(Re)create one job per target of `config`, dropping jobs of removed targets."""
        if self.claim is not None:
            config = self._claim_new(config)
        now = dt.datetime.now(dt.UTC)
        last = last_scan_times(self.store)
        wanted = {t.name for t in config.targets}
        for job in self._scheduler.get_jobs():
            if job.id not in wanted:
                job.remove()
        for target in config.targets:
            self.cycles.setdefault(target.name, 0)
            self.failures.setdefault(target.name, 0)
            set_schedule(
                self.store, target.name, target.interval_s, config.health.no_scan_intervals, now
            )
            if target.scan_of is not None:
                continue  # measured in the cycles of the target whose scans it takes
            # The schedule's truth is the configuration and the store's last scan:
            # a cycle that is overdue runs once, at once; one that is not waits.
            due = now
            if target.name in last:
                due = max(now, last[target.name] + dt.timedelta(seconds=target.interval_s))
            self._scheduler.add_job(
                self._cycle,
                IntervalTrigger(seconds=target.interval_s, timezone=dt.UTC),
                args=[target],
                id=target.name,
                name=f"cycle {target.name}",
                max_instances=1,
                coalesce=True,
                misfire_grace_time=max(1, int(target.interval_s)),
                next_run_time=due,
                replace_existing=True,
            )
        self.config = config

    def _claim_new(self, config: Config) -> Config:
        """`config` less the new targets another daemon owns (each logged); the rest claimed."""
        assert self.claim is not None
        kept = []
        for target in config.targets:
            try:
                self.claim.claim([target.name])
            except StoreError as exc:
                log.error("target %s not scheduled: %s", target.name, exc)
                continue
            kept.append(target)
        gone = set(self.claim.targets) - {t.name for t in kept}
        self.claim.release(gone)
        return dataclasses.replace(config, targets=tuple(kept))

    def reload(self, *_: Any) -> None:
        """Re-read the configuration (SIGHUP); keep the running one if the new one is bad."""
        if self.reloader is None:
            return
        try:
            config = self.reloader()
        except CrackwatchError as exc:
            log.error("configuration not reloaded, keeping the running one: %s", exc)
            return
        self._schedule(config)
        log.info("configuration reloaded: %d target(s)", len(config.targets))

    def start(self) -> None:
        """Claim the targets, finish their pending scans, then schedule them (each at once).

        Raises StoreError, naming the target and its holder, when another daemon
        owns one of the targets.
        """
        names = [t.name for t in self.config.targets]
        self.claim = claim_targets(self.store, names)
        removed = remove_partial_writes(self.state_dir, names)
        sharing = {
            t.name: [s.name for s in self.config.sharers_of(t)]
            for t in self.config.targets
            if self.config.sharers_of(t)
        }
        shared = share_missed_scans(self.store, self.state_dir, sharing)
        adopted = adopt_orphan_scans(self.store, self.state_dir, names)
        processing = {
            t.name: Processing(t.alpha, self.config.alerts_of(t), t.view())
            for t in self.config.targets
        }
        recovered = process_pending(self.store, self.state_dir, processing, targets=names)
        # Cycles of a target no daemon runs any more (taken out of the configuration)
        # are settled too; those of another daemon's targets are its own.
        orphans = self.claim.unowned(targets_with_open_cycles(self.store))
        settled = settle_interrupted_cycles(self.store, [*names, *orphans])
        # Breaks a tool other than the daemon measured (a store it did not write).
        retry_conflicts(lambda: refresh_missing(self.store, names))
        if removed or shared or adopted or recovered or settled:
            log.info(
                "recovery: %d unfinished write(s) removed, %d scan(s) shared with a target "
                "that missed them, %d unrecorded scan(s) adopted, %d kept scan(s) processed, "
                "%d interrupted cycle(s) settled",
                removed, shared, adopted, recovered, settled,
            )  # fmt: skip
        if self.notifier is not None:
            self._post_alerts()
            self.notifier.start()
        self._schedule(self.config)
        self._scheduler.start()
        notify("READY=1")
        log.info("daemon started: %d target(s)", len(self.config.targets))

    def stop(self, *_: Any) -> None:
        self._stop.set()

    def healthy(self) -> bool:
        """No cycle has been running for longer than its target's `max_cycle_s`."""
        now = time.monotonic()
        limits = {t.name: t.max_cycle_s for t in self.config.targets}
        return all(
            now - started < limits.get(name, TargetConfig.max_cycle_s)
            for name, started in list(self._running.items())
        )

    def wait(self) -> None:
        """Block until stopped (signal, `stop()` or max_cycles), then shut down.

        Under systemd, pings the watchdog while healthy, so a hung cycle gets the
        service restarted (recovery then finishes what it kept).
        """
        ping_s = watchdog_interval_s()
        last_ping = 0.0
        while not self._stop.wait(0.2):
            if ping_s is not None and time.monotonic() - last_ping >= ping_s and self.healthy():
                notify("WATCHDOG=1")
                last_ping = time.monotonic()
        notify("STOPPING=1")
        self._scheduler.shutdown(wait=True)
        if self.notifier is not None:
            self.notifier.stop()
        if self.claim is not None:
            self.claim.release()
        log.info("daemon stopped")

    def run(self) -> None:
        """Start; stop on SIGTERM or SIGINT, reload on SIGHUP; return when stopped.

        Raises the StoreError that stopped acquisition, if one did.
        """
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self.stop)
            signal.signal(signal.SIGINT, self.stop)
            signal.signal(signal.SIGHUP, self.reload)
        self.start()
        self.wait()
        if self.fatal is not None:
            raise self.fatal
