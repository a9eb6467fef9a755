"""Trend figures and alerts on real SQLite files: hand-computed regression, thresholds vs noise."""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    AlertThresholds,
    KeptScan,
    Store,
    acknowledge_alert,
    break_history,
    break_series,
    check_alerts,
    growth_rates,
    history,
    notify,
    open_alerts,
    parse_alert_thresholds,
    record_measurements,
    record_scan,
)
from crackwatch.daemon.store.alerts import (
    Crossing,
    TrendSeries,
    crossings_in_scan,
    run_alert_command,
)
from crackwatch.daemon.store.alerts import crossings as series_crossings
from crackwatch.daemon.store.models import Break, Measurement, ScanRecord, Target
from crackwatch.daemon.store.status import status
from crackwatch.drivers.errors import InputError

T0 = dt.datetime(2027, 5, 1, 6, 0, tzinfo=dt.UTC)
DAY = dt.timedelta(days=1)


def crack(y_m: float, width_mm: float, sigma_mm: float = 0.1) -> MeasuredBreak:
    x = np.linspace(0.0, 0.2, 21)
    return MeasuredBreak(
        centerline_m=np.column_stack([x, np.full_like(x, y_m), np.zeros_like(x)]),
        width_profile_m=np.full(21, width_mm * 1e-3),
        width_sigma_m=sigma_mm * 1e-3,
        length_m=0.2,
        depth_m=0.004,
        n_points=300,
    )


def crossings(
    name: str, days: np.ndarray, width: np.ndarray, sigma: np.ndarray, limits: AlertThresholds
) -> list[Crossing]:
    return series_crossings(name, TrendSeries.of_widths(days, width, sigma), limits)


def add(store: Store, day: float, widths_mm: list[float], sigma_mm: float = 0.1) -> int:
    scan = record_scan(
        store, KeptScan("panel-a", T0 + day * DAY, f"{day}.ptx", f"{day:064}", 10, None)
    )
    record_measurements(store, scan, [crack(0.1 * i, w, sigma_mm) for i, w in enumerate(widths_mm)])
    return scan


def test_trend_matches_hand_regression(store: Store) -> None:
    days = [0.0, 1.0, 2.0, 4.0]
    widths_mm = [5.0, 5.2, 5.3, 5.9]
    for day, w in zip(days, widths_mm, strict=True):
        add(store, day, [w])
    trend = break_history(store, "panel-a", "B1").trend()
    # By hand: mean t 1.75 d, mean w 5.35 mm; Sxx 8.75, Sxy 1.95, Syy 0.45.
    rate = 1.95 / 8.75
    se = math.sqrt((0.45 - 1.95 * 1.95 / 8.75) / (4 - 2) / 8.75)
    t_2 = 4.30265  # Student's t, 97.5 % point, 2 degrees of freedom (tables)
    assert trend.n == 4
    assert trend.rate_mm_per_day == pytest.approx(rate, rel=1e-9)
    assert trend.rate_se_mm_per_day == pytest.approx(se, rel=1e-9)
    low, high = trend.rate_ci95_mm_per_day
    assert (low, high) == pytest.approx((rate - t_2 * se, rate + t_2 * se), rel=1e-5)
    # Equal sigmas of 0.1 mm propagate to 0.1 / sqrt(Sxx) on the slope.
    assert trend.rate_sigma_mm_per_day == pytest.approx(0.1 / math.sqrt(8.75), rel=1e-9)
    assert trend.change_mm == pytest.approx(0.9)
    assert trend.change_sigma_mm == pytest.approx(math.sqrt(0.02))
    assert trend.change_since_previous_mm == pytest.approx(0.6)
    assert trend.change_since_previous_sigma_mm == pytest.approx(math.sqrt(0.02))
    # The record path and the array path agree.
    assert growth_rates(history(store))[("panel-a", "B1")] == trend


def test_series_arrays_and_windows(store: Store) -> None:
    for day in range(5):
        add(store, day, [2.0 + 0.1 * day, 3.0])
    b1 = break_history(store, "panel-a", "B1", since=T0 + DAY, until=T0 + 4 * DAY)
    assert b1.width_mm == pytest.approx([2.1, 2.2, 2.3])
    assert b1.datetimes() == [T0 + DAY, T0 + 2 * DAY, T0 + 3 * DAY]
    assert b1.days() == pytest.approx([0.0, 1.0, 2.0])
    assert b1.width_sigma_mm == pytest.approx([0.1] * 3)
    series = break_series(store, target="panel-a")
    assert [(s.break_label, len(s)) for s in series] == [("B1", 5), ("B2", 5)]
    assert series[1].trend().rate_mm_per_day == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="no break 'B9'"):
        break_history(store, "panel-a", "B9")
    assert len(break_history(store, "panel-a", "B1", since=T0 + 9 * DAY)) == 0


def test_width_alert_fires_beyond_the_uncertainty_only(store: Store) -> None:
    limits = AlertThresholds(width_mm=2.5)
    # B1: 3.0 - 2 * 0.1 = 2.8 > 2.5 fires. B2: 2.6 is over 2.5, but 2.6 - 0.2 is not.
    scan = add(store, 0, [3.0, 2.6])
    raised = check_alerts(store, scan, limits)
    assert [(a.break_label, a.kind) for a in raised] == [("B1", "width")]
    assert (raised[0].value, raised[0].uncertainty, raised[0].threshold) == pytest.approx(
        (3.0, 0.1, 2.5)
    )
    # Still over the threshold next scan: the open alert is updated, not raised again;
    # its value is what one scan cannot move (the least of two, the median of three).
    later = add(store, 1, [3.1, 2.6])
    assert check_alerts(store, later, limits) == []
    (still,) = open_alerts(store)
    assert (still.id, still.scan_id, still.last_scan_id) == (raised[0].id, scan, later)
    assert still.value == pytest.approx(3.0)
    assert status(store)[0]["open_alerts"] == 1
    # Acknowledged, it closes; crossing again raises a new one.
    acknowledge_alert(store, still.id)
    assert open_alerts(store) == []
    with pytest.raises(InputError, match="already acknowledged"):
        acknowledge_alert(store, still.id)
    with pytest.raises(InputError, match="no alert with id 99"):
        acknowledge_alert(store, 99)
    again = check_alerts(store, add(store, 2, [3.2, 2.6]), limits)
    assert [a.id for a in again] != [still.id] and len(again) == 1


def test_change_alert_needs_more_than_the_noise(store: Store) -> None:
    limits = AlertThresholds(change_mm=0.1)
    assert check_alerts(store, add(store, 0, [2.0]), limits) == []
    # +0.15 mm is over 0.1 mm, but its uncertainty is 0.14 mm: 0.15 - 0.28 < 0.1.
    assert check_alerts(store, add(store, 1, [2.15]), limits) == []
    # +0.6 mm: 0.6 - 0.28 = 0.32 > 0.1, but one scan alone: the median of the last
    # three changes (0, 0.15, 0.6) is 0.15.
    assert check_alerts(store, add(store, 2, [2.6]), limits) == []
    # The next scan confirms it: the median of (0.15, 0.6, 0.6) fires.
    (alert,) = check_alerts(store, add(store, 3, [2.6]), limits)
    assert alert.kind == "change"
    assert (alert.value, alert.uncertainty) == pytest.approx((0.6, math.sqrt(0.02)))
    record = alert.to_json()
    assert (record["break"], record["unit"], record["acknowledged_at"]) == ("B1", "mm", None)


def test_rate_alert_on_a_real_trend_not_on_noise() -> None:
    days = np.arange(10.0)
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.05, 10)
    sigma = np.full(10, 0.05)
    limits = AlertThresholds(rate_mm_per_day=0.05)
    # 0.1 mm/day with 0.05 mm noise: the 95 % interval is far above 0.05.
    (growing,) = crossings("B1", days, 2.0 + 0.1 * days + noise, sigma, limits)
    assert growing.kind == "rate" and growing.value == pytest.approx(0.1, abs=0.02)
    # 0.06 mm/day over 3 days: over the threshold, but t(0.975, 1) = 12.7 says not proven.
    assert crossings("B1", days[:3], 2.0 + 0.06 * days[:3], sigma[:3], limits) == []
    # Flat and noisy: nothing.
    assert crossings("B1", days, 2.0 + noise, sigma, limits) == []
    # Three points on a perfect line have no residual, but the widths' own 0.05 mm
    # sigma still bounds the rate: 0.2 - 12.7 * 0.035 < 0.05, no alert.
    assert crossings("B1", days[:3], 2.0 + 0.2 * days[:3], sigma[:3], limits) == []
    # A window drops an old step: the last 4 days are flat.
    stepped = np.where(days < 5, 2.0, 3.0) + noise
    assert crossings("B1", days, stepped, sigma, limits)
    windowed = AlertThresholds(rate_mm_per_day=0.05, rate_window_days=3.0)
    assert crossings("B1", days, stepped, sigma, windowed) == []


def test_alert_command_gets_json_and_environment(store: Store, tmp_path: Path) -> None:
    out = tmp_path / "alert.json"
    script = (
        "import json, os, sys; d = json.load(sys.stdin); "
        "d['env_break'] = os.environ['CRACKWATCH_ALERT_BREAK']; "
        f"open({str(out)!r}, 'w').write(json.dumps(d))"
    )
    limits = AlertThresholds(width_mm=1.0, command=(sys.executable, "-c", script))
    raised = check_alerts(store, add(store, 0, [3.0]), limits)
    start = time.monotonic()
    threads = notify(raised, limits)
    assert time.monotonic() - start < 0.5  # the caller never waits for the command
    for t in threads:
        t.join(10)
    record = json.loads(out.read_text())
    assert (record["target"], record["break"], record["kind"], record["env_break"]) == (
        "panel-a",
        "B1",
        "width",
        "B1",
    )
    assert record["value"] == pytest.approx(3.0)


def test_alert_command_that_hangs_is_killed(store: Store, caplog: pytest.LogCaptureFixture) -> None:
    limits = AlertThresholds(width_mm=1.0)
    (alert,) = check_alerts(store, add(store, 0, [3.0]), limits)
    with caplog.at_level(logging.ERROR):
        thread = run_alert_command(
            alert, [sys.executable, "-c", "import time; time.sleep(30)"], 0.3
        )
        thread.join(10)
        missing = run_alert_command(alert, ["/nonexistent/notify"], 1.0)
        missing.join(10)
    assert not thread.is_alive()
    assert "killed after 0.3 s" in caplog.text
    assert "cannot start" in caplog.text


def test_parse_alert_thresholds() -> None:
    parsed = parse_alert_thresholds(
        {"width_mm": 5, "rate_mm_per_day": 0.01, "k_sigma": 3, "command": "notify --to ops"},
        "site.toml",
    )
    assert parsed == AlertThresholds(
        width_mm=5.0, rate_mm_per_day=0.01, k_sigma=3.0, command=("notify", "--to", "ops")
    )
    assert parse_alert_thresholds({}, "site.toml") == AlertThresholds()
    for raw, message in [
        ({"width": 5}, "site.toml: alerts.width: unknown key"),
        ({"width_mm": "5"}, "site.toml: alerts.width_mm: must be a number"),
        ({"width_mm": 0}, "site.toml: alerts.width_mm: must be positive"),
        ({"change_mm": -1}, "site.toml: alerts.change_mm: must be zero or more"),
        ({"k_sigma": True}, "site.toml: alerts.k_sigma: must be a number"),
        ({"command": [1]}, "site.toml: alerts.command: must be a string or an array"),
        ({"command": ""}, "site.toml: alerts.command: must not be empty"),
        ({"command_timeout_s": 0}, "site.toml: alerts.command_timeout_s: must be positive"),
    ]:
        with pytest.raises(InputError, match=message):
            parse_alert_thresholds(raw, "site.toml")


def _reference(store: Store, scan_id: int, limits: AlertThresholds) -> dict[str, list[Crossing]]:
    """The full computation: each break's whole series up to the scan, through `crossings`."""
    with store.session() as s:
        when = s.get(ScanRecord, scan_id).time
        labels = s.execute(
            select(Target.name, Break.label)
            .join(Break, Break.target_id == Target.id)
            .join(Measurement, Measurement.break_id == Break.id)
            .where(Measurement.scan_id == scan_id)
        ).all()
    found = {}
    for target, label in labels:
        series = break_history(store, target, label, until=when + dt.timedelta(microseconds=1))
        name = f"{target} {label}"
        found[name] = crossings(name, series.days(), series.width_mm, series.width_sigma_mm, limits)
    return found


def _figures(found: dict[str, list[Crossing]]) -> dict[str, list[tuple[str, float, float]]]:
    return {name: [(c.kind, c.value, c.uncertainty) for c in cs] for name, cs in found.items()}


def _assert_same(got: dict[str, list[Crossing]], expected: dict[str, list[Crossing]]) -> None:
    assert got.keys() == expected.keys()
    for name in got:
        g, e = _figures(got)[name], _figures(expected)[name]
        assert [k for k, *_ in g] == [k for k, *_ in e], name
        for (_, gv, gu), (_, ev, eu) in zip(g, e, strict=True):
            assert gv == pytest.approx(ev, rel=1e-7, abs=1e-10)
            assert gu == pytest.approx(eu, rel=1e-6, abs=1e-10)


@pytest.mark.slow
def test_incremental_check_agrees_with_the_full_history(store: Store) -> None:
    rng = np.random.default_rng(11)
    quarter = dt.timedelta(hours=6)
    every = AlertThresholds(width_mm=2.5, change_mm=0.3, rate_mm_per_day=0.02)
    # 2.7 days is no multiple of the 6 h spacing: no measurement on the window's edge.
    windowed = AlertThresholds(
        width_mm=2.5, change_mm=0.3, rate_mm_per_day=0.02, rate_window_days=2.7
    )
    kinds: set[str] = set()
    quiet = 0
    scans = []
    for i in range(80):
        day = i / 4
        breaks = [crack(0.0, 2.0 + 0.05 * day + rng.normal(0, 0.02), 0.05)]
        if not 40 <= i < 45:  # B2 is missed for five scans
            breaks.append(crack(0.1, 3.0 + rng.normal(0, 0.05), 0.05))
        if i >= 20:  # B3 appears and widens fast
            breaks.append(crack(0.2, 1.0 + 0.3 * (day - 5) + rng.normal(0, 0.02), 0.05))
        scan = record_scan(
            store, KeptScan("panel-a", T0 + i * quarter, f"{i}.ptx", f"{i:064}", 10, None)
        )
        record_measurements(store, scan, breaks)
        scans.append(scan)
        for limits in (every, windowed):
            got = crossings_in_scan(store, scan, limits)
            _assert_same(got, _reference(store, scan, limits))
            kinds |= {c.kind for cs in got.values() for c in cs}
            quiet += sum(not cs for cs in got.values())
    # Not vacuous: every kind fired somewhere, and some breaks crossed nothing.
    assert kinds == {"width", "change", "rate"} and quiet > 0

    # Recovery records an older scan last: checked on the history up to it, and the
    # latest scan's running sums now include it.
    old = record_scan(
        store, KeptScan("panel-a", T0 + 10 * quarter + dt.timedelta(hours=3), "o", "o", 1, None)
    )
    record_measurements(store, old, [crack(0.0, 2.2, 0.05), crack(0.1, 3.4, 0.05)])
    for scan in (old, scans[-1], scans[30]):
        for limits in (every, windowed):
            _assert_same(crossings_in_scan(store, scan, limits), _reference(store, scan, limits))
