"""The store: SQLAlchemy models, recording scans and measurements, reading history.

Public API re-exported here; see db.py (opening), record.py (writing) and
history.py (reading). Schema changes go through Alembic in a later issue.
"""

from __future__ import annotations

from crackwatch.daemon.store.db import DB_FILENAME, Store, open_store
from crackwatch.daemon.store.history import HistoryRow, Trend, growth_rates, history
from crackwatch.daemon.store.record import (
    mark_scan,
    record_measurements,
    record_scan,
    scans_to_process,
)

__all__ = [
    "DB_FILENAME",
    "HistoryRow",
    "Store",
    "Trend",
    "growth_rates",
    "history",
    "mark_scan",
    "open_store",
    "record_measurements",
    "record_scan",
    "scans_to_process",
]
