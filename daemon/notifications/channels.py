"""Notification channels: apprise URLs read from a file or the environment, and masked.

A URL names a service and holds its credentials (`mailto://user:pass@host`,
`slack://TokenA/TokenB/TokenC`, `ntfy://topic`, `json://host/path`), so the whole
of it is a secret: the configuration only says where the URLs are (`urls_file`,
one per line, `#` comments; or the environment variable `urls_env`, default
CRACKWATCH_NOTIFY_URLS, whitespace-separated), and every log line, error and page
names a channel as `#N scheme://…` (`mask`). apprise's and urllib3's loggers are
silenced, since they print URLs.

The `[notify]` table:

    [notify]
    urls_file = "/etc/crackwatch/notify-urls"   # or urls_env = "MY_VAR"
    retry_s = 60            # first retry after a failed delivery; doubles, up to an hour

(`unreachable_cycles` and `min_points_share` are accepted here too, as before the
`[health]` table held them; `[health]`'s own win.)

This module reads and checks; it sends nothing (outbox.py).
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from crackwatch.drivers.errors import InputError

DEFAULT_ENV = "CRACKWATCH_NOTIFY_URLS"
_KEYS = ("urls_file", "urls_env", "retry_s", "unreachable_cycles", "min_points_share")
_SCHEME = re.compile(r"^([a-zA-Z][a-zA-Z0-9+.-]*)://")


@dataclass(frozen=True)
class NotifyConfig:
    """Where the URLs are and how persistent delivery is; no URL is held here."""

    urls_file: Path | None = None
    urls_env: str = DEFAULT_ENV
    retry_s: float = 60.0
    unreachable_cycles: int = 3
    min_points_share: float = 0.5

    def __repr__(self) -> str:  # no URL is held, but say so rather than print a path's text
        return f"NotifyConfig(urls_file={self.urls_file}, urls_env={self.urls_env!r})"


def mask(url: str, index: int) -> str:
    """`#index scheme://…`: enough to tell channels apart, nothing of the secret."""
    found = _SCHEME.match(url)
    return f"#{index} {found.group(1) if found else '?'}://…"


def parse_notify(raw: Mapping[str, Any], where: str) -> NotifyConfig:
    """The `[notify]` table; InputError "<where>: notify.<key>: problem"."""

    def fail(key: str, problem: str) -> InputError:
        return InputError(f"{where}: notify.{key}: {problem}")

    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: notify: must be a table ([notify])")
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        extra = (
            " (URLs are secrets: put them in urls_file or urls_env)" if "urls" in unknown else ""
        )
        raise fail(unknown[0], f"unknown key (known: {', '.join(_KEYS)}){extra}")

    def number(key: str, default: float, *, lo: float, hi: float = math.inf) -> float:
        value = raw.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail(key, f"must be a number, got {type(value).__name__}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise fail(key, f"must be within [{lo:g}, {hi:g}], got {value}")
        return float(value)

    urls_file = raw.get("urls_file")
    if urls_file is not None and not isinstance(urls_file, str):
        raise fail("urls_file", "must be a path string")
    urls_env = raw.get("urls_env", DEFAULT_ENV)
    if not isinstance(urls_env, str) or not urls_env:
        raise fail("urls_env", "must be an environment variable's name")
    cycles = number("unreachable_cycles", 3, lo=1)
    if cycles != int(cycles):
        raise fail("unreachable_cycles", f"must be a whole number, got {cycles}")
    return NotifyConfig(
        urls_file=None if urls_file is None else Path(urls_file).expanduser(),
        urls_env=urls_env,
        retry_s=number("retry_s", 60.0, lo=0.01),
        unreachable_cycles=int(cycles),
        min_points_share=number("min_points_share", 0.5, lo=0.0, hi=1.0),
    )


def read_urls(config: NotifyConfig) -> list[str]:
    """The URLs of the file and of the environment variable, in that order."""
    urls: list[str] = []
    if config.urls_file is not None:
        try:
            text = config.urls_file.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(
                f"{config.urls_file}: cannot read the notification URLs ({exc.strerror})"
            ) from None
        for number, line in enumerate(text.splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            if not _SCHEME.match(line):
                raise InputError(
                    f"{config.urls_file}:{number}: not a notification URL (scheme://...)"
                )
            urls.append(line)
    for i, word in enumerate(os.environ.get(config.urls_env, "").split(), 1):
        if not _SCHEME.match(word):
            raise InputError(f"${config.urls_env}: word {i} is not a notification URL")
        urls.append(word)
    return urls


def quiet_apprise() -> None:
    """apprise and the HTTP library under it (urllib3) log URLs, secrets and all: their
    loggers stay silent whatever the log level, and outbox.py says what happened."""
    for name in ("apprise", "urllib3"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
