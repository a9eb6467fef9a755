"""Who may write: the access token, the session cookie, CSRF tokens, the bind rule.

- Without a token (loopback only) anyone on the machine may acknowledge an
  alert, but a browser's request must prove it came from the dashboard's own
  page: a form carries a CSRF token tied to the session cookie, and an API
  call carries that token in `X-CSRF-Token` or any `X-Requested-With` header
  (which another site's page cannot send without a CORS preflight, which this
  server never grants).
- With a token (`--token-file`) every write needs it: `Authorization: Bearer
  TOKEN` or `X-Crackwatch-Token: TOKEN`, or the session cookie of a login
  with it (then also the CSRF token).
- Binding to anything but loopback without a token is refused.

The cookie is `nonce.authed.signature`, signed with a key drawn when the
server starts (a restart signs everyone out). Tokens are compared in constant
time and never written to a log, an error or a page.

This module has no routes; app.py calls it.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from crackwatch.drivers.errors import InputError

COOKIE = "crackwatch_session"
LOOPBACK_NAMES = ("localhost",)


@dataclass(frozen=True)
class Session:
    nonce: str
    authed: bool


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"; any other name counts as not loopback."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(host: str, token: str | None) -> None:
    """Refuse a bind beyond loopback without a token (InputError)."""
    if token is None and not is_loopback(host):
        raise InputError(
            f"serve: refusing to listen on {host} without --token-file: anyone who can reach "
            "it could acknowledge alerts (bind 127.0.0.1, or give a token file)"
        )


def read_token(path: str | Path) -> str:
    """The token in `path` (its first line, stripped); InputError naming the file, not its text."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        mode = path.stat().st_mode
    except OSError as exc:
        raise InputError(f"{path}: cannot read the token file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: the token file is not UTF-8 text") from None
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if len(lines) > 1:
        raise InputError(f"{path}: the token file must hold one line, it holds {len(lines)}")
    if len(token) < 16:
        raise InputError(f"{path}: the token must be at least 16 characters, it has {len(token)}")
    if os.name == "posix" and mode & (stat.S_IRGRP | stat.S_IROTH):
        raise InputError(f"{path}: the token file is readable by others (chmod 600 it)")
    return token


class Guard:
    """Signs session cookies and checks tokens; one per server process."""

    def __init__(self, token: str | None) -> None:
        self._token = token
        self._key = secrets.token_bytes(32)

    @property
    def needs_token(self) -> bool:
        return self._token is not None

    def _sign(self, text: str) -> str:
        return hmac.new(self._key, text.encode(), hashlib.sha256).hexdigest()

    def new_session(self, *, authed: bool = False) -> tuple[Session, str]:
        """A fresh session and its cookie value."""
        nonce = secrets.token_urlsafe(18)
        body = f"{nonce}.{int(authed)}"
        return Session(nonce, authed), f"{body}.{self._sign(body)}"

    def session(self, cookie: str | None) -> Session | None:
        """The session a cookie value carries, or None when it is missing or forged."""
        if not cookie or cookie.count(".") != 2:
            return None
        nonce, authed, signature = cookie.split(".")
        if not hmac.compare_digest(signature, self._sign(f"{nonce}.{authed}")):
            return None
        return Session(nonce, authed == "1")

    def csrf(self, session: Session) -> str:
        """The CSRF token of a session (what its forms carry)."""
        return self._sign(f"csrf:{session.nonce}")

    def csrf_ok(self, session: Session | None, csrf: str | None) -> bool:
        """Whether `csrf` is the CSRF token of `session`."""
        if session is None or not csrf:
            return False
        return hmac.compare_digest(csrf.encode(), self.csrf(session).encode())

    def token_matches(self, given: str | None) -> bool:
        if self._token is None or not given:
            return False
        return hmac.compare_digest(given.encode(), self._token.encode())

    def may_write(
        self,
        session: Session | None,
        csrf: str | None,
        *,
        bearer: str | None = None,
        requested_with: bool = False,
    ) -> bool:
        """Whether a write with these credentials is allowed (see the module's rules)."""
        if self.token_matches(bearer):
            return True
        csrf_ok = self.csrf_ok(session, csrf)
        if self.needs_token:
            return csrf_ok and session is not None and session.authed
        return csrf_ok or requested_with
