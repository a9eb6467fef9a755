"""The "folder" scanner backend: scans that the vendor's software exports into a folder.

Each `scan()` takes the oldest complete scan file in the watch folder and reads it with
`crackwatch.drivers.formats.read_scan`. An unreadable file moves to `rejected/` at once,
with a `<name>.error.txt` beside it saying why. A read one moves to `processed/` only
when the daemon acknowledges that it has kept the scan (`acknowledge`): a scan not
acknowledged, because the process was killed or the scan could not be kept, is given
again by the next `scan()`. So a file is never silently dropped, and a scan is lost
neither by a crash nor by a full disk. A file is complete when its marker file exists
(`marker=".done"`: `scan.ptx.done` beside `scan.ptx`), or, without a marker, when it has
not been modified for `stable_s` seconds: a writer that still appends keeps touching its
modification time. Files whose name starts with `.` or ends with `.part`, `.tmp` or the
marker are never taken. A file holding several scans gives one per `scan()`; the next
index is kept in `<name>.crackwatch-next` beside it (so a new backend object, as the
daemon makes each cycle, carries on), and the file is moved once its last scan is
acknowledged. Formats give every scan of a file the file's time; since the store knows a
scan by its target and time, the scans of one such file are given times a microsecond
apart, in file order. Importing this module registers the backend as "folder".

Not here: reading the formats (formats.py), watching with inotify (a poll is enough at
the daemon's scan intervals of minutes).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

from crackwatch.drivers.atomic import atomic_write_text
from crackwatch.drivers.errors import InputError, NoNewScan, ScanFormatError
from crackwatch.drivers.formats import READERS, read_scan
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import Scanner, register_backend, settings_factory

log = logging.getLogger(__name__)
NEXT_SUFFIX = ".crackwatch-next"
ERROR_SUFFIX = ".error.txt"
_PARTIAL_SUFFIXES = (".part", ".tmp", ".crdownload", NEXT_SUFFIX)


@dataclasses.dataclass(frozen=True)
class FolderSettings:
    """The folder backend's options (the configuration's keys), checked when made.

    Attributes:
        folder: the watch folder.
        processed, rejected: where taken files go (None: subfolders of `folder`).
        stable_s: how long a file must stay unmodified before it is taken.
        marker: a suffix such as ".done": then only files with a marker are taken.
        timeout_s: how long `scan()` waits for a file; 0 looks once.
        poll_s: how often it looks meanwhile.
    """

    folder: str | os.PathLike[str]
    processed: str | os.PathLike[str] | None = None
    rejected: str | os.PathLike[str] | None = None
    stable_s: float = 10.0
    marker: str | None = None
    timeout_s: float = 0.0
    poll_s: float = 1.0

    def __post_init__(self) -> None:
        for name, value in (("stable_s", self.stable_s), ("timeout_s", self.timeout_s)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
                raise InputError(f"folder scanner: {name} must be a number >= 0, got {value!r}")
        poll_s, marker = self.poll_s, self.marker
        if isinstance(poll_s, bool) or not isinstance(poll_s, int | float) or not poll_s > 0:
            raise InputError(f"folder scanner: poll_s must be positive, got {poll_s!r}")
        if marker is not None and (not isinstance(marker, str) or not marker.startswith(".")):
            raise InputError(
                f"folder scanner: marker must be a suffix like '.done', got {marker!r}"
            )


class FolderScanner(Scanner):
    """Scan files from a watch folder (`FolderSettings` says which and how)."""

    def __init__(self, settings: FolderSettings) -> None:
        self.folder = Path(settings.folder)
        processed, rejected = settings.processed, settings.rejected
        self.processed = Path(processed) if processed is not None else self.folder / "processed"
        self.rejected = Path(rejected) if rejected is not None else self.folder / "rejected"
        self.stable_s = float(settings.stable_s)
        self.marker = settings.marker
        self.timeout_s = float(settings.timeout_s)
        self.poll_s = float(settings.poll_s)
        self._given: _Given | None = None

    def connect(self) -> None:
        if not self.folder.is_dir():
            raise InputError(f"folder scanner: watch folder {self.folder} does not exist")
        for target in (self.processed, self.rejected):
            try:
                target.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise InputError(f"folder scanner: cannot create {target}: {exc}") from None

    def identify(self) -> str:
        return f"watch folder {self.folder}"

    def status(self) -> dict[str, Any]:
        return {"ready": self.folder.is_dir(), "waiting": len(self.complete_files())}

    def scan(self) -> Scan:
        """The next scan from the folder; NoNewScan if none is complete in time;
        ScanFormatError (after moving the file to rejected/) for an unreadable file."""
        self.connect()
        deadline = time.monotonic() + self.timeout_s
        while True:
            files = self.complete_files()
            if files:
                return self._take(files[0])
            if time.monotonic() + self.poll_s > deadline:
                raise NoNewScan(
                    f"folder scanner: no complete scan file in {self.folder} "
                    f"(suffixes {', '.join(READERS)})"
                )
            time.sleep(self.poll_s)

    def complete_files(self) -> list[Path]:
        """The files ready to be taken, oldest first (then by name)."""
        now = time.time()
        ready: list[tuple[float, str, Path]] = []
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise InputError(f"folder scanner: cannot list {self.folder}: {exc}") from None
        names = {e.name for e in entries}
        for entry in entries:
            name = entry.name
            if name.startswith(".") or name.endswith(_PARTIAL_SUFFIXES):
                continue
            if Path(name).suffix.lower() not in READERS:
                continue
            try:
                if not entry.is_file():
                    continue
                mtime = entry.stat().st_mtime
            except OSError:  # gone since the listing: someone else's move
                continue
            if self.marker is not None:
                if name + self.marker not in names:
                    continue
            elif now - mtime < self.stable_s:
                continue
            ready.append((mtime, name, Path(entry.path)))
        return [path for _, _, path in sorted(ready)]

    def _take(self, path: Path) -> Scan:
        progress = path.with_name(path.name + NEXT_SUFFIX)
        try:
            scans = read_scan(path)
        except ScanFormatError as exc:
            self._reject(path, exc)
            raise
        index = _next_index(progress)
        if index >= len(scans):  # a stale note from a crash after the last scan
            index = 0
        scan = scans[index]
        if len({s.time for s in scans}) < len(scans):
            scan = dataclasses.replace(scan, time=scan.time + dt.timedelta(microseconds=index))
        log.info("folder scanner: scan %d of %d from %s", index + 1, len(scans), path.name)
        self._given = _Given(path, index, len(scans), scan)
        return scan

    def acknowledge(self, scan: Scan) -> None:
        """The daemon has kept `scan`: note the file's next scan, or move the file."""
        given = self._given
        if given is None or given.scan is not scan:
            raise InputError("folder scanner: acknowledge() of a scan it did not give last")
        progress = given.path.with_name(given.path.name + NEXT_SUFFIX)
        if given.index + 1 < given.count:
            atomic_write_text(progress, f"{given.index + 1}\n")
        else:
            self._move(given.path, self.processed)
            progress.unlink(missing_ok=True)
        self._given = None

    def _reject(self, path: Path, error: ScanFormatError) -> None:
        moved = self._move(path, self.rejected)
        atomic_write_text(moved.with_name(moved.name + ERROR_SUFFIX), f"{error}\n")
        path.with_name(path.name + NEXT_SUFFIX).unlink(missing_ok=True)
        log.warning("folder scanner: rejected %s: %s", path.name, error)

    def _move(self, path: Path, target_folder: Path) -> Path:
        """Move `path` (and its marker) into `target_folder` under a name not yet taken."""
        target = target_folder / path.name
        number = 1
        while target.exists():
            target = target_folder / f"{path.stem}-{number}{path.suffix}"
            number += 1
        try:
            shutil.move(path, target)
        except OSError as exc:
            raise InputError(f"folder scanner: cannot move {path} to {target}: {exc}") from None
        if self.marker is not None:
            path.with_name(path.name + self.marker).unlink(missing_ok=True)
        return target


@dataclasses.dataclass(frozen=True)
class _Given:
    """The scan `scan()` gave last: scan `index` of the `count` in the file at `path`."""

    path: Path
    index: int
    count: int
    scan: Scan


def _next_index(progress: Path) -> int:
    try:
        text = progress.read_text().strip()
    except FileNotFoundError:
        return 0
    return int(text) if text.isdigit() else 0


register_backend("folder", settings_factory(FolderSettings, FolderScanner))
