"""The store's tables as SQLAlchemy 2.x typed declarative models.

Targets (monitored panels), the scanners that scan them, the scans kept for
them, their reconstructions and registrations (to the target's reference scans),
the breaks known on each target, one measurement per break per scan, the alerts
raised on breaks, and what a remote dashboard shows of each processed scan. Only portable
column types, so the same models run on SQLite and PostgreSQL; times are
timezone-aware UTC on the Python side whatever the database keeps.

This module defines the schema at the newest migration only: no engine, no
queries. Every change here needs a migration in migrations/versions/ (the
tests compare the two).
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
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.daemon.store.packing import PackedCentreline, PackedProfile, PackedSection
from crackwatch.daemon.store.scancounts import install as install_scan_counts
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import InputError

SCAN_STATUSES = ("kept", "processed", "failed")
BREAK_STATUSES = ("active", "merged")
# A break's kinds, then a target's or its scanner's (health: health.py).
BREAK_ALERT_KINDS = ("width", "rate", "change")
HEALTH_ALERT_KINDS = ("no_scan", "unreachable", "few_points", "fit_failed", "moved")
ALERT_KINDS = (*BREAK_ALERT_KINDS, *HEALTH_ALERT_KINDS)
ALERT_LEVELS = ("warning", "alarm")
# A monitoring cycle's states, in order; "failed" may follow any of them.
CYCLE_STATES = ("acquiring", "kept", "reconstructed", "measured", "recorded", "failed")


# The measurement columns a history reads besides its key (the history index holds them).
HISTORY_COLUMNS = (
    "scan_id",
    "width_median_m",
    "width_sigma_m",
    "length_m",
    "depth_m",
    "change_m",
    "change_sigma_m",
    "reference_id",
)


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


def _in(column: str, values: tuple[str, ...]) -> str:
    return "{} IN ({})".format(column, ", ".join(f"'{v}'" for v in values))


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


def utc_now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class Base(DeclarativeBase):
    pass


class Target(Base):
    """A monitored object (a panel, a wall) that scans are taken of."""

    __tablename__ = "targets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    # The scans any method measured (TargetMethod counts them per method).
    measured_scans: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    # The schedule the daemon runs it on (from its configuration, written when it
    # schedules the target), so that "no scan for N intervals" is read from the
    # store alone, the daemon running or not. NULL until a daemon has run it.
    interval_s: Mapped[float | None] = mapped_column(Float)
    no_scan_intervals: Mapped[float | None] = mapped_column(Float)
    # When a daemon first scheduled it: what "no scan for N intervals" counts from
    # until it delivers a scan.
    scheduled_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())


class TargetMethod(Base):
    """How far one measurement method reaches on a target: the scans it measured, and its
    first measurement (which of two methods came later). Kept by record_measurements in
    the transaction that writes the rows, so methods.py need not count them on each read.
    """

    __tablename__ = "target_methods"
    __table_args__ = (
        UniqueConstraint("target_id", "method", name="uq_target_methods_target_method"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    method: Mapped[str] = mapped_column(String(32))
    scans: Mapped[int] = mapped_column(Integer)
    first_measurement_id: Mapped[int] = mapped_column(Integer)


class Scanner(Base):
    """An instrument, by the line it identifies itself with (model and serial)."""

    __tablename__ = "scanners"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


class ScanRecord(Base):
    """One kept raw scan and how far its processing got.

    `path` is relative to the state directory, so a state directory can move.
    `settings` is the scan's ScanSettings.to_json(); scans recorded before
    revision 0002 have neither settings nor scanner.
    """

    __tablename__ = "scans"
    __table_args__ = (
        # Also the index for history's time filters: (target_id, time) leads.
        UniqueConstraint("target_id", "time", name="uq_scans_target_time"),
        CheckConstraint(_in("status", SCAN_STATUSES), name="ck_scans_status"),
        # Recovery on start asks for the kept scans, oldest first.
        Index("ix_scans_status_time", "status", "time"),
        # `status` counts each target's scans by state and finds the last from this index
        # alone: a target's rows are spread over the whole table, read row by row otherwise.
        Index("ix_scans_target_status_time", "target_id", "status", "time"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    scanner_id: Mapped[int | None] = mapped_column(
        ForeignKey("scanners.id", name="fk_scans_scanner_id")
    )
    time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    path: Mapped[str] = mapped_column(String(1024))
    sha256: Mapped[str] = mapped_column(String(64))
    n_points: Mapped[int] = mapped_column(Integer)
    step_rad: Mapped[float | None] = mapped_column(Float)
    settings: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="kept")
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


class Reconstruction(Base):
    """The alpha-shape reconstruction of a scan: the alpha used, sizes, timings, mesh file.

    Scans processed before revision 0002 have only `alpha` (moved from scans).
    """

    __tablename__ = "reconstructions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"), unique=True)
    alpha_m: Mapped[float] = mapped_column(Float)
    n_points: Mapped[int | None] = mapped_column(Integer)
    n_vertices: Mapped[int | None] = mapped_column(Integer)
    n_faces: Mapped[int | None] = mapped_column(Integer)
    # Stage name to seconds, e.g. {"detect": 0.1, "reconstruct": 2.3, "measure": 0.4}.
    seconds: Mapped[dict[str, float] | None] = mapped_column(JSON)
    mesh_path: Mapped[str | None] = mapped_column(String(1024))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


class Break(Base):
    """A break known on a target, followed from scan to scan under one label.

    `number` is kept next to `label` so the next label is a portable MAX()
    rather than string parsing in SQL. `centerline` and `width_m` are those of
    the break's latest measurement (by scan time): what the next scan is
    matched against, read without touching the measurements. A merged break
    stops at its last measurement and `merged_into_id` names the break that
    carries on; a break that split off another names it in `split_from_id`.
    """

    __tablename__ = "breaks"
    __table_args__ = (
        UniqueConstraint("target_id", "label", name="uq_breaks_target_label"),
        UniqueConstraint("target_id", "number", name="uq_breaks_target_number"),
        CheckConstraint(_in("status", BREAK_STATUSES), name="ck_breaks_status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    number: Mapped[int] = mapped_column(Integer)
    label: Mapped[str] = mapped_column(String(16))
    first_seen: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    last_seen: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    status: Mapped[str] = mapped_column(String(16), default="active", server_default="active")
    merged_into_id: Mapped[int | None] = mapped_column(
        ForeignKey("breaks.id", name="fk_breaks_merged_into_id")
    )
    split_from_id: Mapped[int | None] = mapped_column(
        ForeignKey("breaks.id", name="fk_breaks_split_from_id")
    )
    centerline: Mapped[FloatArray | None] = mapped_column(PackedCentreline())
    width_m: Mapped[float | None] = mapped_column(Float)


class Measurement(Base):
    """One break measured in one scan by one method version; metres.

    `scan_time` is the scan's time (ScanRecord.time, fixed once recorded), kept
    here so that one break's history under one method is one range of
    ix_measurements_history in time order (on PostgreSQL an index-only one: the
    index holds the columns history reads).
    `method` is the measure.METHOD_VERSION that made the row: reprocessing a
    scan with a newer method adds rows beside the old ones, never over them.
    `change_m` is the width change since the break's reference measurement
    (`reference_id`, its first under the same method), measured on the two
    cross-sections (measure/change.py), with its standard uncertainty; NULL
    where either section could not be compared.
    """

    __tablename__ = "measurements"
    __table_args__ = (
        # Also the index for "this break's measurements".
        UniqueConstraint("break_id", "scan_id", "method", name="uq_measurements_break_scan_method"),
        # History and matching join measurements to scans from the scan side.
        Index("ix_measurements_scan", "scan_id"),
        # One break's history under one method, oldest first.
        Index(
            "ix_measurements_history",
            "break_id",
            "method",
            "scan_time",
            postgresql_include=list(HISTORY_COLUMNS),
        ),
        # SQLite has no INCLUDE: the same columns in the key, so that a break's history
        # (and its summary's refresh) reads one range of the index, not a row per page.
        Index(
            "ix_measurements_history_covering",
            "break_id",
            "method",
            "scan_time",
            *HISTORY_COLUMNS,
            info={"dialect": "sqlite"},
        ).ddl_if(dialect="sqlite"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    break_id: Mapped[int] = mapped_column(ForeignKey("breaks.id"))
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"))
    scan_time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    width_median_m: Mapped[float] = mapped_column(Float)
    width_mean_m: Mapped[float] = mapped_column(Float)
    width_max_m: Mapped[float] = mapped_column(Float)
    width_sigma_m: Mapped[float] = mapped_column(Float)
    length_m: Mapped[float] = mapped_column(Float)
    depth_m: Mapped[float] = mapped_column(Float)
    n_points: Mapped[int] = mapped_column(Integer)
    # (k, 3) metres, and the (k,) width at each of those points, packed (packing.py).
    centerline: Mapped[FloatArray] = mapped_column(PackedCentreline())
    width_profile_m: Mapped[FloatArray] = mapped_column(PackedProfile())
    method: Mapped[str] = mapped_column(String(32))
    cross_section: Mapped[CrossSection | None] = mapped_column(PackedSection())
    change_m: Mapped[float | None] = mapped_column(Float)
    change_sigma_m: Mapped[float | None] = mapped_column(Float)
    reference_id: Mapped[int | None] = mapped_column(
        ForeignKey("measurements.id", name="fk_measurements_reference_id")
    )


class BreakSummaryRow(Base):
    """A break's latest measurement (mm) and its growth rate (mm/day) over all its
    measurements under one method, as `history.break_history(...).trend()` gives them:
    what a page listing every break reads, a row a break (summaries.py keeps it).

    record_measurements deletes the rows of the breaks it measures under its method
    (never a stale row); whoever records refreshes them in the same transaction
    (summaries.py); a break with no row is computed from its history by the reader.
    """

    __tablename__ = "break_summaries"
    __table_args__ = (
        UniqueConstraint("break_id", "method", name="uq_break_summaries_break_method"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    break_id: Mapped[int] = mapped_column(ForeignKey("breaks.id"))
    method: Mapped[str] = mapped_column(String(32))
    measurements: Mapped[int] = mapped_column(Integer)
    last_scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"))
    last_time: Mapped[dt.datetime] = mapped_column(UTCDateTime())
    width_mm: Mapped[float] = mapped_column(Float)
    width_sigma_mm: Mapped[float] = mapped_column(Float)
    length_mm: Mapped[float] = mapped_column(Float)
    depth_mm: Mapped[float] = mapped_column(Float)
    rate_mm_per_day: Mapped[float | None] = mapped_column(Float)
    rate_se_mm_per_day: Mapped[float | None] = mapped_column(Float)
    rate_ci95_low_mm_per_day: Mapped[float | None] = mapped_column(Float)
    rate_ci95_high_mm_per_day: Mapped[float | None] = mapped_column(Float)
    rate_sigma_mm_per_day: Mapped[float | None] = mapped_column(Float)


class BreakLevel(Base):
    """A break's width level under one method: its reference-scan width pooled over all
    its scans with a measured change (levels.py), and the sums it is kept from; metres.

    record_measurements adds each scan to it in the scan's transaction; history reads
    a break's width at each scan as the level plus that scan's change.
    """

    __tablename__ = "break_levels"
    __table_args__ = (UniqueConstraint("break_id", "method", name="uq_break_levels_break_method"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    break_id: Mapped[int] = mapped_column(ForeignKey("breaks.id"))
    method: Mapped[str] = mapped_column(String(32))
    n: Mapped[int] = mapped_column(Integer)
    inverse_sum: Mapped[float] = mapped_column(Float)
    weighted_sum: Mapped[float] = mapped_column(Float)
    square_sum: Mapped[float] = mapped_column(Float)
    level_m: Mapped[float] = mapped_column(Float)
    level_sigma_m: Mapped[float] = mapped_column(Float)


class TargetScanCount(Base):
    """How many scans of a target have a status: kept by triggers on the scans table
    (scancounts.py), so that `status` reads a row a (target, status), not every scan."""

    __tablename__ = "target_scan_counts"
    __table_args__ = (
        UniqueConstraint("target_id", "status", name="uq_target_scan_counts_target_status"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    status: Mapped[str] = mapped_column(String(16))
    scans: Mapped[int] = mapped_column(Integer)


class Alert(Base):
    """A threshold a break crossed beyond its measurement uncertainty, or a target's or
    its scanner's health gone wrong.

    A break's alert (width, rate, change): one open alert per break and kind;
    while it is open (not acknowledged), later scans that still cross the
    threshold update `value`, `uncertainty` and `last_scan_id` instead of
    raising it again, and a warning whose figure passes the alarm's becomes an
    alarm (`escalated_at`). Values in mm (width, change) or mm/day (rate), like
    the thresholds in the configuration.

    A health alert (HEALTH_ALERT_KINDS) has no break (`break_id` NULL) and, for
    the scanner's kinds, the scanner last seen on the target; it is open while
    its condition lasts and `cleared_at` is set when it ends.
    """

    __tablename__ = "alerts"
    __table_args__ = (
        CheckConstraint(_in("kind", ALERT_KINDS), name="ck_alerts_kind"),
        CheckConstraint(_in("level", ALERT_LEVELS), name="ck_alerts_level"),
        # "Is there an open alert of this kind on this break" on every check.
        Index("ix_alerts_break_kind", "break_id", "kind"),
        # The same for a target's health kinds.
        Index("ix_alerts_target_kind", "target_id", "kind"),
        # `crackwatch status` lists open alerts, newest first.
        Index("ix_alerts_open", "acknowledged_at", "raised_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    break_id: Mapped[int | None] = mapped_column(ForeignKey("breaks.id"))
    scanner_id: Mapped[int | None] = mapped_column(
        ForeignKey("scanners.id", name="fk_alerts_scanner_id")
    )
    scan_id: Mapped[int | None] = mapped_column(ForeignKey("scans.id"))
    last_scan_id: Mapped[int | None] = mapped_column(ForeignKey("scans.id"))
    kind: Mapped[str] = mapped_column(String(16))
    level: Mapped[str] = mapped_column(String(16), default="alarm")
    value: Mapped[float] = mapped_column(Float)
    uncertainty: Mapped[float] = mapped_column(Float)
    threshold: Mapped[float] = mapped_column(Float)
    message: Mapped[str] = mapped_column(Text)
    raised_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)
    escalated_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    cleared_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())
    acknowledged_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime())


class Cycle(Base):
    """One scheduled monitoring cycle of a target, as a recorded state machine.

    acquiring -> kept (the raw scan written and recorded) -> reconstructed ->
    measured -> recorded, or failed with the reason; `attempts` counts the
    acquisitions tried. A cycle a crash left in "acquiring" is failed on the
    next start; one left after "kept" is finished with its scan.
    """

    __tablename__ = "cycles"
    __table_args__ = (
        CheckConstraint(_in("state", CYCLE_STATES), name="ck_cycles_state"),
        # status: each target's latest cycles; recovery: unfinished cycles.
        Index("ix_cycles_target_started", "target_id", "started_at"),
        Index("ix_cycles_state", "state"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"))
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)
    state: Mapped[str] = mapped_column(String(16), default="acquiring")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text)
    scan_id: Mapped[int | None] = mapped_column(ForeignKey("scans.id"))


class ScanResult(Base):
    """What a remote dashboard shows of a processed scan (results.py reads and writes it).

    `result` is the scan's result JSON, `labels` the store's label of each of its
    breaks in the result's order, `depth_map` the panel's depth on the analysed
    scan's (depth_rows, depth_columns) grid, packed by results.DepthMap.
    """

    __tablename__ = "scan_results"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"), unique=True)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    labels: Mapped[list[str]] = mapped_column(JSON)
    depth_rows: Mapped[int | None] = mapped_column(Integer)
    depth_columns: Mapped[int | None] = mapped_column(Integer)
    depth_map: Mapped[bytes | None] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


class TargetReference(Base):
    """A reference scan of a target: the scans after it are registered to it.

    A target's first registered scan is its first reference; `crackwatch target rebase`
    adds another (after a re-installation), whose `frame` maps its scanner frame onto
    the target's registered frame (the first reference's), so that identity and history
    stay in one frame. The newest row (by id) is the current reference. `frame` is a
    4 x 4 matrix as 16 numbers, row-major.
    """

    __tablename__ = "target_references"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    target_id: Mapped[int] = mapped_column(ForeignKey("targets.id"), index=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"))
    frame: Mapped[list[float]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


class ScanRegistration(Base):
    """A scan registered to its target's reference scan (daemon/registration.py).

    `transform` maps the scan's scanner frame onto the reference scan's (16 numbers,
    row-major), `translation_m` and `rotation_rad` are its size (the scanner's move since
    that reference); `residual_m`, `overlap` and `spread_m` the fit's figures. `problem`
    says why the scan did not register (NULL: it did); such a scan is kept, marked
    failed, and its breaks are not compared.
    """

    __tablename__ = "scan_registrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scan_id: Mapped[int] = mapped_column(ForeignKey("scans.id"), unique=True)
    reference_id: Mapped[int] = mapped_column(ForeignKey("target_references.id"))
    transform: Mapped[list[float] | None] = mapped_column(JSON)
    translation_m: Mapped[float | None] = mapped_column(Float)
    rotation_rad: Mapped[float | None] = mapped_column(Float)
    residual_m: Mapped[float | None] = mapped_column(Float)
    overlap: Mapped[float | None] = mapped_column(Float)
    spread_m: Mapped[float | None] = mapped_column(Float)
    problem: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), default=utc_now)


install_scan_counts(Base.metadata, TargetScanCount.__table__)
