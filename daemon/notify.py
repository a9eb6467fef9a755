"""systemd's notify protocol: READY, STOPPING, STATUS and watchdog pings.

With `Type=notify` systemd passes a datagram socket in `$NOTIFY_SOCKET`; the
daemon says READY=1 once recovery is done and the jobs are scheduled, pings
WATCHDOG=1 while it is healthy (see `scheduler.Daemon.wait`), and STOPPING=1 on
its way out. Without the variable every call does nothing, so the same code
runs under systemd, in a terminal and in tests.
"""

from __future__ import annotations

import os
import socket


def notify(message: str) -> bool:
    """Send `message` (e.g. "READY=1") to systemd; False when not run by systemd."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]
    # Non-blocking: a notify socket whose queue is full (systemd busy, or a
    # reader that stopped reading) must cost a lost message, never a hung daemon.
    kind = socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
    with socket.socket(socket.AF_UNIX, kind) as sock:
        try:
            sock.connect(address)
            sock.send(message.encode())
        except OSError:
            return False
    return True


def watchdog_interval_s() -> float | None:
    """Half the watchdog timeout systemd asked for (`$WATCHDOG_USEC`), or None."""
    usec = os.environ.get("WATCHDOG_USEC")
    if not usec or not usec.isdigit():
        return None
    pid = os.environ.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    return int(usec) / 2e6
