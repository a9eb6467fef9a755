"""The error hierarchy of crackwatch: one root, a few subclasses callers act on.

Every error the product raises on purpose derives from `CrackwatchError`, so the
command line can turn any of them into one clear line and a non-zero exit.
The root lives here, in the lowest layer, because `drivers` imports nothing else.
"""

from __future__ import annotations

from pathlib import Path


class CrackwatchError(Exception):
    """Root of every error crackwatch raises on purpose."""


class InputError(CrackwatchError):
    """Bad input from a user: arguments, point clouds, configuration values."""


class ScanFormatError(InputError):
    """A scan file that cannot be read; names the file and, where known, the line."""

    def __init__(self, path: str | Path, problem: str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {problem}")


class ScannerError(CrackwatchError):
    """The scanner (or its link) failed; the daemon retries these."""


class ScannerTimeout(ScannerError):
    """The scanner did not answer in time."""


class NoNewScan(ScannerTimeout):
    """The scanner has nothing new to give (a watch folder with no new complete file).

    The daemon counts such a cycle as idle, not failed, and does not retry it.
    """


class LinkError(ScannerError):
    """The link to the scanner cannot be opened or used (port, cable, socket)."""


class Disconnected(LinkError):
    """The link dropped while in use and could not be brought back."""


class ProtocolError(ScannerError):
    """Bytes or replies that make no sense: bad framing, checksum, or an unexpected answer."""


class DeviceError(ScannerError):
    """The instrument itself reports an error; `code` is its error number, if any."""

    def __init__(self, message: str, code: int | None = None) -> None:
        self.code = code
        super().__init__(message)


class DeviceBusy(DeviceError):
    """The instrument stayed busy for longer than the driver was willing to wait."""


class IncompleteScan(ScannerError):
    """A scan whose transfer was interrupted and could not be resumed; never half-returned."""


class GeometryError(CrackwatchError):
    """A point cloud that the geometry cannot work with (too few points, planar...)."""


class StoreError(CrackwatchError):
    """The state directory or the database cannot be used."""
