"""The store: SQLAlchemy models and migrations, recording scans and measurements, history, alerts.

Public API re-exported here; see db.py (opening), migrate.py (schema
upgrades), record.py (writing), identity.py (break matching), history.py and
trends.py (reading), alerts.py (thresholds) and status.py.
"""

from __future__ import annotations

from crackwatch.daemon.store.alerts import (
    AlertRecord,
    AlertThresholds,
    acknowledge_alert,
    check_alerts,
    notify,
    open_alerts,
    parse_alert_thresholds,
)
from crackwatch.daemon.store.db import DB_FILENAME, Store, open_store
from crackwatch.daemon.store.history import (
    BreakSeries,
    HistoryRow,
    break_history,
    break_series,
    growth_rates,
    history,
)
from crackwatch.daemon.store.migrate import (
    current_revision,
    downgrade,
    head_revision,
    upgrade,
)
from crackwatch.daemon.store.record import (
    KeptScan,
    ScanReconstruction,
    mark_scan,
    record_measurements,
    record_reconstruction,
    record_scan,
    scans_to_process,
)
from crackwatch.daemon.store.trends import Trend, fit_trend

__all__ = [
    "DB_FILENAME",
    "AlertRecord",
    "AlertThresholds",
    "BreakSeries",
    "HistoryRow",
    "KeptScan",
    "ScanReconstruction",
    "Store",
    "Trend",
    "acknowledge_alert",
    "break_history",
    "break_series",
    "check_alerts",
    "current_revision",
    "downgrade",
    "fit_trend",
    "growth_rates",
    "head_revision",
    "history",
    "mark_scan",
    "notify",
    "open_alerts",
    "open_store",
    "parse_alert_thresholds",
    "record_measurements",
    "record_reconstruction",
    "record_scan",
    "scans_to_process",
    "upgrade",
]
