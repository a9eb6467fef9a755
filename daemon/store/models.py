"""The store's tables as SQLAlchemy 2.x typed declarative models.

Targets (monitored panels), the scans kept for them, the breaks known on each
target and one measurement per break per scan. Only portable column types, so
the same models run on SQLite and PostgreSQL; times are timezone-aware UTC on
the Python side whatever the database keeps.

This module defines the schema only: no engine, no queries, no migrations.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    CheckConstraint,
    DateTime,
    Dialect,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from crackwatch.drivers.errors import InputError

SCAN_STATUSES = ("kept", "processed", "failed")


def as_utc(value: dt.datetime, what: str) -> dt.datetime:
    """`value` converted to UTC; a naive datetime is refused, since its zone is a guess."""
    if not isinstance(value, dt.datetime):
        raise InputError(f"{what} must be a datetime, got {type(value).__name__}")
    if value.tzinfo is None or value.utcoffset() is None:
        raise InputError(f"{what} must be timezone-aware (UTC), got naive {value.isoformat()}")
    return value.astimezone(dt.UTC)


def break_label(number: int) -> str:
    """The public name of a target's `number`-th break."""
    return f"B{number}"


class UTCDateTime(TypeDecorator[dt.datetime]):
    """Stores UTC, returns aware UTC.

    SQLite keeps no zone, so values are written as UTC and read back as UTC;
    PostgreSQL keeps them as timestamptz and may answer in the session's zone.
    Either way the same fixed-width UTC text on SQLite keeps ordering and
    comparisons in SQL correct.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        return as_utc(value, "stored time")

    def process_result_value(self, value: Any, dialect: Dialect) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


def _utc_now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    pass


class Target(Base):
    """A monitored object (a panel, a wall) that scans are taken of."""

    __tablename__ = "targets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)


class ScanRecord(Base):
    """One kept raw scan and how far its processing got.

    `path` is relative to the state directory, so a state directory can move.
    """

    __tablename__ = "scans"
    __table_args__ = (
        # Also the index for history's time filters: (target_id, time) leads.
        UniqueConstraint("target_id", "time", name="uq_scans_target_time"),
        CheckConstraint(
            "status IN ({})".format(", ".join(f"'{s}'" for s in SCAN_STATUSES)),
            name="ck_scans_status",
        ),
        # Recovery on start asks for the kept scans, oldest first.
        Index("ix_scans_status_time", "status", "time"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    path: Mapped[str] = mapped_column(String(1024))
    sha256: Mapped[str] = mapped_column(String(64))
    n_points: Mapped[int] = mapped_column(Integer)
    step_rad: Mapped[float | None] = mapped_column(Float)
    status: Mapped[str] = mapped_column(String(16), default="kept")
    error: Mapped[str | None] = mapped_column(Text)
    alpha: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=_utc_now)


class Break(Base):
    """A break known on a target, followed from scan to scan under one label.

    `number` is kept next to `label` so the next label is a portable MAX()
    rather than string parsing in SQL.
    """

    __tablename__ = "breaks"
    __table_args__ = (
        UniqueConstraint("target_id", "label", name="uq_breaks_target_label"),
        UniqueConstraint("target_id", "number", name="uq_breaks_target_number"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    number: Mapped[int] = mapped_column(Integer)
    label: Mapped[str] = mapped_column(String(16))
    first_seen: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    last_seen: Mapped[dt.datetime] = mapped_column(UTCDateTime())


class Measurement(Base):
    """One break measured in one scan; metres, like the geometry that produced it."""

    __tablename__ = "measurements"
    __table_args__ = (
        # Also the index for "this break's measurements".
        UniqueConstraint("break_id", "scan_id", name="uq_measurements_break_scan"),
        # History and matching join measurements to scans from the scan side.
        Index("ix_measurements_scan", "scan_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    break_id: Mapped[int] = mapped_column(ForeignKey("breaks.id"))
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"))
    width_median_m: Mapped[float] = mapped_column(Float)
    width_mean_m: Mapped[float] = mapped_column(Float)
    width_max_m: Mapped[float] = mapped_column(Float)
    width_sigma_m: Mapped[float] = mapped_column(Float)
    length_m: Mapped[float] = mapped_column(Float)
    depth_m: Mapped[float] = mapped_column(Float)
    n_points: Mapped[int] = mapped_column(Integer)
    # (k, 3) metres as nested lists, and the (k,) width at each of those points.
    centerline: Mapped[list[list[float]]] = mapped_column(JSON)
    width_profile_m: Mapped[list[float]] = mapped_column(JSON)
