"""Tiered alerts: warning and alarm thresholds per target, escalation, one message per level."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest

from crackwatch.daemon.cli import main
from crackwatch.daemon.config import Config, TargetConfig, load_config
from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.notifications.outbox import Notifier
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import (
    AlertThresholds,
    KeptScan,
    Store,
    check_alerts,
    open_alerts,
    record_measurements,
    record_scan,
)
from crackwatch.daemon.store.thresholds import Limits, parse_alert_thresholds
from crackwatch.drivers.errors import InputError, StoreError

T0 = dt.datetime(2027, 5, 1, 6, 0, tzinfo=dt.UTC)
TIERS = AlertThresholds(width_mm=6.5, warning=Limits(width_mm=5.5))

TARGET = '[[target]]\nname = "{name}"\nbackend = "sim"\ninterval_s = 60\n'


def crack(width_mm: float, sigma_mm: float = 0.1) -> MeasuredBreak:
    x = np.linspace(0.0, 0.2, 21)
    return MeasuredBreak(
        centerline_m=np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]),
        width_profile_m=np.full(21, width_mm * 1e-3),
        width_sigma_m=sigma_mm * 1e-3,
        length_m=0.2,
        depth_m=0.004,
        n_points=300,
    )


def scan_of(store: Store, day: int, width_mm: float, target: str = "wall") -> int:
    scan = record_scan(
        store,
        KeptScan(target, T0 + dt.timedelta(days=day), f"{target}{day}.ptx", f"{day:064}", 10, None),
    )
    record_measurements(store, scan, [crack(width_mm)])
    return scan


def test_a_warning_escalates_to_an_alarm_once_and_never_back(store: Store) -> None:
    told = []
    for day, width in enumerate([5.0, 6.0, 6.0, 6.0, 7.0, 7.0, 7.2, 6.0, 6.0, 6.0]):
        told.append(check_alerts(store, scan_of(store, day, width), TIERS))
    # Settled width (median of the last three, the least of fewer) - 2 sigma vs 5.5 / 6.5.
    assert [len(t) for t in told] == [0, 0, 1, 0, 0, 1, 0, 0, 0, 0]
    (warning,), (alarm,) = told[2], told[5]
    assert warning.level == "warning" and warning.threshold == 5.5
    assert warning.escalated_at is None
    assert alarm.id == warning.id, "the same alert, escalated"
    assert alarm.level == "alarm" and alarm.threshold == 6.5 and alarm.escalated_at is not None
    (still,) = open_alerts(store)
    assert still.level == "alarm", "an open alarm does not go back to a warning"
    assert still.threshold == 6.5 and "above 6.500 mm" in still.message
    assert still.to_json()["level"] == "alarm"


def test_an_alarm_at_once_is_one_alert_at_the_alarm_level(store: Store) -> None:
    told = [check_alerts(store, scan_of(store, d, w), TIERS) for d, w in enumerate([7, 7, 7, 7])]
    assert [len(t) for t in told] == [1, 0, 0, 0]
    assert told[0][0].level == "alarm" and told[0][0].escalated_at is None


def test_each_target_is_checked_against_its_own_thresholds(tmp_path: Path, store: Store) -> None:
    path = tmp_path / "site.toml"
    path.write_text(
        TARGET.format(name="strict")
        + "[target.alerts.alarm]\nwidth_mm = 5.0\n"
        + TARGET.format(name="default")
        + "[alerts]\nk_sigma = 2\n[alerts.warning]\nwidth_mm = 4.0\n"
        + "[alerts.alarm]\nwidth_mm = 9.0\n"
    )
    config = load_config(path)
    strict, default = (config.alerts_of(t) for t in config.targets)
    assert default == AlertThresholds(width_mm=9.0, warning=Limits(width_mm=4.0))
    assert strict == AlertThresholds(width_mm=5.0, warning=Limits(width_mm=4.0)), "key by key"
    for name in ("strict", "default"):
        limits = config.alerts_of(next(t for t in config.targets if t.name == name))
        levels = [
            a.level
            for d in range(3)
            for a in check_alerts(store, scan_of(store, d, 6, name), limits)
        ]
        assert levels == (["alarm"] if name == "strict" else ["warning"]), name


def test_flat_keys_are_the_alarm_tier() -> None:
    assert parse_alert_thresholds({"change_mm": 1.0}, "c.toml") == AlertThresholds(change_mm=1.0)
    tiered = parse_alert_thresholds(
        {"alarm": {"change_mm": 1.0}, "warning": {"change_mm": 0.4, "rate_mm_per_day": 0.01}},
        "c.toml",
    )
    assert tiered.alarm == Limits(change_mm=1.0)
    assert tiered.warning == Limits(change_mm=0.4, rate_mm_per_day=0.01)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[alerts.warning]\nchange_mm = 1.0\n[alerts.alarm]\nchange_mm = 1.0\n",
         "alerts.warning.change_mm: must be below the alarm's 1, got 1"),
        ("[alerts]\nchange_mm = 1.0\n[alerts.alarm]\nchange_mm = 2.0\n",
         "alerts.change_mm: given twice"),
        ("[alerts.warning]\nwidth = 1.0\n", "alerts.warning.width: unknown key"),
        ("[alerts.warning]\nwidth_mm = -1\n", "alerts.warning.width_mm: must be positive, got -1"),
        ('[alerts]\nwarning = "high"\n', "alerts.warning: must be a table"),
        ("[alerts.alarm]\nrate_mm_per_day = \"fast\"\n",
         "alerts.alarm.rate_mm_per_day: must be a number, got str 'fast'"),
        ("[[target.alerts]]\n", "target[0].alerts: must be a table"),
        ("[target.alerts.warning]\nchange_mm = 3.0\n[alerts.alarm]\nchange_mm = 2.0\n",
         "target[0].alerts.warning.change_mm: must be below the alarm's 2, got 3"),
    ],
)  # fmt: skip
def test_bad_thresholds_name_the_file_the_key_and_the_value(
    tmp_path: Path, text: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "site.toml"
    path.write_text(TARGET.format(name="wall") + text)
    with pytest.raises(InputError) as err:
        load_config(path)
    assert str(err.value) == f"{path}: {message}" or str(err.value).startswith(f"{path}: {message}")
    assert main(["config", "check", str(path)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and message in lines[0]


def test_one_message_per_alert_and_one_more_on_escalation(tmp_path: Path, store: Store) -> None:
    sent: list[str] = []
    config = Config(targets=(TargetConfig("wall", "sim", interval_s=60.0),), alerts=TIERS)
    daemon = Daemon(config, tmp_path, store)
    daemon.notifier = Notifier(tmp_path, ["json://h/x"], sender=lambda u, t, b: sent.append(t))

    def cycle(day: int, width: float) -> None:
        check_alerts(store, scan_of(store, day, width), TIERS)
        daemon._post_alerts()
        daemon.notifier.flush()

    for day, width in enumerate([6.0, 6.0, 6.0, 6.0]):
        cycle(day, width)
    assert sent == ["crackwatch warning: wall B1 width"]
    for day, width in enumerate([7.0, 7.0, 7.5, 6.0, 6.0, 6.0], start=4):
        cycle(day, width)
    assert sent == [
        "crackwatch warning: wall B1 width",
        "crackwatch alarm (was a warning): wall B1 width",
    ], "the escalation told once, the alarm's later scans not at all"
    restarted = Daemon(config, tmp_path, store)
    restarted.notifier = Notifier(tmp_path, ["json://h/x"], sender=lambda u, t, b: sent.append(t))
    restarted._post_alerts()
    restarted.notifier.flush()
    assert len(sent) == 2, "nothing told twice after a restart"


def test_an_escalation_seen_before_its_warning_was_told_is_one_alarm_message(
    tmp_path: Path, store: Store
) -> None:
    sent: list[str] = []
    config = Config(targets=(TargetConfig("wall", "sim", interval_s=60.0),), alerts=TIERS)
    daemon = Daemon(config, tmp_path, store)
    daemon.notifier = Notifier(tmp_path, ["json://h/x"], sender=lambda u, t, b: sent.append(t))
    # Recovery on start: several scans processed before anything is posted.
    for day, width in enumerate([6.0, 6.0, 6.0, 7.0, 7.0]):
        check_alerts(store, scan_of(store, day, width), TIERS)
    daemon._post_alerts()
    daemon._post_alerts()
    daemon.notifier.flush()
    assert sent == ["crackwatch alarm: wall B1 width"]


def test_another_daemons_targets_are_not_told(tmp_path: Path, store: Store) -> None:
    sent: list[str] = []
    for day in range(3):
        check_alerts(store, scan_of(store, day, 7.0, target="theirs"), TIERS)
    config = Config(targets=(TargetConfig("mine", "sim", interval_s=60.0),), alerts=TIERS)
    daemon = Daemon(config, tmp_path, store)
    daemon.notifier = Notifier(tmp_path, ["json://h/x"], sender=lambda u, t, b: sent.append(t))
    daemon._post_alerts()
    daemon.notifier.flush()
    assert sent == [] and len(open_alerts(store)) == 1


def test_revision_0009_keeps_old_alerts_as_alarms_and_back(new_database) -> None:
    from sqlalchemy import text

    from crackwatch.daemon.store import downgrade, open_store, upgrade

    store = open_store(new_database())
    upgrade(store)
    for day in range(3):  # recorded by today's code, then the schema taken back to 0008
        scan_of(store, day, 7.0)
    downgrade(store, "0008")
    now = dt.datetime.now(dt.UTC)
    with store.session() as s:  # an alert as revision 0008 wrote it
        s.execute(
            text(
                "INSERT INTO alerts (target_id, break_id, scan_id, last_scan_id, kind, value, "
                "uncertainty, threshold, message, raised_at, updated_at) VALUES "
                "(1, 1, 1, 3, 'width', 7, 0.1, 6.5, 'wide', :now, :now)"
            ),
            {"now": now},
        )
        s.commit()
    upgrade(store)
    (old,) = open_alerts(store)
    assert old.level == "alarm" and old.break_label == "B1"
    with store.session() as s:
        s.execute(
            text(
                "INSERT INTO alerts (target_id, kind, level, value, uncertainty, threshold, "
                "message, raised_at, updated_at) VALUES (1, 'no_scan', 'alarm', 3, 0, 2, 'm', "
                ":now, :now)"
            ),
            {"now": now},
        )
        s.commit()
    assert {a.kind for a in open_alerts(store)} == {"width", "no_scan"}
    with pytest.raises(StoreError, match=r"ck_alerts_level|CHECK"), store.session() as s:
        s.execute(text("UPDATE alerts SET level = 'panic'"))
        s.commit()
    downgrade(store, "0008")
    with store.session() as s:
        assert s.execute(text("SELECT kind FROM alerts")).scalars().all() == ["width"]
    upgrade(store)
    assert [a.level for a in open_alerts(store)] == ["alarm"]
    store.close()
