"""What every scan file reader shares: the cloud-as-one-row scan, the file's time, and
optional libraries looked up when a file needs them.

Readers only; nothing here reads a format.
"""

from __future__ import annotations

import datetime as dt
import importlib
from pathlib import Path
from types import ModuleType

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import ScanFormatError
from crackwatch.drivers.scan import Scan, ScanSettings


def file_time(path: Path) -> dt.datetime:
    """The file's modification time, UTC: the scan time of a format that stores none."""
    return dt.datetime.fromtimestamp(path.stat().st_mtime, dt.UTC)


def cloud_scan(
    xyz: FloatArray,
    intensity: FloatArray | None,
    time: dt.datetime,
    kind: str,
    pose: FloatArray | None = None,
    *,
    position_known: bool = True,
) -> Scan:
    """An unorganized cloud as a one-row scan (intensity 0 where the file has none).

    `position_known` is False for a format that stores no scanner position."""
    n = len(xyz)
    return Scan(
        xyz=np.asarray(xyz, dtype=np.float64).reshape(1, n, 3),
        intensity=(np.zeros(n) if intensity is None else intensity).reshape(1, n),
        valid=np.ones((1, n), dtype=bool),
        pose=np.eye(4) if pose is None else pose,
        time=time,
        settings=ScanSettings(scanner=kind),
        position_known=position_known,
    )


def has_module(module: str) -> bool:
    """Whether the optional library `module` can be imported here."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def optional_module(module: str, path: Path) -> ModuleType:
    """The optional library `module`, or a ScanFormatError for `path` saying how to get it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ScanFormatError(
            path, f"reading this format needs the optional package {module!r}: pip install {module}"
        ) from None
