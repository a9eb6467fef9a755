"""The wire protocol's encoding and decoding, fuzzed: no input raises anything but the
driver's own errors, no damaged frame is ever accepted, good frames survive line noise."""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crackwatch.drivers.errors import ProtocolError, ScannerError, ScannerTimeout
from crackwatch.drivers.hds7000.instrument import Instrument, LinkPolicy
from crackwatch.drivers.hds7000.protocol import (
    BEAM_DTYPE,
    KIND_BLOCK,
    KIND_COMMAND,
    KIND_REPLY,
    MAGIC,
    Frame,
    FrameDecoder,
    ScanHeader,
    decode_block,
    encode_block,
    encode_frame,
    parse_command,
    parse_reply,
    scan_records,
)
from crackwatch.drivers.scan import Scan

frames_st = st.builds(
    Frame,
    kind=st.sampled_from([KIND_COMMAND, KIND_REPLY, KIND_BLOCK]),
    seq=st.integers(0, 2**16 - 1),
    payload=st.binary(max_size=300),
)


def drain(decoder: FrameDecoder) -> Iterator[Frame | ProtocolError]:
    """Every frame or error the decoder yields from what it holds."""
    while True:
        try:
            frame = decoder.next_frame()
        except ProtocolError as exc:
            yield exc
            continue
        if frame is None:
            return
        yield frame


def encoded(frame: Frame) -> bytes:
    return encode_frame(frame.kind, frame.seq, frame.payload)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.integers(1, 64))
def test_decoder_on_any_bytes_raises_only_protocol_errors(data: bytes, chunk: int) -> None:
    decoder = FrameDecoder()
    for start in range(0, len(data), chunk):
        decoder.feed(data[start : start + chunk])
        for _ in drain(decoder):  # ProtocolError is caught there; anything else fails
            pass
    assert decoder.buffered <= len(data)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(frames_st, min_size=1, max_size=6),
    st.lists(st.binary(max_size=40), min_size=7, max_size=7),
    st.integers(1, 97),
)
def test_frames_survive_line_noise_between_them(
    frames: list[Frame], noise: list[bytes], chunk: int
) -> None:
    # noise never holds the magic, as a line's stray bytes almost never do
    noise = [n.replace(MAGIC, b"") for n in noise]
    stream = noise[0] + b"".join(encoded(f) + n for f, n in zip(frames, noise[1:], strict=False))
    decoder = FrameDecoder()
    got: list[Frame] = []
    for start in range(0, len(stream), chunk):
        decoder.feed(stream[start : start + chunk])
        got += [item for item in drain(decoder) if isinstance(item, Frame)]
    assert got == frames


@settings(max_examples=300, deadline=None)
@given(
    st.lists(frames_st, min_size=1, max_size=4),
    st.data(),
)
def test_damaged_frames_are_never_accepted(frames: list[Frame], data: st.DataObject) -> None:
    stream = bytearray(b"".join(encoded(f) for f in frames))
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(stream) - 1))
        if data.draw(st.booleans()):
            stream[at] ^= data.draw(st.integers(1, 255))
        else:
            del stream[at]
    decoder = FrameDecoder()
    decoder.feed(bytes(stream))
    got = [item for item in drain(decoder) if isinstance(item, Frame)]
    # what comes out is some of the frames sent, unchanged, in order
    remaining = iter(frames)
    assert all(any(g == f for f in remaining) for g in got)


def test_decoder_resynchronises_after_a_dropped_byte() -> None:
    first = encode_frame(KIND_REPLY, 1, b"OK one")
    second = encode_frame(KIND_REPLY, 2, b"OK two")
    decoder = FrameDecoder()
    decoder.feed(first[:20] + first[21:] + second)
    items = list(drain(decoder))
    assert isinstance(items[0], ProtocolError)
    assert items[-1] == Frame(KIND_REPLY, 2, b"OK two")


def test_oversized_length_is_refused_before_waiting_for_it() -> None:
    decoder = FrameDecoder(max_payload=100)
    decoder.feed(encode_frame(KIND_BLOCK, 1, bytes(101))[:20])
    with pytest.raises(ProtocolError, match="exceeds 100"):
        decoder.next_frame()


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_payload_parsers_raise_only_protocol_errors(payload: bytes) -> None:
    for parse in (decode_block, parse_reply, parse_command):
        with contextlib.suppress(ProtocolError):
            parse(payload)
    with contextlib.suppress(ProtocolError):
        ScanHeader.from_json(payload.decode("latin1"))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=17) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=20,
)


def small_scan() -> Scan:
    rng = np.random.default_rng(0)
    valid = rng.random((3, 5)) > 0.2
    xyz = np.where(valid[..., None], rng.normal(size=(3, 5, 3)), np.nan)
    return Scan(xyz, rng.random((3, 5)), valid, time=dt.datetime(2026, 1, 2, tzinfo=dt.UTC))


GOOD_HEADER = ScanHeader.of(1, small_scan(), 4).to_json()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(json.loads(GOOD_HEADER))), json_values)
def test_header_with_any_field_replaced_parses_or_raises_protocol_error(
    key: str, value: object
) -> None:
    raw = json.loads(GOOD_HEADER)
    raw[key] = value
    try:
        ScanHeader.from_json(json.dumps(raw))
    except ProtocolError as exc:
        assert key in str(exc) or "scan header" in str(exc)


def test_header_and_blocks_round_trip_exactly() -> None:
    scan = small_scan()
    header = ScanHeader.of(7, scan, block_beams=4)
    again = ScanHeader.from_json(header.to_json())
    assert (again.rows, again.columns, again.blocks, again.crc32) == (3, 5, 4, header.crc32)
    assert again.time == scan.time and again.settings == scan.settings
    records = scan_records(scan)
    block = decode_block(encode_block(7, 3, 12, records[12:15]))
    assert (block.scan_id, block.index, block.first_beam) == (7, 3, 12)
    assert block.records.tobytes() == records[12:15].tobytes()
    assert header.block_span(3) == (12, 3)


def test_block_with_a_bad_flag_or_length_is_refused() -> None:
    records = scan_records(small_scan())[:2].copy()
    payload = encode_block(1, 0, 0, records)
    with pytest.raises(ProtocolError, match="expected"):
        decode_block(payload[:-1])
    records["valid"][1] = 7
    with pytest.raises(ProtocolError, match="validity flag"):
        decode_block(encode_block(1, 0, 0, records))
    assert BEAM_DTYPE.itemsize == 33


class ScriptedTransport:
    """A transport whose far end answers every write with the next scripted bytes."""

    def __init__(self, answers: list[bytes]) -> None:
        self.answers = answers
        self.pending = b""
        self.url = "scripted://"

    def write(self, data: bytes) -> None:
        self.pending += self.answers.pop(0) if self.answers else b""

    def read_some(self, deadline: float) -> bytes:
        if not self.pending:
            raise ScannerTimeout("scripted: nothing more")
        data, self.pending = self.pending, b""
        return data

    def discard_input(self) -> None:
        self.pending = b""


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([b"", b"OK ", b"BUSY ", b"ERR ", b"ERR 3 ", b'OK {"scan_id": ']),
            st.binary(max_size=60),
        ).map(b"".join),
        max_size=3,
    )
)
def test_instrument_on_any_reply_payload_raises_only_scanner_errors(payloads: list[bytes]) -> None:
    # replies in well-formed frames carrying whatever seq the instrument will use next
    for command in ("identify", "status", "start_scan"):
        instrument = Instrument(ScriptedTransport([]), LinkPolicy(timeout_s=0.01, retries=1))
        seq = instrument._seq + 1
        answers = [encode_frame(KIND_REPLY, seq, p) for p in payloads]
        instrument.transport = ScriptedTransport(answers)  # type: ignore[assignment]
        instrument.policy = LinkPolicy(timeout_s=0.01, retries=len(payloads), backoff_s=0.0)
        with contextlib.suppress(ScannerError):
            getattr(instrument, command)()


def test_reply_with_a_stale_sequence_number_is_ignored() -> None:
    instrument = Instrument(ScriptedTransport([]), LinkPolicy(timeout_s=0.01, retries=0))
    seq = instrument._seq + 1
    stale = encode_frame(KIND_REPLY, seq - 1, b"OK old answer")
    fresh = encode_frame(KIND_REPLY, seq, b"OK Leica HDS7000")
    instrument.transport = ScriptedTransport([stale + fresh])  # type: ignore[assignment]
    start = time.monotonic()
    assert instrument.identify() == "Leica HDS7000"
    assert instrument.stats.stale_frames == 1
    assert time.monotonic() - start < 1.0
