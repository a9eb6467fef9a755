"""The dashboard as a person sees it: `crackwatch serve` opened in headless Chromium.

Each test copies a store of daily scans of a widening break (webstore.py), serves it
with the real command, and reads the rendered pages: the text shown, the SVG plots
present, the alert acknowledged by clicking its button. Screenshots are saved
(browser.screenshot) as artefacts of the run.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from browser import chromium_driver, screenshot, serving
from webstore import TARGET

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning")


@pytest.mark.slow
def test_dashboard_pages_and_ack(state: Path, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    with serving(state) as (url, log), chromium_driver() as driver:
        driver.get(url)
        body = driver.find_element(By.TAG_NAME, "body").text
        assert TARGET in body
        assert "Open alerts" in body and "widened" in body
        rows = driver.find_elements(By.CSS_SELECTOR, "table.breaks tr")
        assert [r.find_element(By.TAG_NAME, "td").text for r in rows[1:]] == ["B1", "B2"]
        assert "mm/day" in body or "rate" in body
        screenshot(driver, tmp_path, "dashboard-index")

        driver.find_element(By.LINK_TEXT, "B1").click()
        assert f"{TARGET} B1" in driver.find_element(By.TAG_NAME, "h1").text
        plot = driver.find_element(By.CSS_SELECTOR, "svg.plot")
        assert plot.find_elements(By.CSS_SELECTOR, "path.band")
        assert plot.find_elements(By.CSS_SELECTOR, "path.trend")
        assert len(plot.find_elements(By.TAG_NAME, "circle")) == 6
        assert "mm/day" in driver.find_element(By.TAG_NAME, "body").text
        screenshot(driver, tmp_path, "dashboard-break")

        driver.find_element(By.CSS_SELECTOR, "table a[href^='/scans/']").click()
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
        driver.find_element(By.CSS_SELECTOR, "div.alert button").click()
        body = driver.find_element(By.TAG_NAME, "body").text
        assert "no open alerts" in body
        driver.find_element(By.LINK_TEXT, "B1").click()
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
        driver.find_element(By.CSS_SELECTOR, "div.alert button").click()
        assert "Log in" in driver.find_element(By.TAG_NAME, "h1").text
        field = driver.find_element(By.NAME, "token")
        field.send_keys("not-the-token-at-all")
        field.submit()
        assert "not accepted" in driver.find_element(By.TAG_NAME, "body").text
        field = driver.find_element(By.NAME, "token")
        field.send_keys(token)
        field.submit()
        driver.find_element(By.CSS_SELECTOR, "div.alert button").click()
        assert "no open alerts" in driver.find_element(By.TAG_NAME, "body").text
        assert token not in driver.page_source
        screenshot(driver, tmp_path, "dashboard-after-login")
    assert token not in log.read_text()
