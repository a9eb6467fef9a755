"""The "hds7000" scanner backend: a whole scan from the instrument, complete or an error.

`HDS7000Scanner` strings the instrument's commands into the `Scanner` interface and
adds what a long unattended link needs: reconnecting after a dropped or dead link,
waiting (with backoff) while the instrument is busy, and a transfer that survives lost,
garbled and cut-off point blocks by asking again for exactly the missing ones, across a
reconnect if need be. A scan whose blocks cannot all be had raises `IncompleteScan`; the
reassembled scan is checked against the instrument's whole-scan CRC before it is
returned. Importing this module registers the backend as "hds7000".

Not here: the bytes on the wire (protocol.py), the command set (instrument.py).
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.errors import (
    DeviceBusy,
    DeviceError,
    IncompleteScan,
    InputError,
    LinkError,
    ProtocolError,
    ScannerError,
    ScannerTimeout,
)
from crackwatch.drivers.hds7000.instrument import Instrument, LinkPolicy, LinkStats
from crackwatch.drivers.hds7000.protocol import BEAM_DTYPE, ScanHeader
from crackwatch.drivers.hds7000.transport import Transport
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import Scanner, register_backend, settings_factory

log = logging.getLogger(__name__)
T = TypeVar("T")
# Faults the link can recover from by resending or reconnecting; a DeviceError is the
# instrument's own verdict and is passed up at once.
_TRANSIENT = (ScannerTimeout, ProtocolError, LinkError)
_SETTINGS = {"step_mrad", "window_rad"}


@dataclass(frozen=True)
class HDS7000Settings:
    """The hds7000 backend's options (the configuration's keys), checked when made.

    Attributes:
        port: a device such as /dev/ttyUSB0 or a URL: socket://host:port, rfc2217://,
            hds7000sim://.
        timeout_s: the wait for each reply or block.
        retries: resends of a command, and reconnects of the link.
        backoff_s: the first pause, doubled each retry.
        step_mrad: the angular step sent on connect (None keeps the instrument's).
        scan_timeout_s: the longest wait for a busy instrument or a scan in progress.
        baudrate: serial devices only.
    """

    port: str
    timeout_s: float = 5.0
    retries: int = 3
    backoff_s: float = 0.2
    step_mrad: float | None = None
    scan_timeout_s: float = 900.0
    baudrate: int = 115200

    def __post_init__(self) -> None:
        for name, value in (("timeout_s", self.timeout_s), ("scan_timeout_s", self.scan_timeout_s)):
            _check_positive(name, value)
        _check_positive("backoff_s", self.backoff_s, zero_ok=True)
        retries = self.retries
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise InputError(f"hds7000: retries must be a whole number >= 0, got {retries!r}")
        if self.step_mrad is not None:
            _check_positive("step_mrad", self.step_mrad)


class HDS7000Scanner(Scanner):
    """The HDS 7000 (or its virtual instrument) over a pyserial URL (`HDS7000Settings`)."""

    def __init__(self, settings: HDS7000Settings) -> None:
        self.policy = LinkPolicy(
            timeout_s=settings.timeout_s, retries=settings.retries, backoff_s=settings.backoff_s
        )
        self.scan_timeout_s = settings.scan_timeout_s
        self.step_mrad = settings.step_mrad
        self.transport = Transport(settings.port, baudrate=settings.baudrate)
        self.instrument = Instrument(self.transport, self.policy)
        self.reconnects = 0
        self._identity: str | None = None

    @property
    def stats(self) -> LinkStats:
        return self.instrument.stats

    # ------------------------------------------------------------------ interface

    def connect(self) -> None:
        if self._identity is not None and self.transport.is_open:
            return
        self._identity = self._with_link("connect", self._hello)

    def identify(self) -> str:
        self.connect()
        assert self._identity is not None
        return self._identity

    def status(self) -> dict[str, Any]:
        self.connect()
        return self._with_link("status", self.instrument.status)

    def configure(self, **settings: Any) -> None:
        unknown = set(settings) - _SETTINGS
        if unknown:
            raise InputError(f"hds7000: unknown setting(s) {', '.join(sorted(unknown))}")
        if "step_mrad" in settings:
            _check_positive("step_mrad", settings["step_mrad"])
            self.step_mrad = settings["step_mrad"]
        self.connect()
        self._with_link("configure", lambda: self.instrument.configure(settings))

    def scan(self) -> Scan:
        self.connect()
        scan_id = self._start_scan()
        header = self._await_header(scan_id)
        records = self._transfer(header)
        scan = _assemble(header, records)
        try:
            self._with_link("release", lambda: self.instrument.release(scan_id))
        except ScannerError as exc:  # the scan is already complete and checked
            log.warning("hds7000: scan %d received, but DONE failed: %s", scan_id, exc)
        return scan

    def close(self) -> None:
        self.transport.close()
        self._identity = None

    # ------------------------------------------------------------------ steps

    def _hello(self) -> str:
        self.transport.open()
        identity = self.instrument.identify()
        if self.step_mrad is not None:
            self.instrument.configure({"step_mrad": self.step_mrad})
        return identity

    def _start_scan(self) -> int:
        deadline = time.monotonic() + self.scan_timeout_s
        attempt = 0
        while True:
            try:
                return self._with_link("SCAN", self.instrument.start_scan)
            except DeviceBusy:
                attempt += 1
                if not self._wait_busy(deadline, attempt):
                    raise DeviceBusy(
                        f"hds7000: instrument still busy after {self.scan_timeout_s} s; "
                        "no scan started"
                    ) from None

    def _await_header(self, scan_id: int) -> ScanHeader:
        deadline = time.monotonic() + self.scan_timeout_s
        attempt = 0
        while True:
            header = self._with_link("HDR", lambda: self.instrument.scan_header(scan_id))
            if header is not None:
                return header
            attempt += 1
            if not self._wait_busy(deadline, attempt):
                raise ScannerTimeout(
                    f"hds7000: scan {scan_id} not finished within {self.scan_timeout_s} s"
                )

    def _wait_busy(self, deadline: float, attempt: int) -> bool:
        """Sleep before the next poll of a busy instrument; False once past `deadline`."""
        # The backoff grows, but a poll at least every few timeouts keeps the wait short.
        pause = min(self.policy.pause_s(attempt), 4 * self.policy.timeout_s)
        if time.monotonic() + pause > deadline:
            return False
        time.sleep(pause)
        return True

    def _transfer(self, header: ScanHeader) -> dict[int, npt.NDArray[np.void]]:
        """Every block of the scan, asking again for the missing ones until none is left."""
        blocks: dict[int, npt.NDArray[np.void]] = {}
        failures = 0
        while len(blocks) < header.blocks:
            missing = [i for i in range(header.blocks) if i not in blocks]
            before = len(blocks)
            try:
                for block in self.instrument.stream(header, missing):
                    blocks.setdefault(block.index, block.records)
            except DeviceError as exc:
                raise IncompleteScan(
                    f"hds7000: scan {header.scan_id} interrupted after {len(blocks)} of "
                    f"{header.blocks} blocks and the instrument cannot resend it: {exc}"
                ) from exc
            except _TRANSIENT as exc:
                self.stats.faults.append(f"DATA: {exc}")
                if len(blocks) > before:  # the stream broke off: ask for the rest
                    continue
                failures += 1
                if failures > self.policy.retries:
                    raise IncompleteScan(
                        f"hds7000: scan {header.scan_id} interrupted after {len(blocks)} "
                        f"of {header.blocks} blocks; {failures} attempts to resume "
                        f"failed, last: {exc}"
                    ) from exc
                self._recover(failures, exc)
                try:  # is the instrument back? (bridges an outage of many commands)
                    self._with_link("resume", self.instrument.status)
                except ScannerError as lost:
                    raise IncompleteScan(
                        f"hds7000: scan {header.scan_id} interrupted after {len(blocks)} "
                        f"of {header.blocks} blocks; the link did not come back: {lost}"
                    ) from lost
                continue
            if len(blocks) == before:  # a whole stream of garbled blocks
                failures += 1
                if failures > self.policy.retries:
                    raise IncompleteScan(
                        f"hds7000: scan {header.scan_id}: no good block in {failures} "
                        f"requests ({len(blocks)} of {header.blocks} received)"
                    )
            else:
                failures = 0
        return blocks

    # ------------------------------------------------------------------ link

    def _with_link(self, what: str, operation: Callable[[], T]) -> T:
        """Run `operation`; on a transient fault reconnect and run it again, `retries` times."""
        for attempt in range(1, self.policy.retries + 1):
            try:
                return operation()
            except _TRANSIENT as exc:
                log.info("hds7000: %s failed (%s); reconnecting", what, exc)
                self._recover(attempt, exc)
        return operation()

    def _recover(self, attempt: int, cause: ScannerError) -> None:
        """Pause, then reopen the link (a dead port or socket only comes back this way)."""
        time.sleep(self.policy.pause_s(attempt))
        self.reconnects += 1
        self.instrument.forget_input()
        try:
            self.transport.reopen()
        except LinkError as exc:
            # the next attempt fails fast on the closed link and says why
            log.info("hds7000: reconnect failed after %s: %s", cause, exc)


def _assemble(header: ScanHeader, blocks: dict[int, npt.NDArray[np.void]]) -> Scan:
    """The scan from its blocks, checked against the header's CRC and for sane beams."""
    # joined as bytes: np.concatenate would convert the big-endian fields to native order
    data = b"".join(blocks[i].tobytes() for i in range(header.blocks))
    records = np.frombuffer(data, dtype=BEAM_DTYPE)
    if zlib.crc32(data) != header.crc32:
        raise ProtocolError(
            f"hds7000: scan {header.scan_id}: reassembled beams fail the scan CRC; "
            "the transfer is corrupt"
        )
    shape = (header.rows, header.columns)
    valid = records["valid"].astype(bool).reshape(shape)
    xyz = np.stack([records["x"], records["y"], records["z"]], axis=-1).astype(np.float64)
    xyz = xyz.reshape(*shape, 3)
    intensity = records["intensity"].astype(np.float64).reshape(shape)
    if not (np.isfinite(xyz[valid]).all() and np.isfinite(intensity[valid]).all()):
        raise ProtocolError(f"hds7000: scan {header.scan_id}: a valid beam has no finite value")
    xyz[~valid] = np.nan
    return Scan(
        xyz=xyz,
        intensity=intensity,
        valid=valid,
        pose=header.pose,
        time=header.time,
        settings=header.settings,
        scanner_position=header.scanner_position,
    )


def _check_positive(name: str, value: Any, zero_ok: bool = False) -> None:
    ok = (
        not isinstance(value, bool)
        and isinstance(value, int | float)
        and math.isfinite(value)
        and (value >= 0 if zero_ok else value > 0)
    )
    if not ok:
        raise InputError(f"hds7000: {name} must be a positive number, got {value!r}")


register_backend("hds7000", settings_factory(HDS7000Settings, HDS7000Scanner))
