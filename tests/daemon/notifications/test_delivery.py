"""Delivery through apprise to real servers on loopback: an SMTP server (aiosmtpd, with a
login) receiving the mail of a `mailto://` URL, a webhook receiver for `json://`; and a
receiver that is down, then up: the message is kept, retried, logged, and delivered."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Iterator
from email import message_from_bytes
from email.message import Message
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from crackwatch.daemon.notifications.outbox import OUTBOX_FILE, Notifier

pytest.importorskip("apprise", reason="the notify extra is not installed")
pytest.importorskip("aiosmtpd", reason="the test extra is not installed")

PASSWORD = "pw-S3CRET-of-the-mailbox"
LOGIN = "crackwatch"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Mailbox:
    """aiosmtpd on 127.0.0.1:`port`, taking mail only after the right login."""

    def __init__(self, port: int) -> None:
        from aiosmtpd.controller import Controller
        from aiosmtpd.smtp import AuthResult, LoginPassword

        self.mails: list[tuple[str, list[str], Message]] = []
        self.logins: list[bool] = []
        outer = self

        class Handler:
            async def handle_DATA(self, server, session, envelope):
                message = message_from_bytes(envelope.original_content or envelope.content)
                outer.mails.append((envelope.mail_from, list(envelope.rcpt_tos), message))
                return "250 OK"

        def authenticate(server, session, envelope, mechanism, data):
            ok = (
                isinstance(data, LoginPassword)
                and data.login == LOGIN.encode()
                and data.password == PASSWORD.encode()
            )
            outer.logins.append(ok)
            return AuthResult(success=ok)

        self.controller = Controller(
            Handler(),
            hostname="127.0.0.1",
            port=port,
            authenticator=authenticate,
            auth_require_tls=False,
        )

    def __enter__(self) -> Mailbox:
        self.controller.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.controller.stop()


def mail_url(port: int) -> str:
    return (
        f"mailto://{LOGIN}:{PASSWORD}@127.0.0.1:{port}"
        "?from=crackwatch@example.com&to=ops@example.com&mode=insecure"
    )


def text_of(message: Message) -> str:
    parts = message.walk() if message.is_multipart() else [message]
    return "".join(
        str(p.get_payload(decode=True).decode())
        for p in parts
        if p.get_content_type() == "text/plain"
    )


def logged(caplog: pytest.LogCaptureFixture) -> str:
    return "\n".join(r.getMessage() for r in caplog.records)


def test_a_mail_reaches_an_smtp_server_on_loopback(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    port = free_port()
    with Mailbox(port) as box:
        notifier = Notifier(tmp_path, [mail_url(port)])
        notifier.post("alert:3", "crackwatch alarm: wall B1 change", "B1 widened 1.2 mm")
        assert notifier.flush() is None and notifier.pending() == 0
    (sender, to, message), *more = box.mails
    assert not more and box.logins == [True]
    assert (sender, to) == ("crackwatch@example.com", ["ops@example.com"])
    assert message["Subject"] == "crackwatch alarm: wall B1 change"
    assert "B1 widened 1.2 mm" in text_of(message)
    text = logged(caplog)
    assert "#1 mailto://…" in text and PASSWORD not in text
    assert PASSWORD not in (tmp_path / OUTBOX_FILE).read_text()


def test_a_mail_whose_server_is_down_is_kept_retried_and_delivered(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    port = free_port()
    notifier = Notifier(tmp_path, [mail_url(port)], retry_s=0.05)
    notifier.post("alert:4", "crackwatch warning: wall B2 rate", "B2 grows 0.03 mm/day")
    assert notifier.flush() is not None, "nothing listens: a retry waits"
    assert notifier.pending() == 1
    assert "failed (attempt 1)" in logged(caplog)
    # The daemon stops and starts again while the server is still down: kept on disk.
    notifier = Notifier(tmp_path, [mail_url(port)], retry_s=0.05)
    assert notifier.pending() == 1
    with Mailbox(port) as box:
        deadline = time.monotonic() + 10
        while notifier.pending() and time.monotonic() < deadline:
            time.sleep(0.06)
            notifier.flush()
    assert notifier.pending() == 0
    ((_, _, message),) = box.mails
    assert message["Subject"] == "crackwatch warning: wall B2 rate"
    text = logged(caplog)
    assert "delivered at attempt" in text and PASSWORD not in text


class Webhook:
    """A webhook receiver (plain HTTP) on 127.0.0.1:`port`."""

    def __init__(self, port: int) -> None:
        self.bodies: list[dict[str, object]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", 0))
                outer.bodies.append(json.loads(self.rfile.read(length) or b"{}"))
                self.send_response(200)
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> Webhook:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def port() -> Iterator[int]:
    yield free_port()


def test_a_webhook_that_is_down_then_up_gets_the_message_from_the_background_thread(
    tmp_path: Path, port: int, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    url = f"json://127.0.0.1:{port}/hook-S3CRET"
    notifier = Notifier(tmp_path, [url], retry_s=0.05)
    notifier.start()
    try:
        notifier.post("alert:9", "crackwatch alarm: wall scanner unreachable", "3 cycles failed")
        deadline = time.monotonic() + 10
        while "failed (attempt 1)" not in logged(caplog) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert notifier.pending() == 1
        with Webhook(port) as hook:
            while notifier.pending() and time.monotonic() < deadline + 10:
                time.sleep(0.05)
            assert notifier.pending() == 0
            assert [b["title"] for b in hook.bodies] == [
                "crackwatch alarm: wall scanner unreachable"
            ]
    finally:
        notifier.stop()
    text = logged(caplog)
    assert "delivered at attempt" in text and "hook-S3CRET" not in text
