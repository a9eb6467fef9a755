"""Binding and running the dashboard: checks first, then uvicorn on a socket bound here.

The socket is bound before uvicorn starts so that a port in use or a host that
cannot be bound is one clear error, and so that `--port 0` can report the port
it got. The access log shows method, path and status only: no token is ever
in a URL (they travel in headers, cookies and form bodies), so none is logged.

This module starts a server; it defines no routes (app.py).
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from crackwatch.daemon.store import open_store
from crackwatch.daemon.store.db import DB_FILENAME
from crackwatch.daemon.store.migrate import require_current, upgrade
from crackwatch.daemon.web.security import check_bind, is_loopback
from crackwatch.drivers.errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServeOptions:
    """`crackwatch serve`'s options, checked by `serve`."""

    state_dir: Path
    host: str = "127.0.0.1"
    port: int = 8080
    token: str | None = None
    intervals_s: Mapping[str, float] = field(default_factory=dict)
    # A database URL, or None for the state directory's SQLite.
    database: str | Path | None = None


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on host:port; InputError naming them when it cannot be had."""
    if not 0 <= port <= 65535:
        raise InputError(f"serve: --port must be 0..65535, got {port}")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(
            host.strip("[]"), port, type=socket.SOCK_STREAM
        )[0]
    except socket.gaierror as exc:
        raise InputError(f"serve: cannot resolve --host {host!r} ({exc.strerror})") from None
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise InputError(f"serve: cannot listen on {host}:{port} ({exc.strerror})") from None
    return sock


def serve(options: ServeOptions) -> None:
    """Check the options, open the store, bind, and serve until interrupted."""
    check_bind(options.host, options.token)
    try:
        import uvicorn

        from crackwatch.daemon.web.app import LOOPBACK_HOSTS, AppSettings, create_app
    except ImportError as exc:
        raise InputError(
            f"serve needs the web extra ({exc.name} is missing): pip install 'crackwatch[web]'"
        ) from None
    database = options.state_dir if options.database is None else options.database
    if not isinstance(database, str) and not (Path(database) / DB_FILENAME).is_file():
        raise InputError(
            f"{database}: no crackwatch database here (run the daemon or "
            "`crackwatch demo` first, or give --state-dir)"
        )
    store = open_store(database)
    # A shared database is migrated by `db upgrade` only; a state directory's SQLite
    # is brought up to date as every command does.
    if store.shared:
        require_current(store)
    else:
        upgrade(store)
    sock = bind(options.host, options.port)
    host, port = sock.getsockname()[:2]
    app = create_app(
        AppSettings(
            store=store,
            state_dir=options.state_dir,
            token=options.token,
            intervals_s=options.intervals_s,
            allowed_hosts=LOOPBACK_HOSTS if is_loopback(options.host) else None,
        )
    )
    shown = f"[{host}]" if ":" in host else host
    print(
        f"crackwatch serve: http://{shown}:{port}/ over {options.state_dir}"
        f"{' (writes need the token)' if options.token else ''}; Ctrl-C stops",
        flush=True,
    )
    config = uvicorn.Config(
        app, log_level="info", access_log=True, server_header=False, log_config=None
    )
    try:
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        sock.close()
        store.close()
