"""Health alerts in the store: no scan for N intervals, scanner unreachable, few points, a
scan that could not be measured; each raised once, cleared when it ends, shown by `status`
(from the store alone, the daemon dead) and told by the daemon."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from crackwatch.daemon.cli import main
from crackwatch.daemon.store import KeptScan, Store, mark_scan, open_alerts, record_scan
from crackwatch.daemon.store.cycles import advance_cycle, fail_cycle, start_cycle
from crackwatch.daemon.store.health import (
    HealthSettings,
    overdue,
    parse_health,
    recently_cleared,
    set_schedule,
    update_health,
)
from crackwatch.drivers.errors import InputError

T0 = dt.datetime(2027, 3, 1, tzinfo=dt.UTC)
HOUR = dt.timedelta(hours=1)
SETTINGS = HealthSettings(no_scan_intervals=2.0, unreachable_cycles=3, min_points_share=0.5)


def scan(store: Store, hours: float, points: int = 1000, target: str = "wall") -> int:
    when = T0 + hours * HOUR
    return record_scan(
        store,
        KeptScan(target, when, f"{hours}.ptx", "0" * 64, points, 0.007, scanner="HDS7000 #42"),
    )


def kinds(store: Store) -> list[str]:
    return sorted(a.kind for a in open_alerts(store))


def test_no_scan_for_n_intervals_from_the_store_alone(store: Store) -> None:
    scan(store, 0)
    assert overdue(store, T0 + 5 * HOUR) == {}, "no schedule known: nothing to tell"
    set_schedule(store, "wall", 3600.0, 2.0)
    assert overdue(store, T0 + 1.9 * HOUR) == {}
    late = overdue(store, T0 + 2.5 * HOUR)["wall"]
    assert late.intervals == pytest.approx(2.5) and "no scan for 2.5 intervals" in late.message
    assert overdue(store, T0 + 2.5 * HOUR, intervals_s={"wall": 7200.0}) == {}, "config's first"

    raised, cleared = update_health(store, "wall", SETTINGS, T0 + 3 * HOUR)
    assert [a.kind for a in raised] == ["no_scan"] and cleared == []
    (alert,) = open_alerts(store)
    assert alert.break_label is None and alert.level == "alarm" and alert.scan_id is None
    assert alert.to_json()["break"] is None and alert.to_json()["unit"] == "intervals"
    raised, cleared = update_health(store, "wall", SETTINGS, T0 + 4 * HOUR)
    assert raised == [] and cleared == [], "raised once"
    assert open_alerts(store)[0].value == pytest.approx(4.0), "its value follows"

    scan(store, 4.5)
    raised, cleared = update_health(store, "wall", SETTINGS, T0 + 4.6 * HOUR)
    assert raised == [] and [a.kind for a in cleared] == ["no_scan"]
    assert cleared[0].cleared_at is not None and open_alerts(store) == []
    assert [a.id for a in recently_cleared(store, T0)] == [alert.id]


def test_scanner_unreachable_for_n_cycles_then_back(store: Store) -> None:
    scan(store, 0)
    for n in range(1, 5):
        cycle = start_cycle(store, "wall")
        fail_cycle(store, cycle, "no answer from the scanner", attempts=3)
        raised, _ = update_health(store, "wall", SETTINGS, T0 + HOUR)
        assert [a.kind for a in raised] == (["unreachable"] if n == 3 else []), n
    (alert,) = open_alerts(store)
    assert alert.scanner == "HDS7000 #42" and "no answer from the scanner" in alert.message
    assert alert.to_json()["scanner"] == "HDS7000 #42"
    cycle = start_cycle(store, "wall")
    advance_cycle(store, cycle, "kept", scan_id=scan(store, 1))
    advance_cycle(store, cycle, "recorded")
    raised, cleared = update_health(store, "wall", SETTINGS, T0 + HOUR)
    assert raised == [] and [a.kind for a in cleared] == ["unreachable"]


def test_a_processing_failure_is_not_an_unreachable_scanner(store: Store) -> None:
    for hours in range(4):
        cycle = start_cycle(store, "wall")
        scan_id = scan(store, hours)
        advance_cycle(store, cycle, "kept", scan_id=scan_id)
        fail_cycle(store, cycle, "processing failed: no panel", attempts=1)
        mark_scan(store, scan_id, "failed", error="no reference surface could be fitted")
    raised, _ = update_health(store, "wall", SETTINGS, T0 + 4 * HOUR)
    assert [a.kind for a in raised] == ["fit_failed"]
    assert "could not be measured: no reference surface" in raised[0].message
    mark_scan(store, scan(store, 5), "processed")
    _, cleared = update_health(store, "wall", SETTINGS, T0 + 5 * HOUR)
    assert [a.kind for a in cleared] == ["fit_failed"]


def test_few_points_against_the_median_of_the_usual(store: Store) -> None:
    for hours, points in enumerate([1000, 1010]):
        scan(store, hours, points)
    scan(store, 2, 300)
    assert update_health(store, "wall", SETTINGS, T0 + 2 * HOUR)[0] == [], "three usual needed"
    scan(store, 3, 990)
    scan(store, 4, 1005)
    assert update_health(store, "wall", SETTINGS, T0 + 4 * HOUR) == ([], [])
    scan(store, 5, 300)
    (alert,), _ = update_health(store, "wall", SETTINGS, T0 + 5 * HOUR)
    assert alert.kind == "few_points" and "30% of the usual" in alert.message
    assert alert.value == pytest.approx(300 / 1000) and alert.scanner == "HDS7000 #42"
    scan(store, 6, 310)
    assert update_health(store, "wall", SETTINGS, T0 + 6 * HOUR) == ([], []), "one episode"
    scan(store, 7, 1000)
    assert [a.kind for a in update_health(store, "wall", SETTINGS, T0 + 7 * HOUR)[1]] == [
        "few_points"
    ]


def test_an_acknowledged_health_alert_is_not_raised_again_while_it_lasts(store: Store) -> None:
    from crackwatch.daemon.store import acknowledge_alert

    scan(store, 0)
    set_schedule(store, "wall", 3600.0, 2.0)
    (alert,), _ = update_health(store, "wall", SETTINGS, T0 + 3 * HOUR)
    acknowledge_alert(store, alert.id)
    assert update_health(store, "wall", SETTINGS, T0 + 4 * HOUR) == ([], [])
    assert open_alerts(store) == []


def test_parse_health() -> None:
    assert parse_health({}, "c.toml") == HealthSettings()
    assert parse_health({"no_scan_intervals": 3}, "c.toml").no_scan_intervals == 3.0
    for raw, message in [
        ({"no_scan": 3}, "c.toml: health.no_scan: unknown key"),
        (
            {"no_scan_intervals": 0.5},
            r"health.no_scan_intervals: must be within \[1, inf\]",
        ),
        ({"min_points_share": 2}, r"health.min_points_share: must be within \[0, 1\], got 2"),
        ({"unreachable_cycles": 2.5}, "health.unreachable_cycles: must be a whole number"),
        ({"unreachable_cycles": "3"}, "health.unreachable_cycles: must be a number, got str"),
    ]:
        with pytest.raises(InputError, match=message):
            parse_health(raw, "c.toml")


def test_status_shows_health_with_the_daemon_dead(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from crackwatch.daemon.store import open_store, upgrade

    state = tmp_path / "state"
    store = open_store(state)
    upgrade(store)
    now = dt.datetime.now(dt.UTC)
    record_scan(store, KeptScan("wall", now - 5 * HOUR, "a.ptx", "0" * 64, 1000, 0.007))
    set_schedule(store, "wall", 3600.0, 2.0)  # the daemon scheduled it, then died
    for _ in range(3):
        fail_cycle(store, start_cycle(store, "wall"), "no answer", attempts=3)
    update_health(store, "wall", SETTINGS)
    store.close()
    assert main(["status", "--state-dir", str(state)]) == 0
    out = capsys.readouterr().out
    assert "WARNING: no scan for 5.0 intervals" in out, out
    assert "ALARM alert" in out and "wall unreachable" in out and "wall no_scan" in out


def test_bad_health_configuration_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.toml"
    path.write_text(
        '[[target]]\nname = "a"\nbackend = "sim"\ninterval_s = 60\n'
        "[health]\nno_scan_intervals = -1\n"
    )
    assert main(["config", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "health.no_scan_intervals" in err[0]
    assert "-1" in err[0]


def test_the_daemon_raises_no_scan_while_its_folder_stays_empty(
    tmp_path: Path, store: Store
) -> None:
    from crackwatch.daemon.config import Config, TargetConfig
    from crackwatch.daemon.scheduler import Daemon

    watch = tmp_path / "watch"
    watch.mkdir()
    now = dt.datetime.now(dt.UTC)
    old = record_scan(
        store, KeptScan("wall", now - dt.timedelta(seconds=30), "o.ptx", "0" * 64, 1000, None)
    )
    mark_scan(store, old, "processed")
    target = TargetConfig(
        "wall", "folder", interval_s=0.2, scanner={"folder": str(watch), "stable_s": 0}
    )
    config = Config(targets=(target,), health=HealthSettings(no_scan_intervals=5))
    Daemon(config, tmp_path / "state", store, max_cycles=2).run()
    (alert,) = open_alerts(store)
    assert alert.kind == "no_scan" and alert.threshold == 5
    assert "no scan for" in alert.message
    assert overdue(store)["wall"].interval_s == 0.2, "the schedule is in the store"


def test_a_target_that_never_delivered_a_scan_is_overdue_from_its_first_schedule(
    store: Store,
) -> None:
    set_schedule(store, "new", 3600.0, 2.0, T0)
    assert overdue(store, T0 + 1.9 * HOUR) == {}
    late = overdue(store, T0 + 2.5 * HOUR)["new"]
    assert late.intervals == pytest.approx(2.5) and not late.scanned and late.last_scan == T0
    assert "none ever delivered, scheduled 2027-03-01 00:00:00 UTC" in late.message
    # A daemon restarted later schedules it again: it counts from the first schedule still.
    set_schedule(store, "new", 3600.0, 2.0, T0 + 2 * HOUR)
    assert overdue(store, T0 + 2.5 * HOUR)["new"].last_scan == T0
    raised, _ = update_health(store, "new", SETTINGS, T0 + 3 * HOUR)
    assert [a.kind for a in raised] == ["no_scan"] and "none ever delivered" in raised[0].message
    scan(store, 3.5, target="new")
    raised, cleared = update_health(store, "new", SETTINGS, T0 + 3.6 * HOUR)
    assert raised == [] and [a.kind for a in cleared] == ["no_scan"], "its first scan ends it"
    late = overdue(store, T0 + 6 * HOUR)["new"]
    assert late.scanned and late.intervals == pytest.approx(2.5), "from its scan from then on"


def test_the_daemon_raises_no_scan_for_a_folder_that_never_delivered(
    tmp_path: Path, store: Store, capsys: pytest.CaptureFixture[str]
) -> None:
    """A folder target whose scanner never wrote a file: its idle cycles raise no_scan
    after its intervals from the daemon's first schedule, and the dashboard's health says
    it with the daemon gone."""
    from crackwatch.daemon.config import Config, TargetConfig
    from crackwatch.daemon.scheduler import Daemon
    from crackwatch.daemon.store.status import status

    watch = tmp_path / "watch"
    watch.mkdir()
    target = TargetConfig(
        "never", "folder", interval_s=0.2, scanner={"folder": str(watch), "stable_s": 0}
    )
    config = Config(targets=(target,), health=HealthSettings(no_scan_intervals=2))
    Daemon(config, tmp_path / "state", store, max_cycles=4).run()
    (alert,) = open_alerts(store)
    assert alert.kind == "no_scan" and alert.target == "never" and alert.threshold == 2
    assert "none ever delivered" in alert.message
    late = overdue(store)["never"]
    assert not late.scanned and late.intervals >= 2
    (row,) = status(store)
    assert row["scans"] == 0 and row["open_alerts"] == 1 and row["scheduled_at"] is not None
    pytest.importorskip("fastapi", reason="the web extra is not installed")
    from crackwatch.daemon.web.queries import target_health

    (health,) = target_health(store, {})
    assert health.last_scan is None and health.is_overdue(dt.datetime.now(dt.UTC))
