"""The compact binary form of centrelines, width profiles and cross-sections in the store.

A centreline (k, 3) metres is kept as k * 3 little-endian int32 whole
micrometres, row by row (12 bytes a point, against about 30 as JSON text); a
width profile (k,) metres as k little-endian int32 tenths of a micrometre.
Both resolutions are those the JSON form had (6 and 7 decimals of a metre),
far below what a scanner resolves, and int32 spans +-2 km of coordinates and
214 mm of width. Portable: a BLOB on SQLite, bytea on PostgreSQL.

A centreline of georeferenced coordinates (a site hundreds of km from its
datum) reaches beyond +-2 km: it is kept as the tag `ORIGIN_TAG`, its origin
(three little-endian float64 metres: its first point rounded to whole
kilometres) and then the int32 micrometres from that origin, so that it keeps
the micrometre and costs 28 bytes more. The tag makes such a blob 4 bytes past
a whole number of points, which no plain centreline is, so the two forms read
apart without a column to say which, and the plain form stays what every
existing store holds.

A cross-section (measure/crosssection.py) of n bins is kept as (n + 1) * 3
little-endian int32: first the footprint sigma it was binned by (tenths of a
micrometre) and two zeros, then per bin the offset and depth in tenths of a
micrometre and the beam count.

`pack_centrelines` / `pack_profiles` / `pack_sections` / `unpack_centrelines`
work on many at once (one numpy pass for a whole scan); `PackedCentreline` /
`PackedProfile` / `PackedSection` are the column types, so the ORM reads
float64 arrays (and sections) back. This module knows no tables.

A measured value beyond what the form holds (a centreline spanning more than
+-2 km from its origin, a width over 214 mm) is a GeometryError: the scan's
measurement is wrong or not a crack's, and its scan fails, where a StoreError
would say the store itself cannot be used and stop acquisition. A stored blob
that does not unpack is a StoreError: the database holds something broken.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Dialect, LargeBinary
from sqlalchemy.types import TypeDecorator

from crackwatch.daemon.measure.crosssection import CrossSection
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError, StoreError

CENTRELINE_UNIT_M = 1e-6
PROFILE_UNIT_M = 1e-7
ORIGIN_TAG = b"CWo1"
ORIGIN_ROUNDING_M = 1000.0
_INT32 = np.dtype("<i4")
_FLOAT64 = np.dtype("<f8")
_LIMIT = np.iinfo(np.int32).max
_POINT_BYTES = 3 * _INT32.itemsize
_HEADER_BYTES = len(ORIGIN_TAG) + 3 * _FLOAT64.itemsize


def _pack_many(arrays: Sequence[FloatArray], unit_m: float, what: str) -> list[bytes]:
    if not arrays:
        return []
    counts = np.fromiter((a.size for a in arrays), dtype=np.intp, count=len(arrays))
    scaled = np.rint(np.concatenate([a.reshape(-1) for a in arrays]) / unit_m)
    if scaled.size and np.abs(scaled).max() > _LIMIT:
        raise GeometryError(
            f"a measured {what} is beyond the stored range of +-{_LIMIT * unit_m:g} m"
        )
    packed = scaled.astype(_INT32).tobytes()
    ends = (np.cumsum(counts) * _INT32.itemsize).tolist()
    starts = [0, *ends[:-1]]
    return [packed[a:b] for a, b in zip(starts, ends, strict=True)]


def pack_centrelines(centrelines: Sequence[FloatArray]) -> list[bytes]:
    """Each (k, 3) metres centreline as its stored bytes (from an origin where it is far)."""
    limit_m = _LIMIT * CENTRELINE_UNIT_M
    far = [c.size > 0 and float(np.abs(c).max()) > limit_m for c in centrelines]
    if not any(far):
        return _pack_many(centrelines, CENTRELINE_UNIT_M, "centreline")
    return [
        _pack_from_origin(c) if f else _pack_many([c], CENTRELINE_UNIT_M, "centreline")[0]
        for c, f in zip(centrelines, far, strict=True)
    ]


def _pack_from_origin(centreline: FloatArray) -> bytes:
    points = centreline.reshape(-1, 3)
    origin = np.round(points[0] / ORIGIN_ROUNDING_M) * ORIGIN_ROUNDING_M
    body = _pack_many([points - origin], CENTRELINE_UNIT_M, "centreline (from its origin)")[0]
    return ORIGIN_TAG + origin.astype(_FLOAT64).tobytes() + body


def pack_profiles(profiles: Sequence[FloatArray]) -> list[bytes]:
    """Each (k,) metres width profile as its stored bytes."""
    return _pack_many(profiles, PROFILE_UNIT_M, "width profile")


def pack_sections(sections: Sequence[CrossSection | None]) -> list[bytes | None]:
    """Each cross-section as its stored bytes (None stays None)."""
    given = [s for s in sections if s is not None]
    for s in given:
        if np.any(s.count > _LIMIT) or np.any(s.count < 1):
            raise StoreError(f"a cross-section bin holds {int(s.count.max())} beams")
    columns = [
        np.vstack(
            [
                [s.sigma_m / PROFILE_UNIT_M, 0.0, 0.0],
                np.column_stack([s.offset_m / PROFILE_UNIT_M, s.depth_m / PROFILE_UNIT_M, s.count]),
            ]
        )
        for s in given
    ]
    packed = iter(_pack_many(columns, 1.0, "cross-section"))
    return [None if s is None else next(packed) for s in sections]


def unpack_section(blob: bytes) -> CrossSection:
    """The cross-section of stored bytes."""
    if len(blob) % _POINT_BYTES or not blob:
        raise StoreError(f"a stored cross-section of {len(blob)} bytes is not whole bins")
    values = np.frombuffer(blob, dtype=_INT32).reshape(-1, 3)
    bins = values[1:]
    return CrossSection(
        bins[:, 0] * PROFILE_UNIT_M,
        bins[:, 1] * PROFILE_UNIT_M,
        bins[:, 2].astype(np.intp),
        float(values[0, 0]) * PROFILE_UNIT_M,
    )


def _has_origin(blob: bytes) -> bool:
    return len(blob) % _POINT_BYTES == _HEADER_BYTES % _POINT_BYTES and blob.startswith(ORIGIN_TAG)


def unpack_centreline(blob: bytes) -> FloatArray:
    """The (k, 3) metres centreline of stored bytes."""
    origin = np.zeros(3)
    if _has_origin(blob):
        origin = np.frombuffer(blob, dtype=_FLOAT64, count=3, offset=len(ORIGIN_TAG))
        blob = blob[_HEADER_BYTES:]
    if len(blob) % _POINT_BYTES:
        raise StoreError(f"a stored centreline of {len(blob)} bytes is not whole points")
    return np.frombuffer(blob, dtype=_INT32).reshape(-1, 3) * CENTRELINE_UNIT_M + origin


def unpack_centrelines(blobs: Sequence[bytes]) -> list[FloatArray]:
    """The (k, 3) metres centrelines of many stored byte strings, in one numpy pass."""
    if not blobs:
        return []
    blobs = [bytes(b) for b in blobs]
    if any(_has_origin(b) for b in blobs):
        return [unpack_centreline(b) for b in blobs]
    points = unpack_centreline(b"".join(blobs))
    ends = np.cumsum([len(b) // _POINT_BYTES for b in blobs])
    return np.split(points, ends[:-1])


def unpack_profile(blob: bytes) -> FloatArray:
    """The (k,) metres width profile of stored bytes."""
    if len(blob) % _INT32.itemsize:
        raise StoreError(f"a stored width profile of {len(blob)} bytes is not whole widths")
    return np.frombuffer(blob, dtype=_INT32) * PROFILE_UNIT_M


class PackedCentreline(TypeDecorator[FloatArray]):
    """A (k, 3) metres array in, the same (to 1 um) out; stored packed."""

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        if value is None or isinstance(value, bytes):
            return value
        return pack_centrelines([np.asarray(value, dtype=np.float64).reshape(-1, 3)])[0]

    def process_result_value(self, value: Any, dialect: Dialect) -> FloatArray | None:
        return None if value is None else unpack_centreline(bytes(value))


class PackedProfile(TypeDecorator[FloatArray]):
    """A (k,) metres array in, the same (to 0.1 um) out; stored packed."""

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        if value is None or isinstance(value, bytes):
            return value
        return pack_profiles([np.asarray(value, dtype=np.float64).reshape(-1)])[0]

    def process_result_value(self, value: Any, dialect: Dialect) -> FloatArray | None:
        return None if value is None else unpack_profile(bytes(value))


class PackedSection(TypeDecorator[CrossSection]):
    """A CrossSection in, the same (offsets and depths to 0.1 um) out; stored packed."""

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        if value is None or isinstance(value, bytes):
            return value
        return pack_sections([value])[0]

    def process_result_value(self, value: Any, dialect: Dialect) -> CrossSection | None:
        return None if value is None else unpack_section(bytes(value))
