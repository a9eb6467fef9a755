"""The folder backend: only complete files are taken, each exactly once, and every file
ends in processed/ (once its scan is kept) or rejected/ (with the reason), never lost."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from crackwatch.drivers.errors import InputError, ScanFormatError, ScannerTimeout
from crackwatch.drivers.folder import ERROR_SUFFIX, NEXT_SUFFIX, FolderScanner, FolderSettings
from crackwatch.drivers.ptx import write_ptx
from crackwatch.drivers.scan import Scan
from crackwatch.drivers.scanner import backend_options, make_scanner

OLD_S = 3600.0  # an age that counts as stable for any stable_s used here


def scan_of(value: float) -> Scan:
    xyz = np.full((2, 3, 3), value)
    return Scan(xyz, np.full((2, 3), 0.5), np.ones((2, 3), dtype=bool))


def age(path: Path, seconds: float = OLD_S) -> Path:
    then = time.time() - seconds
    os.utime(path, (then, then))
    return path


def put_ptx(folder: Path, name: str, *values: float, seconds: float = OLD_S) -> Path:
    path = folder / name
    write_ptx(path, [scan_of(v) for v in values])
    return age(path, seconds)


def take(scanner: FolderScanner) -> Scan:
    """One scan, acknowledged as kept, as the daemon does."""
    scan = scanner.scan()
    scanner.acknowledge(scan)
    return scan


def test_takes_stable_files_oldest_first_and_moves_them(tmp_path: Path) -> None:
    put_ptx(tmp_path, "b.ptx", 2.0, seconds=OLD_S)
    put_ptx(tmp_path, "a.ptx", 1.0, seconds=OLD_S + 10)
    with FolderScanner(FolderSettings(tmp_path, stable_s=5)) as scanner:
        first, second = take(scanner), take(scanner)
        with pytest.raises(ScannerTimeout, match="no complete scan file"):
            scanner.scan()
    assert first.xyz[0, 0, 0] == 1.0 and second.xyz[0, 0, 0] == 2.0
    assert sorted(p.name for p in (tmp_path / "processed").iterdir()) == ["a.ptx", "b.ptx"]
    assert not list(tmp_path.glob("*.ptx"))


def test_a_file_still_being_written_is_left_alone(tmp_path: Path) -> None:
    fresh = put_ptx(tmp_path, "fresh.ptx", 1.0, seconds=0.0)
    (tmp_path / "upload.ptx.part").write_text("half")
    scanner = FolderScanner(FolderSettings(tmp_path, stable_s=60))
    with pytest.raises(ScannerTimeout):
        scanner.scan()
    assert fresh.exists() and (tmp_path / "upload.ptx.part").exists()
    age(fresh, 61)
    assert scanner.scan().xyz[0, 0, 0] == 1.0


def test_marker_mode_takes_only_marked_files_and_removes_the_marker(tmp_path: Path) -> None:
    put_ptx(tmp_path, "unmarked.ptx", 1.0)
    put_ptx(tmp_path, "marked.ptx", 2.0, seconds=0.0)  # fresh, but the marker says done
    (tmp_path / "marked.ptx.done").touch()
    scanner = FolderScanner(FolderSettings(tmp_path, marker=".done", stable_s=60))
    assert take(scanner).xyz[0, 0, 0] == 2.0
    with pytest.raises(ScannerTimeout):
        scanner.scan()
    assert not (tmp_path / "marked.ptx.done").exists()
    assert (tmp_path / "unmarked.ptx").exists()


def test_malformed_file_is_rejected_with_its_reason_and_the_next_is_read(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2 3\n1 2 oops\n")
    age(bad, OLD_S + 10)
    put_ptx(tmp_path, "good.ptx", 3.0)
    scanner = FolderScanner(FolderSettings(tmp_path, stable_s=1))
    with pytest.raises(ScanFormatError, match=r"bad\.xyz:2: not a number") as caught:
        scanner.scan()
    assert caught.value.line == 2
    reason = (tmp_path / "rejected" / f"bad.xyz{ERROR_SUFFIX}").read_text()
    assert "bad.xyz:2" in reason
    assert (tmp_path / "rejected" / "bad.xyz").read_text() == "1 2 3\n1 2 oops\n"
    assert scanner.scan().xyz[0, 0, 0] == 3.0


def test_multi_scan_file_gives_each_scan_once_across_backend_objects(tmp_path: Path) -> None:
    put_ptx(tmp_path, "three.ptx", 1.0, 2.0, 3.0)
    got = []
    for _ in range(3):  # the daemon makes a new backend each cycle
        with make_scanner("folder", folder=str(tmp_path), stable_s=1.0) as scanner:
            got.append(take(scanner))
    assert [s.xyz[0, 0, 0] for s in got] == [1.0, 2.0, 3.0]
    # The store knows a scan by its time: the file's scans are a microsecond apart.
    assert [(s.time - got[0].time).microseconds for s in got] == [0, 1, 2]
    assert (tmp_path / "processed" / "three.ptx").exists()
    assert not (tmp_path / f"three.ptx{NEXT_SUFFIX}").exists()
    with pytest.raises(ScannerTimeout):
        FolderScanner(FolderSettings(tmp_path, stable_s=1)).scan()


def test_same_name_twice_is_kept_twice(tmp_path: Path) -> None:
    scanner = FolderScanner(FolderSettings(tmp_path, stable_s=1))
    put_ptx(tmp_path, "scan.ptx", 1.0)
    take(scanner)
    put_ptx(tmp_path, "scan.ptx", 2.0)
    assert take(scanner).xyz[0, 0, 0] == 2.0
    processed = sorted(p.name for p in (tmp_path / "processed").iterdir())
    assert processed == ["scan-1.ptx", "scan.ptx"]


def test_other_files_are_ignored_and_options_are_checked(tmp_path: Path) -> None:
    (tmp_path / "notes.doc").write_text("not a scan")
    age(tmp_path / "notes.doc")
    with pytest.raises(ScannerTimeout):
        FolderScanner(FolderSettings(tmp_path, stable_s=1)).scan()
    assert (tmp_path / "notes.doc").exists()
    assert {"folder", "processed", "rejected", "stable_s", "marker"} <= backend_options("folder")
    with pytest.raises(InputError, match="does not exist"):
        FolderScanner(FolderSettings(tmp_path / "missing")).connect()
    with pytest.raises(InputError, match="marker"):
        FolderScanner(FolderSettings(tmp_path, marker="done"))
    with pytest.raises(InputError, match="stable_s"):
        FolderScanner(FolderSettings(tmp_path, stable_s=-1))


def test_custom_processed_and_rejected_folders(tmp_path: Path) -> None:
    watch = tmp_path / "in"
    watch.mkdir()
    put_ptx(watch, "one.ptx", 1.0)
    scanner = FolderScanner(FolderSettings(watch, tmp_path / "done", tmp_path / "bad", stable_s=1))
    take(scanner)
    assert (tmp_path / "done" / "one.ptx").exists() and (tmp_path / "bad").is_dir()
    assert scanner.status() == {"ready": True, "waiting": 0}


def test_a_scan_not_acknowledged_is_given_again_and_its_file_stays(tmp_path: Path) -> None:
    """A crash after scan() but before the daemon kept the scan: nothing is lost."""
    put_ptx(tmp_path, "two.ptx", 1.0, 2.0)
    first = FolderScanner(FolderSettings(tmp_path, stable_s=1)).scan()
    again = FolderScanner(FolderSettings(tmp_path, stable_s=1))  # the restarted daemon's backend
    repeat = again.scan()
    assert repeat.xyz[0, 0, 0] == first.xyz[0, 0, 0] == 1.0 and repeat.time == first.time
    assert (tmp_path / "two.ptx").exists() and not (tmp_path / "processed" / "two.ptx").exists()
    with pytest.raises(InputError, match="did not give last"):
        again.acknowledge(first)
    again.acknowledge(repeat)
    last = again.scan()
    assert last.xyz[0, 0, 0] == 2.0
    assert (tmp_path / "two.ptx").exists(), "the file stays until its last scan is kept"
    again.acknowledge(last)
    assert (tmp_path / "processed" / "two.ptx").exists() and not (tmp_path / "two.ptx").exists()
