"""Where crackwatch keeps its state: `--state-dir`, `CRACKWATCH_STATE_DIR`, or the default.

The default is the user's data directory (`$XDG_DATA_HOME/crackwatch`, else
`~/.local/share/crackwatch`). The SQLite database and the raw scans live there.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_STATE_DIR = "CRACKWATCH_STATE_DIR"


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
