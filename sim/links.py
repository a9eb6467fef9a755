"""The links that put the virtual HDS 7000 where the driver can reach it.

- `PtyServer`: a pseudo-terminal (os.openpty); the driver opens its slave device path,
  exactly as it opens a serial port;
- `TcpServer`: a loopback TCP port, for `socket://127.0.0.1:PORT`;
- `Serial`, the pyserial URL `hds7000sim://NAME?seed=..&step_mrad=..`: the instrument
  in-process (module `crackwatch.sim.protocol_hds7000sim`), through the same driver code.

`serve` runs a server from the command line (`crackwatch sim serve`). The instrument
itself is `crackwatch.sim.virtual.VirtualInstrument`; this module only moves its bytes.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import threading
import time
import tty
import urllib.parse
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import serial

from crackwatch.drivers.errors import CrackwatchError
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.virtual import (
    DEFAULT_BLOCK_BEAMS,
    HANGUP,
    Faults,
    Hangup,
    Outgoing,
    VirtualInstrument,
)

# --------------------------------------------------------------------------- links


def _send_all(fd: int, chunks: list[Outgoing], latency_s: float, stop: threading.Event) -> bool:
    """Write `chunks` to the non-blocking `fd`; False where a HANGUP ends the link."""
    for chunk in chunks:
        if isinstance(chunk, Hangup):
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
            if isinstance(chunk, Hangup):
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


@dataclass(frozen=True)
class Listen:
    """Where the virtual instrument listens: a pty with `pty=True` (host and port
    unused), else TCP `host:port` (port 0: any free port)."""

    host: str = "127.0.0.1"
    port: int = 0
    pty: bool = False


def serve(
    scanner: SimScanner,
    listen: Listen = Listen(),
    *,
    faults: Faults | None = None,
    block_beams: int = DEFAULT_BLOCK_BEAMS,
    announce: Callable[[str], object] = print,
    stop: threading.Event | None = None,
) -> None:
    """Run the virtual instrument on `scanner` until interrupted (or `stop` is set).

    `announce` gets one line saying what to put in `port = ...`.
    """
    instrument = VirtualInstrument(scanner, faults, block_beams)
    server: PtyServer | TcpServer = (
        PtyServer(instrument) if listen.pty else TcpServer(instrument, listen.host, listen.port)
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
