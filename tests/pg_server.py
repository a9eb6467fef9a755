"""A throw-away PostgreSQL server for the tests: initdb in a temporary directory, socket only.

`PgServer.start()` finds Debian's server binaries (/usr/lib/postgresql/N/bin,
or `pg_config --bindir`, or PATH), runs initdb and pg_ctl as an unprivileged
user (`postgres` or `nobody` through runuser when the tests run as root, as
in CI), listens on a socket in the temporary directory only, and `stop()`
shuts it down and removes everything. `new_database()` gives each test an
empty database of its own. A benchmark may keep a server's directory between
runs instead (`start(root=DIR)` makes it or starts it again, `stop(remove=False)`).
The server is throw-away, so it runs without fsync; its time zone is far
from UTC, so a time read in the session's zone shows. A temporary server has a
watchdog (this file run as a program, in a session of its own) that stops it and
removes its directory when the process that started it is gone without stopping
it: a pytest run killed by SIGTERM or SIGKILL runs no fixture teardown.

This module knows nothing of crackwatch's schema.
"""

from __future__ import annotations

import contextlib
import glob
import itertools
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

SUPERUSER = "crackwatch"


class ServerUnavailable(Exception):
    """No PostgreSQL server can be started here; the message says why."""


def _bindir() -> Path:
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"),
        key=lambda p: int(Path(p).parts[-3]) if Path(p).parts[-3].isdigit() else 0,
    )
    if found:
        return Path(found[-1]).parent
    pg_config = shutil.which("pg_config")
    if pg_config:
        out = subprocess.run([pg_config, "--bindir"], capture_output=True, text=True)
        candidate = Path(out.stdout.strip())
        if (candidate / "initdb").exists():
            return candidate
    initdb = shutil.which("initdb")
    if initdb:
        return Path(initdb).parent
    raise ServerUnavailable("no initdb found (install the server: apt-get install -y postgresql)")


def _unprivileged_user() -> str | None:
    """The user to run the server as: None for the current one, unless that is root."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        with contextlib.suppress(KeyError):
            pwd.getpwnam(name)
            return name
    raise ServerUnavailable("running as root and no unprivileged user (postgres, nobody)")


@dataclass
class PgServer:
    root: Path
    bindir: Path
    user: str | None
    _names: itertools.count[int] = field(default_factory=lambda: itertools.count(1))
    _watchdog: subprocess.Popen[bytes] | None = None

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def socket_dir(self) -> Path:
        return self.root

    @classmethod
    def start(cls, *, fsync: bool = False, root: Path | None = None) -> PgServer:
        """Start a server; `fsync` for one whose commits cost what a real one's do.

        `root`: the server's directory, kept by `stop(remove=False)`; a cluster
        already in it is started again as it was (its databases and all).
        """
        bindir = _bindir()
        user = _unprivileged_user()
        try:
            import psycopg  # noqa: F401
        except ImportError as exc:
            raise ServerUnavailable(f"psycopg is not installed ({exc})") from None
        made = root is None or not (root / "data" / "PG_VERSION").exists()
        temporary = root is None
        if root is None:
            root = Path(tempfile.mkdtemp(prefix="crackwatch-pg-"))
        root.mkdir(parents=True, exist_ok=True)
        server = cls(root, bindir, user)
        try:
            if user is not None:
                root.chmod(0o755)
                shutil.chown(root, user)
            if made:
                server._run(
                    "initdb", "-D", str(server.data), "-U", SUPERUSER, "--auth=trust",
                    "-E", "UTF8", "--no-sync", "--no-instructions",
                )  # fmt: skip
            durability = "" if fsync else "-c fsync=off -c full_page_writes=off "
            options = (
                f"-k {server.socket_dir} -c listen_addresses= {durability}"
                "-c max_connections=200 "
                # A zone far from UTC, odd minutes and all: times must come back UTC.
                "-c TimeZone=Pacific/Chatham"
            )
            server._run(
                "pg_ctl", "-D", str(server.data), "-o", options, "-w", "-t", "60",
                "-l", str(root / "server.log"), "start",
            )  # fmt: skip
        except ServerUnavailable:
            if temporary:
                shutil.rmtree(root, ignore_errors=True)
            raise
        if temporary:
            server._watchdog = subprocess.Popen(
                [sys.executable, __file__, "watch", str(os.getpid()), str(root), str(bindir),
                 user or ""],
                start_new_session=True,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )  # fmt: skip
        return server

    def _run(self, program: str, *args: str) -> None:
        command = [str(self.bindir / program), *args]
        if self.user is not None:
            command = ["runuser", "-u", self.user, "--", *command]
        done = subprocess.run(command, capture_output=True, text=True, cwd=self.root)
        if done.returncode != 0:
            log = self.root / "server.log"
            tail = log.read_text(errors="replace")[-2000:] if log.exists() else ""
            raise ServerUnavailable(
                f"{program} failed ({done.returncode}): {done.stderr.strip()[-2000:]} {tail}"
            )

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://{SUPERUSER}@/{database}?host={self.socket_dir}"

    def _admin(self):  # type: ignore[no-untyped-def]
        import psycopg

        return psycopg.connect(
            host=str(self.socket_dir), user=SUPERUSER, dbname="postgres", autocommit=True
        )

    def new_database(self) -> str:
        """An empty database of its own; its SQLAlchemy URL."""
        name = f"test_{os.getpid()}_{next(self._names)}"
        with self._admin() as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_database(self, url: str) -> None:
        name = url.split("/")[-1].split("?")[0]
        with self._admin() as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def stop(self, *, remove: bool = True) -> None:
        """Stop the server; remove its directory unless `remove` is False (kept for a
        later `start(root=...)`: then a clean shutdown, so nothing needs recovery)."""
        mode = "immediate" if remove else "fast"
        if self._watchdog is not None:
            self._watchdog.terminate()
            self._watchdog.wait()
            self._watchdog = None
        try:
            self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "stop")
        finally:
            if remove:
                shutil.rmtree(self.root, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def watch(parent: int, root: Path, bindir: Path, user: str | None, poll_s: float = 0.5) -> None:
    """Wait for `parent` to end, then stop the server in `root` and remove the directory
    (nothing to do when `stop` ended the server first: it ends this watch)."""
    while _alive(parent):
        time.sleep(poll_s)
    server = PgServer(root, bindir, user)
    with contextlib.suppress(ServerUnavailable):
        server._run("pg_ctl", "-D", str(server.data), "-m", "immediate", "-w", "stop")
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__" and len(sys.argv) == 6 and sys.argv[1] == "watch":
    watch(int(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]), sys.argv[5] or None)
