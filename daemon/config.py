"""The daemon's TOML configuration, validated on load.

Every error names the file, the key and the problem, so an operator can fix a
configuration from one line. The file looks like:

    state_dir = "/var/lib/crackwatch"       # optional; else --state-dir or the default
    database_url = "postgresql+psycopg://crackwatch@db.example/crackwatch"   # optional;
                                            # else the state directory's SQLite
    log_level = "INFO"                      # optional

    [[target]]
    name = "panel-a"                        # unique in the database; a fleet: "site/panel-a"
    backend = "sim"                         # a registered scanner backend
    interval_s = 3600                       # seconds between cycles
    max_cycle_s = 3600                      # optional; a cycle running longer is hung
    alpha = "auto"                          # or a radius in metres
    region = "-1,0.5,-1,1,1.5,1"            # optional: a box xmin,ymin,zmin,xmax,ymax,zmax,
                                            # or a polygon file (relative to this file)
    scanner_position = [0.0, 0.0, 0.0]      # optional: for clouds whose files store none
    [target.scanner]                        # options passed to the backend
    step_mrad = 7.0

    [[target]]
    name = "panel-b"                        # a second area of the same scans:
    scan_of = "panel-a"                     # measured on panel-a's scans (no backend,
    region = "1,0.5,-1,2,1.5,1"             # scanner or interval of its own), in its region

    [target.alerts.alarm]                   # optional: this target's own thresholds,
    change_mm = 0.8                         # key by key over those of [alerts]

    [alerts]                                # optional; see daemon/store/thresholds.py
    command = ["/usr/local/bin/page-someone"]   # gets the alert as JSON on stdin
    [alerts.warning]                        # fire when the figure beyond k sigma exceeds it
    change_mm = 0.5
    rate_mm_per_day = 0.02
    [alerts.alarm]                          # the upper tier (a warning escalates to it)
    change_mm = 1.0
    width_mm = 10.0

    [health]                                # optional; see daemon/store/health.py
    no_scan_intervals = 2                   # alert when no scan came for this many intervals
    unreachable_cycles = 3                  # ... when this many cycles in a row got no scan
    min_points_share = 0.5                  # ... when a scan has less than this share of
                                            # the usual point count
    move_tolerance_mm = 2.0                 # ... when the scanner moved more than this
    move_tolerance_mrad = 1.0               # (or turned more) since its reference scan

    [notify]                                # optional; see daemon/notifications/channels.py
    urls_file = "/etc/crackwatch/notify-urls"   # apprise URLs, one a line (secrets)

This module reads and checks only; it starts nothing.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from crackwatch.daemon.frame import ScanView
from crackwatch.daemon.notifications.channels import NotifyConfig, parse_notify
from crackwatch.daemon.region import Region, parse_region
from crackwatch.daemon.store.db import mask_password
from crackwatch.daemon.store.health import HealthSettings, parse_health
from crackwatch.daemon.store.thresholds import AlertThresholds, parse_alert_thresholds
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scanner import backend_options, make_scanner, required_backend_options

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
# A target name is also its scans' folder under the state directory: "/"-separated
# parts of letters, digits, ".", "_" and "-", none of them "." or "..".
_NAME_PART = re.compile(r"[A-Za-z0-9_.-]+")


class ConfigError(InputError):
    """A configuration that cannot be used; names the file and key."""

    def __init__(self, path: Path | str, key: str, problem: str) -> None:
        self.path, self.key, self.problem = Path(path), key, problem
        super().__init__(f"{path}: {key}: {problem}")


@dataclass(frozen=True)
class TargetConfig:
    name: str
    backend: str
    interval_s: float
    alpha: float | str = "auto"
    scanner: dict[str, Any] = field(default_factory=dict)
    # A cycle running longer than this is hung (a read that never returns): the
    # daemon stops feeding the systemd watchdog, so the service is restarted.
    max_cycle_s: float = 3600.0
    # The part of each scan that is this target's surface (None: the whole scan), and
    # where the scanner stands for clouds whose files store no position.
    region: Region | None = None
    scanner_position: tuple[float, float, float] | None = None
    # Its alert thresholds: [alerts] with its own [target.alerts] over them (None: none set).
    alerts: AlertThresholds | None = None
    # The target whose scans this one is measured on (one scanner, one scan a cycle; the
    # backend, scanner options, interval and scanner position are that target's).
    scan_of: str | None = None

    def view(self) -> ScanView:
        """How the pipeline looks at this target's scans."""
        position = None if self.scanner_position is None else np.array(self.scanner_position)
        return ScanView(scanner_position=position, source=f"target {self.name}", region=self.region)


@dataclass(frozen=True)
class Config:
    targets: tuple[TargetConfig, ...]
    state_dir: Path | None = None
    log_level: str = "INFO"
    alerts: AlertThresholds = field(default_factory=AlertThresholds)
    database_url: str | None = None
    notify: NotifyConfig | None = None
    health: HealthSettings = field(default_factory=HealthSettings)

    def alerts_of(self, target: TargetConfig) -> AlertThresholds:
        """The thresholds `target` is checked against."""
        return self.alerts if target.alerts is None else target.alerts

    def sharers_of(self, target: TargetConfig) -> tuple[TargetConfig, ...]:
        """The targets measured on `target`'s scans."""
        return tuple(t for t in self.targets if t.scan_of == target.name)


_TOP_KEYS = {"state_dir", "database_url", "log_level", "target", "alerts", "notify", "health"}
_TARGET_KEYS = {
    "name",
    "backend",
    "interval_s",
    "max_cycle_s",
    "alpha",
    "scanner",
    "region",
    "scanner_position",
    "alerts",
    "scan_of",
}
# What a target that takes another's scans has from it, never of its own.
_SCAN_KEYS = ("backend", "interval_s", "max_cycle_s", "scanner", "scanner_position")


def _check_type(path: Path, key: str, value: Any, types: tuple[type, ...], what: str) -> None:
    if not isinstance(value, types) or isinstance(value, bool):
        raise ConfigError(path, key, f"must be {what}, got {type(value).__name__} {value!r}")


def _check_backend(path: Path, where: str, backend: str, options: dict[str, Any]) -> None:
    """Build the backend (which checks its option values, touching no device) and check
    that a watch folder can be read; the daemon connects only when a cycle runs."""
    try:
        make_scanner(backend, **options).close()
    except (InputError, TypeError, ValueError) as exc:
        raise ConfigError(path, f"{where}.scanner", str(exc)) from None
    folder = options.get("folder")
    if folder is not None:
        folder_path = Path(str(folder)).expanduser()
        if not folder_path.is_dir() or not os.access(folder_path, os.R_OK | os.X_OK):
            raise ConfigError(
                path, f"{where}.scanner.folder", f"{folder_path} is not a readable folder"
            )


def _check_name(path: Path, key: str, name: str) -> None:
    parts = name.split("/")
    if not all(_NAME_PART.fullmatch(p) and p not in (".", "..") for p in parts):
        raise ConfigError(
            path,
            key,
            f"{name!r} is not a target name: '/'-separated parts (site/panel) of letters, "
            "digits, '.', '_' and '-', none empty, '.' or '..'",
        )


def _target(path: Path, i: int, raw: Any, alerts: AlertThresholds) -> TargetConfig:
    where = f"target[{i}]"
    if not isinstance(raw, dict):
        raise ConfigError(path, where, "must be a table ([[target]])")
    unknown = set(raw) - _TARGET_KEYS
    if unknown:
        raise ConfigError(path, f"{where}.{sorted(unknown)[0]}", "unknown key")
    for key in ("name", "backend", "interval_s"):
        if key not in raw:
            raise ConfigError(path, f"{where}.{key}", "missing")
    _check_type(path, f"{where}.name", raw["name"], (str,), "a string")
    _check_name(path, f"{where}.name", raw["name"])
    _check_type(path, f"{where}.backend", raw["backend"], (str,), "a string")
    _check_type(path, f"{where}.interval_s", raw["interval_s"], (int, float), "a number")
    if raw["interval_s"] <= 0:
        raise ConfigError(path, f"{where}.interval_s", "must be positive")
    max_cycle_s = raw.get("max_cycle_s", TargetConfig.max_cycle_s)
    _check_type(path, f"{where}.max_cycle_s", max_cycle_s, (int, float), "a number")
    if max_cycle_s <= 0:
        raise ConfigError(path, f"{where}.max_cycle_s", "must be positive")
    alpha = raw.get("alpha", "auto")
    if alpha != "auto":
        _check_type(path, f"{where}.alpha", alpha, (int, float), '"auto" or a radius in metres')
        if alpha <= 0:
            raise ConfigError(path, f"{where}.alpha", "must be positive")
    scanner = raw.get("scanner", {})
    if not isinstance(scanner, dict):
        raise ConfigError(path, f"{where}.scanner", "must be a table")
    try:
        accepted = backend_options(raw["backend"])
    except InputError as exc:
        raise ConfigError(path, f"{where}.backend", str(exc)) from None
    unknown_options = set(scanner) - accepted
    if unknown_options:
        raise ConfigError(
            path,
            f"{where}.scanner.{sorted(unknown_options)[0]}",
            f"not an option of backend {raw['backend']!r} (options: {', '.join(sorted(accepted))})",
        )
    missing_options = required_backend_options(raw["backend"]) - set(scanner)
    if missing_options:
        raise ConfigError(
            path,
            f"{where}.scanner.{sorted(missing_options)[0]}",
            f"missing: backend {raw['backend']!r} needs it",
        )
    _check_backend(path, where, raw["backend"], scanner)
    return TargetConfig(
        region=_region(path, where, raw.get("region")),
        scanner_position=_position(path, where, raw.get("scanner_position")),
        name=raw["name"],
        backend=raw["backend"],
        interval_s=float(raw["interval_s"]),
        alpha=alpha if alpha == "auto" else float(alpha),
        scanner=dict(scanner),
        max_cycle_s=float(max_cycle_s),
        alerts=None
        if "alerts" not in raw
        else parse_alert_thresholds(raw["alerts"], str(path), key=f"{where}.alerts", base=alerts),
        scan_of=raw.get("scan_of"),
    )


def _with_scans_of(path: Path, i: int, raw: Any, targets: list[Any]) -> Any:
    """A target that takes another's scans (`scan_of`), with that target's scanner keys."""
    if not isinstance(raw, dict) or "scan_of" not in raw:
        return raw
    where = f"target[{i}]"
    leader_name = raw["scan_of"]
    _check_type(path, f"{where}.scan_of", leader_name, (str,), "a target's name")
    given = [k for k in _SCAN_KEYS if k in raw]
    if given:
        raise ConfigError(
            path, f"{where}.{given[0]}", f"given by target {leader_name!r} (scan_of), not here"
        )
    leaders = [t for t in targets if isinstance(t, dict) and t.get("name") == leader_name]
    if not leaders or leaders[0] is raw:
        problem = "its own name" if leaders else "no target of that name"
        raise ConfigError(path, f"{where}.scan_of", f"{leader_name!r}: {problem}")
    if "scan_of" in leaders[0]:
        raise ConfigError(
            path,
            f"{where}.scan_of",
            f"{leader_name!r} takes its own scans from {leaders[0]['scan_of']!r}: name that one",
        )
    return {**{k: leaders[0][k] for k in _SCAN_KEYS if k in leaders[0]}, **raw}


def _region(path: Path, where: str, raw: Any) -> Region | None:
    if raw is None:
        return None
    if isinstance(raw, list) and len(raw) == 6:
        raw = ",".join(str(v) for v in raw)
    _check_type(path, f"{where}.region", raw, (str,), "a box (six numbers) or a polygon file")
    try:
        return parse_region(raw, base=path.parent)
    except InputError as exc:
        raise ConfigError(path, f"{where}.region", str(exc)) from None


def _position(path: Path, where: str, raw: Any) -> tuple[float, float, float] | None:
    if raw is None:
        return None
    ok = (
        isinstance(raw, list)
        and len(raw) == 3
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in raw)
        and all(math.isfinite(v) for v in raw)
    )
    if not ok:
        raise ConfigError(
            path, f"{where}.scanner_position", f"must be [x, y, z] metres, got {raw!r}"
        )
    return (float(raw[0]), float(raw[1]), float(raw[2]))


def load_config(path: str | Path) -> Config:
    """Read and validate the configuration at `path`."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(path, "file", exc.strerror or str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "syntax", str(exc)) from None
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ConfigError(path, sorted(unknown)[0], "unknown key")
    targets = raw.get("target")
    if not isinstance(targets, list) or not targets:
        raise ConfigError(path, "target", "at least one [[target]] table is needed")
    alerts = raw.get("alerts", {})
    if not isinstance(alerts, dict):
        raise ConfigError(path, "alerts", "must be a table ([alerts])")
    thresholds = parse_alert_thresholds(alerts, str(path))
    parsed = tuple(
        _target(path, i, _with_scans_of(path, i, t, targets), thresholds)
        for i, t in enumerate(targets)
    )
    names = [t.name for t in parsed]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate is not None:
        raise ConfigError(path, "target.name", f"{duplicate!r} is used twice")
    level = raw.get("log_level", "INFO")
    if level not in LOG_LEVELS:
        raise ConfigError(path, "log_level", f"must be one of {', '.join(LOG_LEVELS)}")
    state_dir = raw.get("state_dir")
    if state_dir is not None:
        _check_type(path, "state_dir", state_dir, (str,), "a path string")
    database_url = raw.get("database_url")
    if database_url is not None:
        _check_type(path, "database_url", database_url, (str,), "a URL string")
        if "://" not in database_url:
            raise ConfigError(
                path,
                "database_url",
                f"{mask_password(database_url)!r} is not a URL "
                "(e.g. postgresql+psycopg://user@host/crackwatch)",
            )
    notify = _notify(path, raw)
    # [notify] held the health settings before [health] did: its values still count.
    base = HealthSettings()
    if notify is not None:
        base = HealthSettings(
            unreachable_cycles=notify.unreachable_cycles,
            min_points_share=notify.min_points_share,
        )
    return Config(
        targets=parsed,
        state_dir=None if state_dir is None else Path(state_dir).expanduser(),
        log_level=level,
        alerts=thresholds,
        database_url=database_url,
        notify=notify,
        health=parse_health(raw.get("health", {}), str(path), base=base),
    )


def _notify(path: Path, raw: dict[str, Any]) -> NotifyConfig | None:
    """The `[notify]` table, its URLs checked readable (they are read again when used)."""
    if "notify" not in raw:
        return None
    notify = parse_notify(raw["notify"], str(path))
    from crackwatch.daemon.notifications.channels import read_urls

    if not read_urls(notify):
        raise ConfigError(
            path, "notify", f"no URL in urls_file or ${notify.urls_env}: nothing would be sent"
        )
    return notify
