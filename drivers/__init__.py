"""The scanner layer: the scan data type, the Scanner interface, file formats.

This package imports neither `crackwatch.daemon` nor `crackwatch.sim`.
"""

from __future__ import annotations

from crackwatch.drivers.errors import (
    CrackwatchError,
    ScanFormatError,
    ScannerError,
    ScannerTimeout,
)
from crackwatch.drivers.scan import Scan, ScanSettings

__all__ = [
    "CrackwatchError",
    "Scan",
    "ScanFormatError",
    "ScanSettings",
    "ScannerError",
    "ScannerTimeout",
]
