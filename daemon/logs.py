"""Structured log lines on stderr (logfmt), which journald and log shippers take as is.

ts=2026-12-12T10:00:00.123Z level=INFO logger=crackwatch.daemon.pipeline msg="..."
"""

from __future__ import annotations

import datetime as dt
import logging
import sys


class LogfmtFormatter(logging.Formatter):
    """One `key=value` line per record; the message quoted, exceptions folded in."""

    def format(self, record: logging.LogRecord) -> str:
        ts = dt.datetime.fromtimestamp(record.created, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")
        message = record.getMessage()
        if record.exc_info:
            message += " | " + self.formatException(record.exc_info).replace("\n", " | ")
        quoted = message.replace("\\", "\\\\").replace('"', '\\"')
        return f'ts={ts[:-3]}Z level={record.levelname} logger={record.name} msg="{quoted}"'


def configure(level: str | int) -> None:
    """Send every log record at `level` or above to stderr as logfmt."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(LogfmtFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    # APScheduler logs every job run at INFO; the daemon logs its own cycles.
    logging.getLogger("apscheduler").setLevel(max(logging.WARNING, root.level))
    logging.getLogger("alembic").setLevel(max(logging.WARNING, root.level))
