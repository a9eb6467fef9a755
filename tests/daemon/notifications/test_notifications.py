"""Notifications: apprise to a webhook receiver on loopback, a failed delivery retried, secrets
masked, once per key across restarts; the daemon's alerts and health alerts; the [notify]
configuration."""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from crackwatch.daemon.notifications.channels import (
    NotifyConfig,
    mask,
    parse_notify,
    read_urls,
)
from crackwatch.daemon.notifications.outbox import OUTBOX_FILE, DeliveryError, Notifier
from crackwatch.drivers.errors import InputError

SECRET = "s3cret-path-token-1234"


class Receiver:
    """A webhook receiver on 127.0.0.1 that fails the first `fail` requests with 500."""

    def __init__(self, fail: int = 0) -> None:
        self.fail = fail
        self.bodies: list[dict[str, object]] = []
        self.paths: list[str] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                outer.paths.append(self.path)
                if outer.fail > 0:
                    outer.fail -= 1
                    self.send_response(500)
                else:
                    outer.bodies.append(body)
                    self.send_response(200)
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_address[1]
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"json://127.0.0.1:{self.port}/{SECRET}"


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail=1)
    r.thread.start()
    yield r
    r.server.shutdown()
    r.server.server_close()


def test_apprise_delivers_to_a_webhook_after_a_failed_try(
    tmp_path: Path, receiver: Receiver, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("apprise", reason="the notify extra is not installed")
    caplog.set_level(logging.DEBUG)
    notifier = Notifier(tmp_path, [receiver.url], retry_s=0.05)
    assert notifier.post("alert:1", "crackwatch alert: wall B1 change", "B1 widened 0.8 mm")
    assert notifier.flush() is not None, "the first try failed: a retry is waiting"
    assert notifier.pending() == 1 and receiver.bodies == []
    time.sleep(0.06)
    assert notifier.flush() is None and notifier.pending() == 0
    (body,) = receiver.bodies
    assert body["title"] == "crackwatch alert: wall B1 change" and body["message"] == (
        "B1 widened 0.8 mm"
    )
    assert receiver.paths == [f"/{SECRET}", f"/{SECRET}"], "the retry went to the same channel"
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "failed (attempt 1)" in text and "delivered at attempt 2" in text
    assert "#1 json://…" in text
    assert SECRET not in text and str(receiver.port) not in text, "no secret in a log line"
    assert SECRET not in (tmp_path / OUTBOX_FILE).read_text()


def test_once_per_key_even_after_a_restart(tmp_path: Path) -> None:
    sent: list[tuple[str, str]] = []

    def send(url: str, title: str, body: str) -> None:
        sent.append((url, title))

    first = Notifier(tmp_path, ["json://a/x", "json://b/y"], sender=send)
    assert first.post("alert:7", "t", "b") and not first.post("alert:7", "t", "b")
    first.flush()
    again = Notifier(tmp_path, ["json://a/x", "json://b/y"], sender=send)
    assert not again.post("alert:7", "t", "b")
    assert sorted(sent) == [("json://a/x", "t"), ("json://b/y", "t")]


def test_a_failed_delivery_survives_a_restart_and_is_never_dropped(tmp_path: Path) -> None:
    now = [1000.0]

    def down(url: str, title: str, body: str) -> None:
        raise DeliveryError("the service refused the message or could not be reached")

    notifier = Notifier(tmp_path, ["ntfy://topic"], retry_s=10, sender=down, clock=lambda: now[0])
    notifier.post("alert:1", "t", "b")
    delays = []
    for _ in range(12):
        wait = notifier.flush()
        assert wait is not None
        delays.append(wait)
        now[0] += wait
    assert delays[:3] == [10, 20, 40] and max(delays) == 3600, "backoff doubles up to an hour"
    got: list[str] = []
    restarted = Notifier(
        tmp_path, ["ntfy://topic"], sender=lambda u, t, b: got.append(t), clock=lambda: now[0]
    )
    assert restarted.pending() == 1
    restarted.flush()
    assert got == ["t"] and restarted.pending() == 0


def test_urls_come_from_a_file_or_the_environment(tmp_path: Path, monkeypatch) -> None:
    urls = tmp_path / "urls"
    urls.write_text(f"# channels\njson://127.0.0.1/{SECRET}\n\nmailto://u:{SECRET}@host\n")
    monkeypatch.setenv("MY_URLS", f"ntfy://{SECRET} tgram://{SECRET}/1")
    config = parse_notify({"urls_file": str(urls), "urls_env": "MY_URLS"}, "c.toml")
    assert len(read_urls(config)) == 4
    assert mask(read_urls(config)[1], 2) == "#2 mailto://…"
    urls.write_text("not a url\n")
    with pytest.raises(InputError, match=r"urls:1: not a notification URL") as err:
        read_urls(config)
    assert SECRET not in str(err.value)
    with pytest.raises(InputError, match="URLs are secrets"):
        parse_notify({"urls": ["json://x"]}, "c.toml")
    with pytest.raises(InputError, match=r"notify.retry_s: must be within"):
        parse_notify({"retry_s": 0}, "c.toml")
    with pytest.raises(InputError, match="cannot read the notification URLs"):
        read_urls(NotifyConfig(urls_file=tmp_path / "missing"))


@pytest.mark.slow
def test_the_daemon_sends_alerts_and_health_events(
    tmp_path: Path, store, receiver: Receiver
) -> None:
    pytest.importorskip("apprise", reason="the notify extra is not installed")
    import dataclasses
    import datetime as dt

    from crackwatch.daemon.config import Config, TargetConfig
    from crackwatch.daemon.scheduler import Daemon
    from crackwatch.daemon.store import AlertThresholds
    from crackwatch.daemon.store.health import HealthSettings
    from crackwatch.drivers.errors import ScannerError
    from crackwatch.sim.backend import SimScanner
    from crackwatch.sim.scene import default_scene

    urls = tmp_path / "urls"
    urls.write_text(receiver.url + "\n")
    notify = NotifyConfig(urls_file=urls, retry_s=0.05, unreachable_cycles=2)
    start = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)
    scene = default_scene()
    grooves = list(scene.grooves)
    grooves[0] = dataclasses.replace(grooves[0], width_rate_m_per_s=1e-3 / 86400, epoch=start)
    scene = dataclasses.replace(scene, grooves=tuple(grooves), epoch=start)
    days = iter(start + dt.timedelta(days=i) for i in range(100))
    broken = {"panel": False}

    def factory(target: TargetConfig) -> SimScanner:
        if broken["panel"]:
            raise ScannerError("no answer from the scanner")
        return SimScanner(scene=scene, step_mrad=7.0, clock=lambda: next(days))

    config = Config(
        targets=(TargetConfig("panel", "sim", interval_s=0.2),),
        alerts=AlertThresholds(change_mm=0.5),
        notify=notify,
        health=HealthSettings(unreachable_cycles=2),
    )
    state = tmp_path / "state"
    Daemon(config, state, store, scanner_factory=factory, max_cycles=6).run()
    broken["panel"] = True
    Daemon(config, state, store, scanner_factory=factory, max_cycles=2).run()
    broken["panel"] = False
    Daemon(config, state, store, scanner_factory=factory, max_cycles=1).run()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and len(receiver.bodies) < 3:
        time.sleep(0.1)
    titles = [b["title"] for b in receiver.bodies]
    assert "crackwatch cleared: panel unreachable" in titles, titles
    assert "crackwatch alarm: panel B1 change" in titles, titles
    assert "crackwatch alarm: panel unreachable" in titles, titles
    assert titles.count("crackwatch alarm: panel B1 change") == 1, "once per alert"


def test_notify_configuration_errors_name_the_file_and_key(tmp_path: Path, monkeypatch) -> None:
    from crackwatch.daemon.config import load_config

    monkeypatch.delenv("CRACKWATCH_NOTIFY_URLS", raising=False)
    target = '[[target]]\nname = "a"\nbackend = "sim"\ninterval_s = 60\n'
    path = tmp_path / "c.toml"
    cases = {
        '[notify]\nurls = ["json://x/y"]\n': "notify.urls: unknown key",
        f'[notify]\nurls_file = "{tmp_path / "none"}"\n': "cannot read the notification URLs",
        "[notify]\n": "no URL in urls_file or $CRACKWATCH_NOTIFY_URLS",
        "[notify]\nunreachable_cycles = 1.5\n": "must be a whole number",
    }
    for text, problem in cases.items():
        path.write_text(target + text)
        with pytest.raises(InputError, match=re.escape(problem)) as err:
            load_config(path)
        assert len(str(err.value).splitlines()) == 1
    monkeypatch.setenv("CRACKWATCH_NOTIFY_URLS", f"json://127.0.0.1/{SECRET}")
    path.write_text(target + "[notify]\nretry_s = 5\n")
    config = load_config(path)
    assert config.notify is not None and config.notify.retry_s == 5
    assert SECRET not in repr(config)
