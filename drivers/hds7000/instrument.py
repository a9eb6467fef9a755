"""The HDS 7000 command set: one method per command, each reply checked.

This is the one place that knows what the instrument is asked and what it answers. The
vendor's own control interface is not public; the commands here are crackwatch's own
protocol (docs/protocol.md), spoken by the simulator's virtual instrument. A bridge to
the real instrument (for example through the vendor's SDK on a gateway machine) would
replace this module and keep its methods.

Each command goes out in a `C` frame with a fresh sequence number; a lost or garbled
reply is retried with the *same* number, so the instrument can answer a repeat from its
cache instead of acting twice (a repeated SCAN does not start a second scan). Frames
with another sequence number are stale replies to earlier attempts and are dropped.

Not here: reconnecting, waiting for a busy instrument, reassembling a scan (driver.py).
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from crackwatch.drivers.errors import (
    DeviceBusy,
    DeviceError,
    ProtocolError,
    ScannerError,
    ScannerTimeout,
)
from crackwatch.drivers.hds7000.protocol import (
    KIND_COMMAND,
    KIND_REPLY,
    SEQ_MODULO,
    Frame,
    FrameDecoder,
    PointBlock,
    Reply,
    ScanHeader,
    decode_block,
    encode_command,
    encode_frame,
    parse_json_object,
    parse_reply,
)
from crackwatch.drivers.hds7000.transport import Transport

# At most this many block ranges in one DATA request, to keep the command line short.
MAX_RANGES = 64


@dataclass(frozen=True)
class LinkPolicy:
    """How long to wait for a reply and how often to resend a command."""

    timeout_s: float = 5.0
    retries: int = 3
    backoff_s: float = 0.2

    def pause_s(self, attempt: int) -> float:
        """The wait before retry number `attempt` (1-based): exponential backoff."""
        return self.backoff_s * 2 ** (attempt - 1)


@dataclass
class LinkStats:
    """What the link went through, for logs and tests."""

    commands: int = 0
    resent: int = 0
    bad_frames: int = 0
    stale_frames: int = 0
    faults: list[str] = field(default_factory=list)


class Instrument:
    """The instrument's commands over a `Transport`."""

    def __init__(self, transport: Transport, policy: LinkPolicy) -> None:
        self.transport = transport
        self.policy = policy
        self.stats = LinkStats()
        self._decoder = FrameDecoder()
        # a random start, so a new driver's first command cannot match the instrument's
        # cached reply to the previous driver's command of the same number
        self._seq = random.randrange(SEQ_MODULO)

    def forget_input(self) -> None:
        """Drop partial frames (after a timeout or a reconnect)."""
        self._decoder.reset()

    # ----------------------------------------------------------------- commands

    def identify(self) -> str:
        reply = self._exchange("IDN?")
        if not reply.body:
            raise ProtocolError("IDN? answered with an empty identity")
        return reply.body

    def status(self) -> dict[str, Any]:
        return parse_json_object(self._exchange("STAT?").body, "STAT? reply")

    def configure(self, settings: dict[str, Any]) -> None:
        self._exchange("CONF", json.dumps(settings))

    def start_scan(self) -> int:
        """Start a scan and return its id; DeviceBusy if the instrument cannot start now."""
        reply = self._exchange("SCAN")
        if reply.status == "BUSY":
            raise DeviceBusy(f"instrument busy, cannot start a scan: {reply.body or 'busy'}")
        raw = parse_json_object(reply.body, "SCAN reply")
        scan_id = raw.get("scan_id")
        if isinstance(scan_id, bool) or not isinstance(scan_id, int) or scan_id < 0:
            raise ProtocolError(f"SCAN reply without a valid scan_id: {reply.body!r}")
        return scan_id

    def scan_header(self, scan_id: int) -> ScanHeader | None:
        """The header of a finished scan, None while the instrument is still scanning."""
        reply = self._exchange("HDR", scan_id)
        if reply.status == "BUSY":
            return None
        header = ScanHeader.from_json(reply.body)
        if header.scan_id != scan_id:
            raise ProtocolError(f"HDR {scan_id} answered with the header of scan {header.scan_id}")
        return header

    def release(self, scan_id: int) -> None:
        """Tell the instrument the scan is safely received and may be dropped."""
        self._exchange("DONE", scan_id)

    def stream(self, header: ScanHeader, indices: Sequence[int]) -> Iterator[PointBlock]:
        """Ask for the blocks `indices` (ascending) and yield each good one as it arrives.

        A garbled or inconsistent block is skipped (the caller asks again for what is
        still missing). Ends at the instrument's closing reply; ScannerTimeout if the
        stream stalls for longer than the reply timeout.
        """
        ranges = _ranges(indices)[:MAX_RANGES]
        spec = ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in ranges)
        seq = self._send("DATA", header.scan_id, spec)
        while True:
            try:
                frame = self._await(seq)
            except ProtocolError as exc:
                self.stats.bad_frames += 1
                self.stats.faults.append(str(exc))
                continue
            if frame.kind == KIND_REPLY:
                _raise_for_error(parse_reply(frame.payload), "DATA")
                return
            try:
                block = decode_block(frame.payload)
                _check_block(block, header)
            except ProtocolError as exc:
                self.stats.bad_frames += 1
                self.stats.faults.append(str(exc))
                continue
            yield block

    # ----------------------------------------------------------------- exchanges

    def _exchange(self, name: str, *args: object) -> Reply:
        """Send a command and return its OK or BUSY reply, resending on a lost reply."""
        seq = self._next_seq()
        frame = encode_frame(KIND_COMMAND, seq, encode_command(name, *args))
        failure: ScannerError | None = None
        for attempt in range(self.policy.retries + 1):
            if attempt:
                self.stats.resent += 1
                time.sleep(self.policy.pause_s(attempt))
                self.forget_input()
                self.transport.discard_input()
            self.transport.write(frame)
            try:
                answer = self._await(seq)
            except (ScannerTimeout, ProtocolError) as exc:
                if isinstance(exc, ProtocolError):
                    self.stats.bad_frames += 1
                self.stats.faults.append(f"{name}: {exc}")
                failure = exc
                continue
            if answer.kind != KIND_REPLY:
                failure = ProtocolError(f"{name}: expected a reply frame, got a point block")
                continue
            reply = parse_reply(answer.payload)
            _raise_for_error(reply, name)
            return reply
        assert failure is not None
        raise type(failure)(f"{name}: {failure} (after {self.policy.retries + 1} attempts)")

    def _send(self, name: str, *args: object) -> int:
        seq = self._next_seq()
        self.transport.write(encode_frame(KIND_COMMAND, seq, encode_command(name, *args)))
        return seq

    def _await(self, seq: int) -> Frame:
        """The next frame carrying `seq`, within the reply timeout of the last byte."""
        deadline = time.monotonic() + self.policy.timeout_s
        while True:
            frame = self._decoder.next_frame()
            if frame is None:
                try:
                    self._decoder.feed(self.transport.read_some(deadline))
                except ScannerTimeout:
                    self.forget_input()
                    raise
                continue
            if frame.seq != seq or frame.kind == KIND_COMMAND:
                self.stats.stale_frames += 1
                continue
            return frame

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % SEQ_MODULO
        self.stats.commands += 1
        return self._seq


def _raise_for_error(reply: Reply, command: str) -> None:
    if reply.status == "ERR":
        raise DeviceError(f"{command}: instrument error {reply.code}: {reply.body}", reply.code)


def _check_block(block: PointBlock, header: ScanHeader) -> None:
    if block.scan_id != header.scan_id:
        raise ProtocolError(f"block of scan {block.scan_id} while receiving {header.scan_id}")
    if not 0 <= block.index < header.blocks:
        raise ProtocolError(f"block index {block.index} outside 0..{header.blocks - 1}")
    first, count = header.block_span(block.index)
    if (block.first_beam, len(block.records)) != (first, count):
        raise ProtocolError(
            f"block {block.index} holds beams {block.first_beam}+{len(block.records)}, "
            f"expected {first}+{count}"
        )


def _ranges(indices: Sequence[int]) -> list[tuple[int, int]]:
    """Ascending indices as inclusive (first, last) runs."""
    runs: list[tuple[int, int]] = []
    for index in indices:
        if runs and index == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], index)
        else:
            runs.append((index, index))
    return runs
