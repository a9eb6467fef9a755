"""The outbox: every notification kept until each channel has taken it, retried with backoff.

`Notifier.post(key, title, body)` queues a message for every channel once per key
(an alert's id, a health event's), so a message is sent once however often the
daemon sees its cause, and after a restart too. Delivery runs in a background
thread: a failed one is logged (channel masked) and retried after `retry_s`,
doubling up to an hour, for as long as it takes; it is never dropped. The queue
and the keys already posted live in `outbox.json` in the state directory,
rewritten atomically after each change, so a crash loses neither.

Channels are known by a digest of their URL, never the URL. The sender is
apprise unless a test gives another.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from crackwatch.daemon.notifications.channels import mask, quiet_apprise
from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import CrackwatchError, InputError

log = logging.getLogger(__name__)

OUTBOX_FILE = "outbox.json"
MAX_DELAY_S = 3600.0
KEPT_KEYS = 10000

Sender = Callable[[str, str, str], None]


class DeliveryError(CrackwatchError):
    """A channel did not take a message (refused, unreachable, not a URL it knows)."""


def apprise_send(url: str, title: str, body: str) -> None:
    """Deliver through apprise; DeliveryError (with no URL in it) when it does not go."""
    import apprise

    quiet_apprise()
    sender = apprise.Apprise()
    if not sender.add(url):
        raise DeliveryError("apprise does not know this kind of URL")
    if not sender.notify(title=title, body=body):
        raise DeliveryError("the service refused the message or could not be reached")


def channel_id(url: str) -> str:
    return hashlib.sha256(url.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Pending:
    """One message waiting for one channel."""

    key: str
    channel: str
    title: str
    body: str
    attempts: int = 0
    next_try: float = 0.0
    last_error: str = ""


class Notifier:
    """Queues messages for every channel and delivers them in a background thread."""

    def __init__(
        self,
        state_dir: Path,
        urls: Sequence[str],
        *,
        retry_s: float = 60.0,
        sender: Sender = apprise_send,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not urls:
            raise InputError("notify: no notification URL given (urls_file or urls_env)")
        self._urls = {channel_id(u): (i, u) for i, u in enumerate(urls, 1)}
        self._path = state_dir / OUTBOX_FILE
        self._retry_s = retry_s
        self._send = sender
        self._clock = clock
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._posted: list[str] = []
        self._pending: list[Pending] = []
        self._load()

    def _name(self, channel: str) -> str:
        index, url = self._urls[channel]
        return mask(url, index)

    def _load(self) -> None:
        try:
            raw = json.loads(self._path.read_text(encoding="utf-8"))
            self._posted = [str(k) for k in raw.get("posted", [])]
            pending = [Pending(**p) for p in raw.get("pending", [])]
        except FileNotFoundError:
            return
        except (OSError, ValueError, TypeError) as exc:
            raise InputError(f"{self._path}: the outbox cannot be read ({exc})") from None
        # A channel removed from the configuration takes nothing more; say so.
        kept = [p for p in pending if p.channel in self._urls]
        if len(kept) < len(pending):
            log.error(
                "outbox: %d message(s) were waiting for channels no longer configured",
                len(pending) - len(kept),
            )
        self._pending = kept

    def _save(self) -> None:
        doc = {"posted": self._posted[-KEPT_KEYS:], "pending": [asdict(p) for p in self._pending]}
        self._path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self._path, json.dumps(doc, indent=1) + "\n")

    def post(self, key: str, title: str, body: str, *, covers: Sequence[str] = ()) -> bool:
        """Queue a message for every channel, once per key; False when the key was posted.

        `covers` are keys this message stands for too (an alert's first message that
        already tells its escalation): they are not posted again later.
        """
        with self._lock:
            if key in self._posted:
                return False
            self._posted += [key, *(c for c in covers if c not in self._posted)]
            now = self._clock()
            self._pending += [Pending(key, c, title, body, next_try=now) for c in self._urls]
            self._save()
        self._wake.set()
        return True

    def was_posted(self, key: str) -> bool:
        with self._lock:
            return key in self._posted

    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    def flush(self) -> float | None:
        """Try every message that is due; the seconds until the next one is, or None."""
        with self._lock:
            now = self._clock()
            due = [p for p in self._pending if p.next_try <= now]
        for item in due:
            self._deliver(item)
        with self._lock:
            if not self._pending:
                return None
            return max(0.0, min(p.next_try for p in self._pending) - self._clock())

    def _deliver(self, item: Pending) -> None:
        _, url = self._urls[item.channel]
        attempt = item.attempts + 1
        try:
            self._send(url, item.title, item.body)
        except Exception as exc:  # any failure of a channel is a delivery to retry
            delay = min(self._retry_s * 2 ** (attempt - 1), MAX_DELAY_S)
            reason = str(exc) if isinstance(exc, DeliveryError) else type(exc).__name__
            log.error(
                "notification %s to channel %s failed (attempt %d): %s; next try in %g s",
                item.key, self._name(item.channel), attempt, reason, delay,
            )  # fmt: skip
            updated = replace(
                item, attempts=attempt, next_try=self._clock() + delay, last_error=reason
            )
            with self._lock:
                self._pending = [updated if p == item else p for p in self._pending]
                self._save()
            return
        with self._lock:
            self._pending = [p for p in self._pending if p != item]
            self._save()
        if attempt > 1:
            log.warning(
                "notification %s to channel %s delivered at attempt %d",
                item.key, self._name(item.channel), attempt,
            )  # fmt: skip
        else:
            log.info("notification %s to channel %s delivered", item.key, self._name(item.channel))

    def start(self) -> None:
        """Deliver in a background thread until `stop()`."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="notify", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            wait = self.flush()
            self._wake.wait(1.0 if wait is None else min(wait, 1.0))
            self._wake.clear()

    def stop(self) -> None:
        """Stop the thread after one last try of what is due; the rest stays in the outbox."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None
        self.flush()
        left = self.pending()
        if left:
            log.error(
                "notify: %d delivery(ies) still pending in %s; retried on start", left, self._path
            )
