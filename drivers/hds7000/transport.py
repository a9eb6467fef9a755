"""Bytes to and from the instrument over any pyserial URL, each read with a deadline.

`Transport` opens the link with `serial.serial_for_url`, so one driver works over a
serial device, `socket://host:port`, `rfc2217://`, `loop://` and the simulator's
`hds7000sim://`. It turns pyserial's quiet failures into the driver's errors: a read
that times out returns short in pyserial and raises `ScannerTimeout` here, an I/O
failure of an open port raises `Disconnected`, a port that cannot be opened `LinkError`.

Not here: framing (protocol.py), what the bytes mean (instrument.py), retries (driver.py).
"""

from __future__ import annotations

import contextlib
import importlib
import time

import serial

from crackwatch.drivers.errors import Disconnected, LinkError, ScannerTimeout

# URL schemes served by another crackwatch package, imported on first use so that
# `drivers` does not import `sim` (the same rule as the backend registry).
_SCHEME_PROVIDERS = {"hds7000sim": "crackwatch.sim.virtual"}
_READ_CHUNK = 1 << 16


class Transport:
    """A byte link with deadlines. `url` is any pyserial URL; `baudrate` is for real ports."""

    def __init__(self, url: str, *, baudrate: int = 115200, write_timeout_s: float = 5.0) -> None:
        if not isinstance(url, str) or not url:
            raise LinkError(f"scanner port must be a device path or pyserial URL, got {url!r}")
        self.url = url
        self.baudrate = baudrate
        self.write_timeout_s = write_timeout_s
        self._port: serial.SerialBase | None = None
        self._open_error: str | None = None

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        if self._port is not None:
            return
        scheme = self.url.partition("://")[0].lower() if "://" in self.url else ""
        if scheme in _SCHEME_PROVIDERS:
            importlib.import_module(_SCHEME_PROVIDERS[scheme])
        try:
            self._port = serial.serial_for_url(
                self.url, baudrate=self.baudrate, timeout=0, write_timeout=self.write_timeout_s
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            self._open_error = f"cannot open scanner port {self.url}: {exc}"
            raise LinkError(self._open_error) from None
        self._open_error = None

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            # the link is being given up; a failing close changes nothing
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def reopen(self) -> None:
        self.close()
        self.open()

    def write(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
            port.flush()
        except serial.SerialTimeoutException:
            raise ScannerTimeout(
                f"{self.url}: write of {len(data)} bytes not accepted within "
                f"{self.write_timeout_s} s"
            ) from None
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"{self.url}: link lost while writing: {exc}") from None

    def read_some(self, deadline: float) -> bytes:
        """At least one byte, or ScannerTimeout once `deadline` (time.monotonic) passes."""
        port = self._require()
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ScannerTimeout(f"{self.url}: no reply from the scanner in time")
            try:
                # One byte with the deadline, then whatever else has arrived without
                # waiting: pyserial's read(n) would wait for all n bytes or the timeout,
                # and on a timeout it returns short (or empty) instead of raising.
                port.timeout = remaining
                data = port.read(1)
                if data:
                    port.timeout = 0
                    data += port.read(_READ_CHUNK)
            except (serial.SerialException, OSError) as exc:
                raise Disconnected(f"{self.url}: link lost while reading: {exc}") from None
            if data:
                return bytes(data)

    def discard_input(self) -> None:
        """Drop bytes already received but not read (stale replies before a retry)."""
        port = self._require()
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise Disconnected(f"{self.url}: link lost: {exc}") from None

    def _require(self) -> serial.SerialBase:
        if self._port is None:
            raise LinkError(self._open_error or f"{self.url}: the link is not open")
        return self._port
