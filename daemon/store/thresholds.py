"""Alert thresholds in two tiers, warning and alarm, per target: the `[alerts]` configuration.

    [alerts]                    # every target's, unless its own [target.alerts] says otherwise
    k_sigma = 2.0               # how far beyond its uncertainty a figure must be
    command = ["/usr/local/bin/page-someone"]
    [alerts.warning]            # the lower tier: someone should look
    change_mm = 0.5
    rate_mm_per_day = 0.02
    [alerts.alarm]              # the upper tier: act now
    change_mm = 1.0
    width_mm = 10.0

    [[target]]
    name = "panel-a"
    ...
    [target.alerts.alarm]       # this target's own, key by key over the [alerts] ones
    change_mm = 0.8

A threshold key (`width_mm`, `rate_mm_per_day`, `change_mm`) written straight in
`[alerts]` (or `[target.alerts]`) is the alarm tier, as before tiers existed; the
same key in both places is refused. Where both tiers give a figure, the warning's
must be below the alarm's. Errors name the file, the key and the value.

This module parses and holds thresholds; alerts.py checks them.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from crackwatch.drivers.errors import InputError

DEFAULT_K_SIGMA = 2.0
DEFAULT_COMMAND_TIMEOUT_S = 30.0
LEVELS = ("warning", "alarm")
LIMIT_KEYS = ("width_mm", "rate_mm_per_day", "change_mm")
_OTHER_KEYS = ("k_sigma", "rate_window_days", "command", "command_timeout_s")
_KEYS = (*LIMIT_KEYS, *_OTHER_KEYS, *LEVELS)
# A width of zero would fire on every break; a rate or change of zero is "any growth".
_POSITIVE = {"width_mm": True, "rate_mm_per_day": False, "change_mm": False}


def level_rank(level: str) -> int:
    """0 for warning, 1 for alarm: a higher rank is an escalation."""
    return LEVELS.index(level)


@dataclass(frozen=True)
class Limits:
    """One tier's thresholds (mm, mm/day); None is not checked."""

    width_mm: float | None = None
    rate_mm_per_day: float | None = None
    change_mm: float | None = None

    @property
    def any(self) -> bool:
        return any(v is not None for v in (self.width_mm, self.rate_mm_per_day, self.change_mm))


@dataclass(frozen=True)
class AlertThresholds:
    """The thresholds of a target: `width_mm`, `rate_mm_per_day`, `change_mm` are its alarm
    tier, `warning` its warning tier; a threshold left None is not checked."""

    width_mm: float | None = None
    rate_mm_per_day: float | None = None
    change_mm: float | None = None
    k_sigma: float = DEFAULT_K_SIGMA
    rate_window_days: float | None = None
    command: tuple[str, ...] = ()
    command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S
    warning: Limits = Limits()

    @property
    def alarm(self) -> Limits:
        return Limits(self.width_mm, self.rate_mm_per_day, self.change_mm)

    def tiers(self) -> tuple[tuple[str, Limits], ...]:
        """(level, limits), the highest first: a figure takes the first tier it crosses."""
        return (("alarm", self.alarm), ("warning", self.warning))

    @property
    def any(self) -> bool:
        return self.alarm.any or self.warning.any


def parse_alert_thresholds(
    raw: Mapping[str, Any],
    where: str,
    *,
    key: str = "alerts",
    base: AlertThresholds | None = None,
) -> AlertThresholds:
    """An `[alerts]` table (at `key`, e.g. "target[0].alerts"), its values over `base`'s.

    InputError "<where>: <key>.<name>: problem".
    """

    def fail(name: str, problem: str) -> InputError:
        return InputError(f"{where}: {key}.{name}: {problem}")

    if not isinstance(raw, Mapping):
        raise InputError(f"{where}: {key}: must be a table ([{key}])")
    unknown = sorted(set(raw) - set(_KEYS))
    if unknown:
        raise fail(unknown[0], f"unknown key (known: {', '.join(_KEYS)})")
    base = base or AlertThresholds()

    given: dict[str, Any] = {}
    for name in ("k_sigma", "rate_window_days", "command_timeout_s"):
        value = _number(raw, name, positive=name != "k_sigma", fail=fail)
        if value is not None:
            given[name] = value
    if "command" in raw:
        given["command"] = _command(raw["command"], fail)

    tiers: dict[str, dict[str, float]] = {}
    for level in LEVELS:
        table = raw.get(level, {})
        if not isinstance(table, Mapping):
            raise fail(level, f"must be a table ([{key}.{level}])")
        extra = sorted(set(table) - set(LIMIT_KEYS))
        if extra:
            raise fail(f"{level}.{extra[0]}", f"unknown key (known: {', '.join(LIMIT_KEYS)})")
        tiers[level] = {}
        for name in LIMIT_KEYS:
            value = _number(table, name, positive=_POSITIVE[name], fail=fail, prefix=f"{level}.")
            if value is not None:
                tiers[level][name] = value
    for name in LIMIT_KEYS:
        value = _number(raw, name, positive=_POSITIVE[name], fail=fail)
        if value is None:
            continue
        if name in tiers["alarm"]:
            raise fail(name, f"given twice: here and as alarm.{name} (they are the same)")
        tiers["alarm"][name] = value

    parsed = dataclasses.replace(
        base,
        **given,
        **tiers["alarm"],
        warning=dataclasses.replace(base.warning, **tiers["warning"]),
    )
    for name in LIMIT_KEYS:
        low, high = getattr(parsed.warning, name), getattr(parsed.alarm, name)
        if low is not None and high is not None and low >= high:
            raise fail(
                f"warning.{name}",
                f"must be below the alarm's {high:g}, got {low:g} (a warning comes first)",
            )
    return parsed


def _number(
    table: Mapping[str, Any], name: str, *, positive: bool, fail: Any, prefix: str = ""
) -> float | None:
    value = table.get(name)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise fail(prefix + name, f"must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise fail(
            prefix + name, f"must be {'positive' if positive else 'zero or more'}, got {value}"
        )
    return float(value)


def _command(command: Any, fail: Any) -> tuple[str, ...]:
    if isinstance(command, str):
        try:
            command = shlex.split(command)
        except ValueError as exc:
            raise fail("command", f"cannot be split into arguments ({exc})") from None
    if not isinstance(command, list | tuple) or not all(isinstance(c, str) for c in command):
        raise fail("command", "must be a string or an array of strings")
    if not command:
        raise fail("command", "must not be empty")
    return tuple(command)
