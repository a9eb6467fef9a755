"""Headless Chromium (Debian's `chromium` and `chromium-driver`) driven by Selenium, for the
dashboard's tests, and `crackwatch serve` run as a real process for it to open.

Outside CI a machine without them skips the browser tests with the reason; in CI
(`CI=true`) their absence fails, since CI installs them.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
DRIVER_NAMES = ("chromedriver",)
SCREENSHOT_DIR_ENV = "CRACKWATCH_SCREENSHOT_DIR"


def _which(names: Sequence[str]) -> str | None:
    return next((p for p in map(shutil.which, names) if p), None)


def browser_or_skip() -> tuple[str, str]:
    """Paths of chromium and chromedriver; skip (or fail in CI) when either is missing."""
    problem = None
    try:
        import selenium  # noqa: F401
    except ImportError:
        problem = "selenium is not installed (pip install 'crackwatch[webtest]')"
    chromium, driver = _which(CHROMIUM_NAMES), _which(DRIVER_NAMES)
    if problem is None and chromium is None:
        problem = "no chromium on PATH (apt-get install chromium)"
    if problem is None and driver is None:
        problem = "no chromedriver on PATH (apt-get install chromium-driver)"
    if problem is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the browser tests: {problem}")
        pytest.skip(problem)
    assert chromium is not None and driver is not None
    return chromium, driver


@contextmanager
def chromium_driver(width: int = 1280, height: int = 1400) -> Iterator[Any]:
    """A headless Chromium WebDriver; Selenium Manager is never asked to download anything."""
    chromium, driver_path = browser_or_skip()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in (
        "--headless=new",
        "--no-sandbox",  # CI runs as root
        "--disable-gpu",
        "--disable-dev-shm-usage",
        f"--window-size={width},{height}",
    ):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def click_and_load(driver: Any, element: Any, timeout_s: float = 30.0) -> None:
    """Click `element` (a link or a form's button) and wait until the page it leads to has
    loaded."""
    _load_after(driver, element.click, timeout_s)


def submit_and_load(driver: Any, field: Any, timeout_s: float = 30.0) -> None:
    """Submit the form that holds `field` and wait until the page it leads to has loaded."""
    _load_after(driver, field.submit, timeout_s)


def _load_after(driver: Any, action: Callable[[], None], timeout_s: float) -> None:
    """Run `action` and wait for the old document to go and the new one to be complete.
    Reading the page straight after a navigation races it: an empty page, or nodes of the
    old document that vanish under the next call."""
    from selenium.webdriver.support import expected_conditions
    from selenium.webdriver.support.ui import WebDriverWait

    old = driver.find_element("tag name", "html")
    action()
    wait = WebDriverWait(driver, timeout_s)
    wait.until(expected_conditions.staleness_of(old))
    wait.until(lambda d: d.execute_script("return document.readyState") == "complete")


def screenshot(driver: Any, tmp_path: Path, name: str) -> Path:
    """Save a full-page PNG under tmp_path, and under $CRACKWATCH_SCREENSHOT_DIR when set."""
    height = driver.execute_script("return document.documentElement.scrollHeight")
    driver.set_window_size(1280, max(800, min(int(height) + 40, 4000)))
    path = tmp_path / f"{name}.png"
    driver.save_screenshot(str(path))
    folder = os.environ.get(SCREENSHOT_DIR_ENV)
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(folder) / path.name)
        path = Path(folder) / path.name
    print(f"screenshot: {path}")
    return path


@contextmanager
def serving(state_dir: Path, *extra: str, timeout_s: float = 60.0) -> Iterator[tuple[str, Path]]:
    """`crackwatch serve --port 0` on state_dir; yields its URL and its log file."""
    log = state_dir.parent / f"serve-{time.monotonic_ns()}.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "crackwatch.daemon.cli", "serve", "--state-dir",
             str(state_dir), "--port", "0", *extra],
            stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + timeout_s
        url = None
        while url is None:
            found = re.search(r"http://127\.0\.0\.1:\d+/", log.read_text())
            if found:
                url = found.group(0)
            elif proc.poll() is not None:
                raise AssertionError(f"serve exited {proc.returncode}: {log.read_text()}")
            elif time.monotonic() > deadline:
                raise AssertionError(f"serve did not start: {log.read_text()}")
            else:
                time.sleep(0.1)
        yield url, log
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
