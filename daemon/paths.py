"""Where crackwatch keeps its state: `--state-dir`, `CRACKWATCH_STATE_DIR`, or the default.

The default is the user's data directory (`$XDG_DATA_HOME/crackwatch`, else
`~/.local/share/crackwatch`). The raw scans live there, and the SQLite
database unless a database URL is given (`--database-url`,
`CRACKWATCH_DATABASE_URL` or the configuration's `database_url`, in that
order): then the database is that server's, and the raw scans stay here.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_STATE_DIR = "CRACKWATCH_STATE_DIR"
ENV_DATABASE_URL = "CRACKWATCH_DATABASE_URL"


def default_state_dir() -> Path:
    data_home = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data_home) / "crackwatch"


def resolve_state_dir(explicit: str | Path | None, configured: Path | None = None) -> Path:
    """The state directory: the explicit one, the environment's, the configured, the default."""
    if explicit:
        return Path(explicit).expanduser()
    if os.environ.get(ENV_STATE_DIR):
        return Path(os.environ[ENV_STATE_DIR]).expanduser()
    if configured is not None:
        return configured
    return default_state_dir()


def resolve_database(explicit: str | None, configured: str | None, state_dir: Path) -> str | Path:
    """The database: the explicit URL, the environment's, the configured, else the state dir's."""
    for url in (explicit, os.environ.get(ENV_DATABASE_URL), configured):
        if url:
            return url
    return state_dir
