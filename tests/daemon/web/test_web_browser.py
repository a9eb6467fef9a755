"""The dashboard as a person sees it: `crackwatch serve` opened in headless Chromium.

Each test copies a store of daily scans of a widening break (webstore.py), serves it
with the real command, and reads the rendered pages: the text shown, the SVG plots
present, the alert acknowledged by clicking its button. Screenshots are saved
(browser.screenshot) as artefacts of the run.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from browser import chromium_driver, click_and_load, screenshot, serving, submit_and_load
from sqlalchemy import text
from webstore import TARGET

from crackwatch.daemon.store import open_store

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


@pytest.mark.slow
def test_dashboard_pages_and_ack(state: Path, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    with serving(state) as (url, log), chromium_driver() as driver:
        driver.get(url)
        body = driver.find_element(By.TAG_NAME, "body").text
        assert TARGET in body
        assert "Open alerts" in body and "widened" in body
        # A row a target: its open alarm counted, B1 (widening 1 mm a day) its fastest.
        (row,) = driver.find_elements(By.CSS_SELECTOR, "table.targets tr[data-target]")
        cells = [c.text for c in row.find_elements(By.TAG_NAME, "td")]
        assert cells[0] == TARGET and cells[7] == "1 (alarm)"
        assert cells[9].startswith("B1 ") and "fastest widening (mm/day)" in body
        screenshot(driver, tmp_path, "dashboard-index")

        click_and_load(driver, driver.find_element(By.LINK_TEXT, TARGET))
        assert driver.find_element(By.TAG_NAME, "h1").text == TARGET
        rows = driver.find_elements(By.CSS_SELECTOR, "table.breaks tr")
        # B1's open alarm is said beside its label.
        assert [r.find_element(By.TAG_NAME, "td").text for r in rows[1:]] == ["B1 alarm", "B2"]
        assert "mm/day" in driver.find_element(By.TAG_NAME, "body").text
        screenshot(driver, tmp_path, "dashboard-target")

        click_and_load(driver, driver.find_element(By.LINK_TEXT, "B1"))
        assert f"{TARGET} B1" in driver.find_element(By.TAG_NAME, "h1").text
        plot = driver.find_element(By.CSS_SELECTOR, "svg.plot")
        assert plot.find_elements(By.CSS_SELECTOR, "path.band")
        assert plot.find_elements(By.CSS_SELECTOR, "path.trend")
        assert len(plot.find_elements(By.TAG_NAME, "circle")) == 6
        assert "mm/day" in driver.find_element(By.TAG_NAME, "body").text
        screenshot(driver, tmp_path, "dashboard-break")

        click_and_load(driver, driver.find_element(By.CSS_SELECTOR, "table a[href^='/scans/']"))
        depth = driver.find_element(By.CSS_SELECTOR, "svg.depthmap")
        drawn = depth.find_elements(By.CSS_SELECTOR, "g.break")
        labels = [g.get_attribute("data-break") for g in drawn]
        assert labels == ["B1", "B2"]
        assert (
            depth.find_element(By.TAG_NAME, "image")
            .get_attribute("href")
            .startswith("data:image/png;base64,")
        )
        # The embedded picture decoded: the browser gives it its natural size.
        assert (
            driver.execute_script(
                "const i = new Image(); i.src = arguments[0]; await i.decode();"
                " return i.naturalWidth;",
                depth.find_element(By.TAG_NAME, "image").get_attribute("href"),
            )
            > 10
        )
        screenshot(driver, tmp_path, "dashboard-scan")

        driver.get(url)
        click_and_load(driver, driver.find_element(By.CSS_SELECTOR, "div.alert button"))
        body = driver.find_element(By.TAG_NAME, "body").text
        assert "no open alerts" in body
        click_and_load(driver, driver.find_element(By.LINK_TEXT, TARGET))
        click_and_load(driver, driver.find_element(By.LINK_TEXT, "B1"))
        assert "acknowledged" in driver.find_element(By.TAG_NAME, "body").text
    assert " 500" not in log.read_text()


@pytest.mark.slow
def test_token_login_then_ack(state: Path, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    token = "s3cret-token-for-the-browser-test"
    token_file = tmp_path / "token"
    token_file.write_text(token + "\n")
    token_file.chmod(0o600)
    with serving(state, "--token-file", str(token_file)) as (url, log), chromium_driver() as driver:
        driver.get(url)
        click_and_load(driver, driver.find_element(By.CSS_SELECTOR, "div.alert button"))
        assert "Log in" in driver.find_element(By.TAG_NAME, "h1").text
        field = driver.find_element(By.NAME, "token")
        field.send_keys("not-the-token-at-all")
        submit_and_load(driver, field)
        assert "not accepted" in driver.find_element(By.TAG_NAME, "body").text
        field = driver.find_element(By.NAME, "token")
        field.send_keys(token)
        submit_and_load(driver, field)
        click_and_load(driver, driver.find_element(By.CSS_SELECTOR, "div.alert button"))
        assert "no open alerts" in driver.find_element(By.TAG_NAME, "body").text
        assert token not in driver.page_source
        screenshot(driver, tmp_path, "dashboard-after-login")
    assert token not in log.read_text()


@pytest.mark.slow
def test_tiers_and_health_alerts_as_a_person_sees_them(state: Path, tmp_path: Path) -> None:
    """A warning beside an alarm, and a target's and a scanner's health alerts with the
    overdue warning read from the store alone (no --config, no daemon running)."""
    from selenium.webdriver.common.by import By

    from crackwatch.daemon.store import AlertThresholds, check_alerts
    from crackwatch.daemon.store.cycles import fail_cycle, start_cycle
    from crackwatch.daemon.store.health import HealthSettings, set_schedule, update_health
    from crackwatch.daemon.store.status import last_scan_times
    from crackwatch.daemon.store.thresholds import Limits

    store = open_store(state)
    with store.session() as session:
        last_scan = session.execute(text("SELECT max(id) FROM scans")).scalar_one()
    # Widths are millimetres: far past a 0.1 mm warning, short of a 1 m alarm.
    tiers = AlertThresholds(width_mm=1000.0, warning=Limits(width_mm=0.1))
    warnings = check_alerts(store, last_scan, tiers)
    assert {a.level for a in warnings} == {"warning"}
    set_schedule(store, TARGET, 86400.0, 2.0)
    for _ in range(3):
        fail_cycle(store, start_cycle(store, TARGET), "no answer from the scanner", attempts=3)
    raised, _ = update_health(store, TARGET, HealthSettings())
    assert {a.kind for a in raised} == {"no_scan", "unreachable"}
    assert TARGET in last_scan_times(store)
    store.close()

    with serving(state) as (url, log), chromium_driver() as driver:
        driver.get(url)
        alerts = driver.find_elements(By.CSS_SELECTOR, "div.alert")
        by_kind = {a.get_attribute("data-kind") + ":" + a.get_attribute("data-level"): a
                   for a in alerts}  # fmt: skip
        assert {"width:warning", "change:alarm", "no_scan:alarm", "unreachable:alarm"} <= set(
            by_kind
        ), sorted(by_kind)
        assert by_kind["width:warning"].find_element(By.CSS_SELECTOR, ".level").text == "WARNING"
        assert by_kind["change:alarm"].find_element(By.CSS_SELECTOR, ".level").text == "ALARM"
        health = by_kind["no_scan:alarm"].text
        assert "no scan for" in health and f"{TARGET} B" not in health, "no break named"
        assert "cycles in a row failed" in by_kind["unreachable:alarm"].text
        colours = {
            k: driver.execute_script(
                "return getComputedStyle(arguments[0]).borderLeftColor", by_kind[k]
            )
            for k in ("width:warning", "change:alarm")
        }
        assert colours["width:warning"] != colours["change:alarm"], "the tiers look different"
        body = driver.find_element(By.TAG_NAME, "body").text
        assert "no scan for" in body and "intervals" in body
        screenshot(driver, tmp_path, "dashboard-health")

        click_and_load(driver, by_kind["unreachable:alarm"].find_element(By.TAG_NAME, "button"))
        kinds = [
            a.get_attribute("data-kind") for a in driver.find_elements(By.CSS_SELECTOR, "div.alert")
        ]
        assert "unreachable" not in kinds and "no_scan" in kinds
    assert " 500" not in log.read_text()
