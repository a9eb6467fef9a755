"""The virtual HDS 7000: the simulator behind crackwatch's wire protocol, faults on demand.

`VirtualInstrument` is the instrument's side of docs/protocol.md as a transport-free
state machine: bytes in, frames out. A scan runs in a worker thread (HDR answers BUSY
until it is done), finished scans are held until DONE, and the last reply is resent for
a repeated sequence number. Three links put it where the driver can reach it:

- `PtyServer`: a pseudo-terminal (os.openpty); the driver opens its slave device path,
  exactly as it opens a serial port;
- `TcpServer`: a loopback TCP port, for `socket://127.0.0.1:PORT`;
- the pyserial URL `hds7000sim://NAME?seed=..&step_mrad=..`: the instrument in-process
  (module `crackwatch.sim.protocol_hds7000sim`), through the same driver code.

`Faults` switches the link's and the instrument's misbehaviour per test: latency, a
dropped byte or a flipped byte in every n-th frame sent, a link cut in the middle of a
point block (silence for a number of commands, a hang-up, or a restart that loses the
held scans), a busy instrument and a device error. Faults are counted in frames and
commands, not in seconds, so a test's outcome never hangs on a race between sleeps.
`serve` runs a server from the command line (`crackwatch sim serve`).

Not here: the physics (crackwatch.sim.instrument), the driver (crackwatch.drivers.hds7000).
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import threading
import time
import tty
import urllib.parse
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt
import serial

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


class _Hangup:
    """Marker in the output: the link is to be closed here."""


HANGUP = _Hangup()
Outgoing = bytes | _Hangup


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


# --------------------------------------------------------------------------- links


def _send_all(fd: int, chunks: list[Outgoing], latency_s: float, stop: threading.Event) -> bool:
    """Write `chunks` to the non-blocking `fd`; False where a HANGUP ends the link."""
    for chunk in chunks:
        if isinstance(chunk, _Hangup):
            return False
        if latency_s:
            time.sleep(latency_s)
        view = memoryview(chunk)
        while view and not stop.is_set():
            select.select([], [fd], [], 0.1)
            try:
                view = view[os.write(fd, view) :]
            except BlockingIOError:
                continue
    return True


class PtyServer:
    """The instrument on a pseudo-terminal; the driver opens `self.url` (the slave path)."""

    def __init__(self, instrument: VirtualInstrument) -> None:
        self.instrument = instrument
        self._master, self._slave = os.openpty()
        # raw at once, so nothing the driver writes before pyserial opens it is echoed
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.url = os.ttyname(self._slave)
        self.hung_up = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="virtual-hds7000-pty", daemon=True)

    def start(self) -> PtyServer:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                continue
            try:
                data = os.read(self._master, 1 << 16)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                return
            out = self.instrument.receive(data)
            if not _send_all(self._master, out, self.instrument.faults.latency_s, self._stop):
                self._hang_up()
                return

    def _hang_up(self) -> None:
        # Closing both ends makes the device vanish: the driver's reads fail, and the
        # path cannot be opened again, as with a USB adapter pulled out.
        self.hung_up = True
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        if not self.hung_up:
            self._hang_up()
        self.instrument.wait_idle()


class TcpServer:
    """The instrument on a loopback TCP port, one client at a time; `self.url` is socket://."""

    def __init__(self, instrument: VirtualInstrument, host: str = "127.0.0.1", port: int = 0):
        self.instrument = instrument
        self._listener = socket.create_server((host, port))
        self._listener.setblocking(False)
        self.address = self._listener.getsockname()[:2]
        self.url = f"socket://{self.address[0]}:{self.address[1]}"
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="virtual-hds7000-tcp", daemon=True)

    def start(self) -> TcpServer:
        self._thread.start()
        return self

    def _run(self) -> None:
        client: socket.socket | None = None
        while not self._stop.is_set():
            watched = [self._listener] + ([client] if client is not None else [])
            ready, _, _ = select.select(watched, [], [], 0.05)
            if self._listener in ready:
                if client is not None:
                    client.close()
                client, _ = self._listener.accept()
                client.setblocking(False)
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.connections += 1
                self.instrument.reset_link()
                continue
            if client is None or client not in ready:
                continue
            try:
                data = client.recv(1 << 16)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            out = self.instrument.receive(data) if data else [HANGUP]
            if not _send_all(client.fileno(), out, self.instrument.faults.latency_s, self._stop):
                client.close()
                client = None
        if client is not None:
            client.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self._listener.close()
        self.instrument.wait_idle()


@contextlib.contextmanager
def running(server: PtyServer | TcpServer) -> Iterator[PtyServer | TcpServer]:
    """Start `server` for the `with` block and stop it after."""
    server.start()
    try:
        yield server
    finally:
        server.stop()


# --------------------------------------------------------------------------- in-process

# Instruments reachable as hds7000sim://NAME; a reopened port finds the same instrument,
# with its held scans, as a re-plugged cable finds the same scanner.
_INSTANCES: dict[str, VirtualInstrument] = {}
_INSTANCES_LOCK = threading.Lock()


def attach(name: str, instrument: VirtualInstrument) -> str:
    """Make `instrument` reachable as `hds7000sim://name`; returns that URL."""
    with _INSTANCES_LOCK:
        _INSTANCES[name] = instrument
    return f"hds7000sim://{name}"


def detach(name: str) -> None:
    with _INSTANCES_LOCK:
        _INSTANCES.pop(name, None)


def _instance_for(url: str) -> VirtualInstrument:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "hds7000sim":
        raise serial.SerialException(f"not an hds7000sim:// URL: {url!r}")
    name = parts.netloc or "default"
    with _INSTANCES_LOCK:
        if name not in _INSTANCES:
            options = dict(urllib.parse.parse_qsl(parts.query))
            unknown = set(options) - {"seed", "step_mrad", "block_beams"}
            if unknown:
                raise serial.SerialException(f"{url}: unknown option(s) {sorted(unknown)}")
            try:
                scanner = SimScanner(
                    seed=int(options.get("seed", 0)),
                    step_mrad=float(options.get("step_mrad", 7.0)),
                )
                block_beams = int(options.get("block_beams", DEFAULT_BLOCK_BEAMS))
            except (ValueError, CrackwatchError) as exc:
                raise serial.SerialException(f"{url}: {exc}") from None
            _INSTANCES[name] = VirtualInstrument(scanner, block_beams=block_beams)
        return _INSTANCES[name]


class Serial(serial.SerialBase):
    """A pyserial port whose far end is a `VirtualInstrument` in this process.

    The instrument answers inside `write`, so a read finds every byte that will ever
    come; an empty read waits out its timeout, as a quiet serial line does.
    """

    def open(self) -> None:
        if self._port is None:
            raise serial.SerialException("port must be configured before it can be used")
        if self.is_open:
            raise serial.SerialException("port already open")
        self._instrument = _instance_for(str(self._port))
        self._instrument.reset_link()
        self._buffer = bytearray()
        self._dead = False
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self) -> None:
        """Nothing to set up: there is no line."""

    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._buffer)

    def read(self, size: int = 1) -> bytes:
        self._check()
        if not self._buffer:
            if self._dead:
                raise serial.SerialException("virtual instrument hung up")
            if self._timeout:
                time.sleep(self._timeout)
        data = bytes(self._buffer[:size])
        del self._buffer[:size]
        return data

    def write(self, data: bytes) -> int:
        self._check()
        if self._dead:
            raise serial.SerialException("virtual instrument hung up")
        latency_s = self._instrument.faults.latency_s
        for chunk in self._instrument.receive(bytes(data)):
            if isinstance(chunk, _Hangup):
                self._dead = True
                break
            if latency_s:
                time.sleep(latency_s)
            self._buffer += chunk
        return len(data)

    def reset_input_buffer(self) -> None:
        self._check()
        self._buffer.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    def _check(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()


if "crackwatch.sim" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("crackwatch.sim")


# --------------------------------------------------------------------------- CLI


def serve(
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    pty: bool = False,
    faults: Faults | None = None,
    scene: str | None = None,
    step_mrad: float = 7.0,
    seed: int = 0,
    block_beams: int = DEFAULT_BLOCK_BEAMS,
    announce: Callable[[str], object] = print,
    stop: threading.Event | None = None,
) -> None:
    """Run the virtual instrument until interrupted (or `stop` is set).

    On a pty with `pty=True` (host and port unused), else on TCP `host:port` (0: any
    free port). `announce` gets one line saying what to put in `port = ...`.
    """
    scanner = SimScanner(scene=scene, step_mrad=step_mrad, seed=seed)
    instrument = VirtualInstrument(scanner, faults, block_beams)
    server: PtyServer | TcpServer = (
        PtyServer(instrument) if pty else TcpServer(instrument, host, port)
    )
    stop = stop or threading.Event()
    server.start()
    announce(f"virtual HDS 7000 listening: port = {server.url!r}")
    try:
        while not stop.wait(0.2):
            if isinstance(server, PtyServer) and server.hung_up:
                # a hang-up fault closed the pty: a new one, as a re-plugged adapter
                server.stop()
                server = PtyServer(instrument).start()
                announce(f"virtual HDS 7000 re-plugged: port = {server.url!r}")
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
