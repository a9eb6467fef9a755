"""The virtual HDS 7000: the simulator behind crackwatch's wire protocol, faults on demand.

`VirtualInstrument` is the instrument's side of docs/protocol.md as a transport-free
state machine: bytes in, frames out. A scan runs in a worker thread (HDR answers BUSY
until it is done), finished scans are held until DONE, and the last reply is resent for
a repeated sequence number. `crackwatch.sim.links` puts it where a driver can reach it
(a pseudo-terminal, a TCP port, or the in-process pyserial URL `hds7000sim://`).

`Faults` switches the link's and the instrument's misbehaviour per test: latency, a
dropped byte or a flipped byte in every n-th frame sent, a link cut in the middle of a
point block (silence for a number of commands, a hang-up, or a restart that loses the
held scans), a busy instrument and a device error. Faults are counted in frames and
commands, not in seconds, so a test's outcome never hangs on a race between sleeps.

Not here: the physics (crackwatch.sim.instrument), the links (crackwatch.sim.links), the
driver (crackwatch.drivers.hds7000).
"""

from __future__ import annotations

import json
import threading
from collections import Counter
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import CrackwatchError, InputError, ProtocolError
from crackwatch.drivers.hds7000.protocol import (
    KIND_BLOCK,
    KIND_COMMAND,
    KIND_REPLY,
    FrameDecoder,
    ReplyStatus,
    ScanHeader,
    encode_block,
    encode_frame,
    encode_reply,
    parse_command,
    parse_json_object,
    scan_records,
)
from crackwatch.sim.backend import SimScanner

DEFAULT_BLOCK_BEAMS = 1024  # 33 kB frames
# Error numbers of the virtual instrument (docs/protocol.md lists them).
ERR_BAD_ARGUMENT = 11
ERR_UNKNOWN_COMMAND = 12
ERR_UNKNOWN_SCAN = 20
ERR_SCAN_FAILED = 30


@dataclass(frozen=True)
class Faults:
    """Misbehaviour to inject; the default is a perfect link and a healthy instrument.

    Frame counts run over every frame the instrument sends, from 1.
    """

    latency_s: float = 0.0  # before each frame sent
    drop_every: int = 0  # drop one byte of every n-th frame sent
    corrupt_every: int = 0  # flip one byte of every n-th frame sent
    disconnect_after_blocks: int | None = None  # cut inside point block n+1 (once)
    outage_commands: int = 0  # after the cut, ignore this many commands
    hangup: bool = False  # at the cut, close the port or connection instead
    forget_on_disconnect: bool = False  # at the cut, restart and lose the held scans
    busy_scans: int = 0  # answer this many SCAN commands with BUSY
    scan_polls: int = 0  # answer HDR with BUSY this many times for each scan
    error_code: int | None = None  # a device error state: SCAN answers ERR
    error_message: str = "laser temperature out of range"
    seed: int = 0  # which byte is dropped or flipped


def parse_faults(spec: str) -> Faults:
    """Faults from `key=value,key=value` (the field names of `Faults`), for the CLI."""
    kinds = {f.name: f.type for f in fields(Faults)}
    values: dict[str, Any] = {}
    for item in filter(None, (part.strip() for part in spec.split(","))):
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in kinds:
            raise InputError(f"fault {item!r}: expected KEY=VALUE, KEY one of {', '.join(kinds)}")
        kind = str(kinds[key])
        try:
            if "bool" in kind:
                if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(text)
                values[key] = text.lower() in ("true", "1", "yes")
            elif "float" in kind:
                values[key] = float(text)
            elif "int" in kind:
                values[key] = int(text)
            else:
                values[key] = text
        except ValueError:
            raise InputError(f"fault {key}: bad value {text!r}") from None
    return Faults(**values)


class Hangup:
    """Marker in the output: the link is to be closed here."""


HANGUP = Hangup()
Outgoing = bytes | Hangup


@dataclass
class _Held:
    """A scan the instrument has taken, or is taking."""

    thread: threading.Thread
    header: ScanHeader | None = None
    records: npt.NDArray[np.void] | None = None
    error: str | None = None
    busy_polls_left: int = 0


class VirtualInstrument:
    """The instrument's protocol engine around a `SimScanner`; thread-safe."""

    def __init__(
        self,
        scanner: SimScanner | None = None,
        faults: Faults | None = None,
        block_beams: int = DEFAULT_BLOCK_BEAMS,
    ) -> None:
        self.scanner = scanner if scanner is not None else SimScanner()
        self.scanner.connect()
        self.block_beams = block_beams
        self.injected: Counter[str] = Counter()
        self._faults = faults or Faults()
        self._rng = np.random.default_rng(self._faults.seed)
        self._decoder = FrameDecoder()
        self._lock = threading.RLock()
        self._held: dict[int, _Held] = {}
        self._next_id = 1
        self._frames_sent = 0
        self._blocks_sent = 0
        self._busy_left = self._faults.busy_scans
        self._silent_left = 0
        self._cut_done = False
        self._last: tuple[int, bytes, list[bytes]] | None = None

    @property
    def faults(self) -> Faults:
        return self._faults

    def set_faults(self, faults: Faults) -> None:
        """Switch the faults (counters of the old ones restart)."""
        with self._lock:
            self._faults = faults
            self._rng = np.random.default_rng(faults.seed)
            self._busy_left = faults.busy_scans
            self._cut_done = False
            self._frames_sent = self._blocks_sent = 0

    def reset_link(self) -> None:
        """A new connection: forget half-received command bytes."""
        with self._lock:
            self._decoder.reset()

    def wait_idle(self, timeout_s: float = 30.0) -> None:
        """Wait for scans in progress (tests and shutdown)."""
        for held in list(self._held.values()):
            held.thread.join(timeout_s)

    # ------------------------------------------------------------------ bytes

    def receive(self, data: bytes) -> list[Outgoing]:
        """Take bytes from the link; return what to send back, in order."""
        out: list[Outgoing] = []
        with self._lock:
            self._decoder.feed(data)
            while True:
                try:
                    frame = self._decoder.next_frame()
                except ProtocolError:
                    self.injected["bad_commands_received"] += 1
                    continue
                if frame is None:
                    return out
                if frame.kind != KIND_COMMAND:
                    continue
                if self._silent_left > 0:  # the line is dead: nothing arrives
                    self._silent_left -= 1
                    self.injected["ignored_commands"] += 1
                    continue
                out.extend(self._handle(frame.seq, frame.payload))
                if out and out[-1] is HANGUP:
                    self._decoder.reset()
                    return out

    def _handle(self, seq: int, payload: bytes) -> list[Outgoing]:
        if self._last is not None and self._last[:2] == (seq, payload):
            self.injected["replayed"] += 1
            return [self._damaged(f) for f in self._last[2]]
        try:
            name, args = parse_command(payload)
        except ProtocolError as exc:
            return self._reply(seq, payload, "ERR", str(exc), ERR_UNKNOWN_COMMAND)
        if name == "DATA":
            return self._data(seq, args)
        try:
            status, body, code = self._command(name, args)
        except CrackwatchError as exc:
            status, body, code = "ERR", str(exc), ERR_BAD_ARGUMENT
        return self._reply(seq, payload, status, body, code)

    def _reply(
        self, seq: int, payload: bytes, status: ReplyStatus, body: str, code: int | None = None
    ) -> list[Outgoing]:
        frame = encode_frame(KIND_REPLY, seq, encode_reply(status, body, code))
        self._last = (seq, payload, [frame])
        return [self._damaged(frame)]

    # ------------------------------------------------------------------ commands

    def _command(self, name: str, args: list[str]) -> tuple[ReplyStatus, str, int | None]:
        if name == "IDN?":
            return "OK", self.scanner.identify(), None
        if name == "STAT?":
            return "OK", self._status_json(), None
        if name == "CONF":
            if self._scanning():
                return "BUSY", "scanning", None
            settings = parse_json_object(args[0] if args else "", "CONF")
            self.scanner.configure(**settings)
            return "OK", "", None
        if name == "SCAN":
            return self._start_scan()
        if name == "HDR":
            held = self._lookup(args)
            if held is None:
                return "ERR", f"no scan {' '.join(args)}", ERR_UNKNOWN_SCAN
            if held.thread.is_alive() or held.busy_polls_left > 0:
                held.busy_polls_left = max(0, held.busy_polls_left - 1)
                return "BUSY", "scanning", None
            if held.error is not None or held.header is None:
                return "ERR", f"scan failed: {held.error}", ERR_SCAN_FAILED
            return "OK", held.header.to_json(), None
        if name == "DONE":
            held = self._lookup(args)
            if held is None:
                return "ERR", f"no scan {' '.join(args)}", ERR_UNKNOWN_SCAN
            self._held.pop(int(args[0]))
            return "OK", "", None
        return "ERR", f"unknown command {name!r}", ERR_UNKNOWN_COMMAND

    def _status_json(self) -> str:
        state = "error" if self._faults.error_code is not None else "idle"
        if self._scanning():
            state = "scanning"
        return json.dumps(
            {
                "ready": state == "idle",
                "state": state,
                "held_scans": sorted(self._held),
                "simulated": True,
            }
        )

    def _scanning(self) -> bool:
        return any(h.thread.is_alive() for h in self._held.values())

    def _start_scan(self) -> tuple[ReplyStatus, str, int | None]:
        faults = self._faults
        if faults.error_code is not None:
            return "ERR", faults.error_message, faults.error_code
        if self._busy_left > 0:
            self._busy_left -= 1
            self.injected["busy"] += 1
            return "BUSY", "levelling", None
        if self._scanning():
            return "BUSY", "scanning", None
        scan_id = self._next_id
        self._next_id += 1
        held = _Held(threading.Thread(target=self._take, args=(scan_id,), daemon=True))
        held.busy_polls_left = faults.scan_polls
        self._held[scan_id] = held
        held.thread.start()
        return "OK", f'{{"scan_id": {scan_id}}}', None

    def _take(self, scan_id: int) -> None:
        held = self._held[scan_id]
        try:
            scan = self.scanner.scan()
        except CrackwatchError as exc:
            held.error = str(exc)
            return
        held.records = scan_records(scan)
        held.header = ScanHeader.of(scan_id, scan, self.block_beams)

    def _lookup(self, args: list[str]) -> _Held | None:
        if len(args) != 1 or not args[0].isdigit():
            return None
        return self._held.get(int(args[0]))

    def _data(self, seq: int, args: list[str]) -> list[Outgoing]:
        held = self._lookup(args[:1])
        if held is None or held.header is None or held.records is None:
            return self._reply(seq, b"", "ERR", f"no scan {args[:1]}", ERR_UNKNOWN_SCAN)
        header, records = held.header, held.records
        try:
            indices = _parse_ranges(args[1] if len(args) == 2 else "", header.blocks)
        except ValueError as exc:
            return self._reply(seq, b"", "ERR", str(exc), ERR_BAD_ARGUMENT)
        out: list[Outgoing] = []
        for index in indices:
            first, count = header.block_span(index)
            payload = encode_block(header.scan_id, index, first, records[first : first + count])
            frame = encode_frame(KIND_BLOCK, seq, payload)
            self._blocks_sent += 1
            cut_at = self._faults.disconnect_after_blocks
            if cut_at is not None and not self._cut_done and self._blocks_sent > cut_at:
                out.append(frame[: len(frame) // 2])
                out.extend(self._cut())
                return out
            out.append(self._damaged(frame))
        out.append(self._damaged(encode_frame(KIND_REPLY, seq, encode_reply("OK", str(len(out))))))
        return out

    def _cut(self) -> list[Outgoing]:
        """The link dies in the middle of a frame."""
        self._cut_done = True
        self.injected["disconnects"] += 1
        self._last = None
        if self._faults.forget_on_disconnect:
            self._held.clear()
        self._silent_left = self._faults.outage_commands
        return [HANGUP] if self._faults.hangup else []

    # ------------------------------------------------------------------ faults

    def _damaged(self, frame: bytes) -> bytes:
        """The frame as the faulty link delivers it."""
        faults = self._faults
        self._frames_sent += 1
        n = self._frames_sent
        if faults.drop_every and n % faults.drop_every == 0:
            at = int(self._rng.integers(len(frame)))
            frame = frame[:at] + frame[at + 1 :]
            self.injected["dropped_bytes"] += 1
        if faults.corrupt_every and n % faults.corrupt_every == 0:
            at = int(self._rng.integers(len(frame)))
            frame = frame[:at] + bytes([frame[at] ^ 0x5A]) + frame[at + 1 :]
            self.injected["corrupted_frames"] += 1
        return frame


def _parse_ranges(spec: str, blocks: int) -> list[int]:
    """`0-3,7,9-12` as ascending block indices, each below `blocks`."""
    indices: list[int] = []
    for part in filter(None, spec.split(",")):
        low, _, high = part.partition("-")
        if not low.isdigit() or (high and not high.isdigit()):
            raise ValueError(f"bad block range {part!r}")
        first, last = int(low), int(high or low)
        if not first <= last < blocks:
            raise ValueError(f"block range {part!r} outside 0..{blocks - 1}")
        indices.extend(range(first, last + 1))
    if not indices:
        raise ValueError("no blocks asked for")
    return indices
