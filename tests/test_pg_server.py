"""The tests' throw-away PostgreSQL server stops when the run that started it is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pg_server import PgServer, ServerUnavailable

STARTER = """
import sys, time
sys.path.insert(0, {tests!r})
from pg_server import PgServer
server = PgServer.start()
print(server.root, flush=True)
time.sleep(600)
"""


def _postmaster_alive(root: Path) -> bool:
    pid_file = root / "data" / "postmaster.pid"
    if not pid_file.exists():
        return False
    pid = int(pid_file.read_text().split()[0])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_killed_run_leaves_no_server(sig: signal.Signals) -> None:
    try:
        PgServer.start().stop()
    except ServerUnavailable as exc:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI needs the PostgreSQL tests: {exc}")
        pytest.skip(f"no PostgreSQL server: {exc}")
    code = STARTER.format(tests=str(Path(__file__).parent))
    starter = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert starter.stdout is not None
    root = Path(starter.stdout.readline().strip())
    assert _postmaster_alive(root)
    starter.send_signal(sig)
    starter.wait(timeout=30)
    deadline = time.monotonic() + 30
    while (root.exists() or _postmaster_alive(root)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not root.exists()
    assert not _postmaster_alive(root)
