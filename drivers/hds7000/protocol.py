"""The crackwatch HDS 7000 wire protocol: frames, checksums, replies, point blocks.

Pure encoding and decoding, no I/O: the same code is used by the driver and by the
simulator's virtual instrument, and docs/protocol.md is its specification. Every frame is

    magic "CW" | kind (1 byte) | seq (u16) | payload length (u32) | header CRC-32 (u32)
    | payload | payload CRC-32 (u32)

all big-endian. The header has its own checksum so a corrupted length is caught before
the decoder waits for a payload that will never come. Kinds: `C` command (ASCII text),
`R` reply (`OK body`, `BUSY body`, `ERR code message`), `B` a block of beams. Anything
that does not decode raises `ProtocolError`; the decoder then resynchronises on the
next magic, so one bad frame costs that frame only.

Not here: timeouts, retries, the command set's meaning (see instrument.py).
"""

from __future__ import annotations

import datetime as dt
import json
import math
import struct
import zlib
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import ProtocolError
from crackwatch.drivers.scan import FloatArray, Scan, ScanSettings

MAGIC = b"CW"
KIND_COMMAND = b"C"
KIND_REPLY = b"R"
KIND_BLOCK = b"B"
KINDS = frozenset({KIND_COMMAND, KIND_REPLY, KIND_BLOCK})
_HEAD = struct.Struct(">2scHI")
_CRC = struct.Struct(">I")
HEADER_BYTES = _HEAD.size + _CRC.size
TRAILER_BYTES = _CRC.size
# A block of 1024 beams is 33 kB; anything far larger is a corrupted length.
MAX_PAYLOAD = 1 << 20
SEQ_MODULO = 1 << 16

# One beam on the wire: exact float64 so the driver returns the instrument's numbers.
BEAM_DTYPE = np.dtype(
    [("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("intensity", ">f8"), ("valid", "u1")]
)
_BLOCK_HEAD = struct.Struct(">IIII")  # scan id, block index, first beam, beam count

ReplyStatus = Literal["OK", "BUSY", "ERR"]


@dataclass(frozen=True)
class Frame:
    """One decoded frame."""

    kind: bytes
    seq: int
    payload: bytes


def encode_frame(kind: bytes, seq: int, payload: bytes) -> bytes:
    """The bytes of one frame; `seq` is taken modulo 2**16."""
    if kind not in KINDS:
        raise ValueError(f"unknown frame kind {kind!r}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    head = _HEAD.pack(MAGIC, kind, seq % SEQ_MODULO, len(payload))
    return b"".join((head, _CRC.pack(zlib.crc32(head)), payload, _CRC.pack(zlib.crc32(payload))))


class FrameDecoder:
    """Incremental frame decoder: `feed` bytes, then take frames with `next_frame`.

    Bytes before a magic are line noise and are skipped (counted in `skipped_bytes`).
    A frame with a bad header or payload checksum, an unknown kind or an oversized
    length raises ProtocolError; the decoder has then dropped only that frame's first
    byte, so the next call finds any good frame that the bad one overlapped.
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        self._buffer = bytearray()
        self._max_payload = max_payload
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> None:
        self._buffer += data

    def reset(self) -> None:
        """Forget buffered bytes (after a timeout, so a stale partial frame cannot linger)."""
        self._buffer.clear()

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    def next_frame(self) -> Frame | None:
        """The next complete frame, None if more bytes are needed; ProtocolError if bad."""
        buffer = self._buffer
        start = buffer.find(MAGIC)
        if start < 0:
            # keep a trailing first magic byte: its partner may be in the next read
            keep = 1 if buffer[-1:] == MAGIC[:1] else 0
            self._skip(len(buffer) - keep)
            return None
        self._skip(start)
        if len(buffer) < HEADER_BYTES:
            return None
        head = bytes(buffer[: _HEAD.size])
        (head_crc,) = _CRC.unpack_from(buffer, _HEAD.size)
        if zlib.crc32(head) != head_crc:
            self._skip(1)
            raise ProtocolError("frame header checksum mismatch")
        _, kind, seq, length = _HEAD.unpack(head)
        if kind not in KINDS:
            self._skip(1)
            raise ProtocolError(f"unknown frame kind {kind!r}")
        if length > self._max_payload:
            self._skip(1)
            raise ProtocolError(f"frame payload length {length} exceeds {self._max_payload}")
        end = HEADER_BYTES + length
        if len(buffer) < end + TRAILER_BYTES:
            return None
        payload = bytes(buffer[HEADER_BYTES:end])
        (payload_crc,) = _CRC.unpack_from(buffer, end)
        if zlib.crc32(payload) != payload_crc:
            self._skip(1)
            raise ProtocolError(f"payload checksum mismatch in frame seq {seq}")
        del buffer[: end + TRAILER_BYTES]
        return Frame(kind, seq, payload)

    def _skip(self, count: int) -> None:
        if count:
            del self._buffer[:count]
            self.skipped_bytes += count


# --------------------------------------------------------------------------- text


@dataclass(frozen=True)
class Reply:
    """A decoded `R` frame: status, body text and, for ERR, the device's error code."""

    status: ReplyStatus
    body: str
    code: int | None = None


def encode_command(name: str, *args: object) -> bytes:
    text = " ".join([name, *(str(a) for a in args)])
    return text.encode("ascii")


def parse_command(payload: bytes) -> tuple[str, list[str]]:
    """(name, arguments) of a `C` payload; a JSON argument is the rest of the line."""
    text = _ascii(payload, "command")
    name, _, rest = text.strip().partition(" ")
    if not name:
        raise ProtocolError("empty command")
    rest = rest.strip()
    if rest.startswith("{"):
        return name, [rest]
    return name, rest.split()


def encode_reply(status: ReplyStatus, body: str = "", code: int | None = None) -> bytes:
    if status == "ERR":
        return f"ERR {code if code is not None else 0} {body}".encode("ascii")
    return f"{status} {body}".rstrip().encode("ascii")


def parse_reply(payload: bytes) -> Reply:
    text = _ascii(payload, "reply")
    status, _, body = text.partition(" ")
    if status in ("OK", "BUSY"):
        return Reply(status, body)  # type: ignore[arg-type]
    if status == "ERR":
        code_text, _, message = body.partition(" ")
        if not code_text.isdigit():
            raise ProtocolError(f"ERR reply without a numeric code: {_show(text)}")
        return Reply("ERR", message, int(code_text))
    raise ProtocolError(f"reply is neither OK, BUSY nor ERR: {_show(text)}")


def parse_json_object(text: str, what: str) -> dict[str, Any]:
    """A JSON object from a reply body, or ProtocolError naming `what`."""
    try:
        value = json.loads(text)
    except (ValueError, RecursionError):
        raise ProtocolError(f"{what}: not JSON: {_show(text)}") from None
    if not isinstance(value, dict):
        raise ProtocolError(f"{what}: expected a JSON object, got {_show(text)}")
    return value


def _ascii(payload: bytes, what: str) -> str:
    try:
        return payload.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError(f"{what} is not ASCII text: {payload[:40]!r}") from None


def _show(text: str) -> str:
    return repr(text if len(text) <= 60 else text[:57] + "...")


# --------------------------------------------------------------------------- blocks


@dataclass(frozen=True)
class PointBlock:
    """A `B` frame: beams `first_beam ..` of scan `scan_id`, in row-major grid order."""

    scan_id: int
    index: int
    first_beam: int
    records: npt.NDArray[np.void]


def encode_block(scan_id: int, index: int, first_beam: int, records: npt.NDArray[Any]) -> bytes:
    head = _BLOCK_HEAD.pack(scan_id, index, first_beam, len(records))
    return head + np.ascontiguousarray(records, dtype=BEAM_DTYPE).tobytes()


def decode_block(payload: bytes) -> PointBlock:
    """A point block, with its length and flags checked; ProtocolError otherwise."""
    if len(payload) < _BLOCK_HEAD.size:
        raise ProtocolError(f"point block of {len(payload)} bytes is shorter than its header")
    scan_id, index, first_beam, count = _BLOCK_HEAD.unpack_from(payload)
    expected = _BLOCK_HEAD.size + count * BEAM_DTYPE.itemsize
    if len(payload) != expected:
        raise ProtocolError(
            f"point block {index}: {len(payload)} bytes for {count} beams, expected {expected}"
        )
    records = np.frombuffer(payload, dtype=BEAM_DTYPE, offset=_BLOCK_HEAD.size)
    if (records["valid"] > 1).any():
        raise ProtocolError(f"point block {index}: validity flag other than 0 or 1")
    return PointBlock(scan_id, index, first_beam, records)


def scan_records(scan: Scan) -> npt.NDArray[np.void]:
    """The beams of `scan` as wire records, row-major."""
    records = np.empty(scan.shape[0] * scan.shape[1], dtype=BEAM_DTYPE)
    xyz = scan.xyz.reshape(-1, 3)
    records["x"], records["y"], records["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    records["intensity"] = scan.intensity.reshape(-1)
    records["valid"] = scan.valid.reshape(-1)
    return records


# --------------------------------------------------------------------------- header


@dataclass(frozen=True)
class ScanHeader:
    """What the instrument says about a finished scan before its beams are sent.

    `crc32` is the CRC-32 of every beam record in order: an end-to-end check over the
    reassembled scan on top of each block's own checksum.
    """

    scan_id: int
    rows: int
    columns: int
    block_beams: int
    time: dt.datetime
    settings: ScanSettings
    pose: FloatArray
    scanner_position: FloatArray
    crc32: int

    @property
    def beams(self) -> int:
        return self.rows * self.columns

    @property
    def blocks(self) -> int:
        return -(-self.beams // self.block_beams)

    def block_span(self, index: int) -> tuple[int, int]:
        """(first beam, beam count) of block `index`."""
        first = index * self.block_beams
        return first, min(self.block_beams, self.beams - first)

    @classmethod
    def of(cls, scan_id: int, scan: Scan, block_beams: int) -> ScanHeader:
        return cls(
            scan_id=scan_id,
            rows=scan.shape[0],
            columns=scan.shape[1],
            block_beams=block_beams,
            time=scan.time,
            settings=scan.settings,
            pose=scan.pose,
            scanner_position=scan.scanner_position,
            crc32=zlib.crc32(scan_records(scan).tobytes()),
        )

    def to_json(self) -> str:
        s = self.settings
        return json.dumps(
            {
                "scan_id": self.scan_id,
                "rows": self.rows,
                "columns": self.columns,
                "block_beams": self.block_beams,
                "time": self.time.isoformat(),
                "step_rad": s.step_rad,
                "quality": s.quality,
                "azimuth_window_rad": s.azimuth_window_rad,
                "elevation_window_rad": s.elevation_window_rad,
                "scanner": s.scanner,
                "pose": self.pose.reshape(-1).tolist(),
                "scanner_position": self.scanner_position.tolist(),
                "crc32": self.crc32,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> ScanHeader:
        """Parse and check a header; ProtocolError naming the first bad field."""
        raw = parse_json_object(text, "scan header")
        try:
            time = dt.datetime.fromisoformat(_field(raw, "time", str))
        except ValueError:
            raise ProtocolError(f"scan header: bad time {raw['time']!r}") from None
        if time.tzinfo is None:
            raise ProtocolError("scan header: time without a timezone")
        pose = np.array(_numbers(raw, "pose", 16)).reshape(4, 4)
        settings = ScanSettings(
            step_rad=_optional_positive(raw, "step_rad"),
            quality=_field(raw, "quality", str),
            azimuth_window_rad=_window(raw, "azimuth_window_rad"),
            elevation_window_rad=_window(raw, "elevation_window_rad"),
            scanner=_field(raw, "scanner", str),
        )
        header = cls(
            scan_id=_count(raw, "scan_id", 0),
            rows=_count(raw, "rows", 1),
            columns=_count(raw, "columns", 1),
            block_beams=_count(raw, "block_beams", 1),
            time=time,
            settings=settings,
            pose=pose,
            scanner_position=np.array(_numbers(raw, "scanner_position", 3)),
            crc32=_count(raw, "crc32", 0),
        )
        if header.block_beams * BEAM_DTYPE.itemsize + _BLOCK_HEAD.size > MAX_PAYLOAD:
            raise ProtocolError(f"scan header: blocks of {header.block_beams} beams are too big")
        return header


def _field(raw: dict[str, Any], name: str, kind: type) -> Any:
    if name not in raw:
        raise ProtocolError(f"scan header: missing field {name!r}")
    value = raw[name]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ProtocolError(f"scan header: field {name!r} has the wrong type: {value!r}")
    return value


def _count(raw: dict[str, Any], name: str, least: int) -> int:
    value = _field(raw, name, int)
    if value < least or value >= 1 << 32:
        raise ProtocolError(f"scan header: field {name!r} out of range: {value}")
    return int(value)


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ProtocolError(f"scan header: field {name!r} holds a non-number: {value!r}")
    return float(value)


def _numbers(raw: dict[str, Any], name: str, count: int) -> list[float]:
    values = _field(raw, name, list)
    if len(values) != count:
        raise ProtocolError(f"scan header: field {name!r} needs {count} numbers")
    return [_number(v, name) for v in values]


def _optional_positive(raw: dict[str, Any], name: str) -> float | None:
    value = raw.get(name)
    if value is None:
        return None
    number = _number(value, name)
    if number <= 0:
        raise ProtocolError(f"scan header: field {name!r} must be positive, got {number}")
    return number


def _window(raw: dict[str, Any], name: str) -> tuple[float, float] | None:
    if raw.get(name) is None:
        return None
    low, high = _numbers(raw, name, 2)
    return (low, high)
