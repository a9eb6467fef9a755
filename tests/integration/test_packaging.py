"""The wheel installs only under `crackwatch.`: nothing generic at the top of site-packages."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from locations import ROOT


@pytest.mark.slow
def test_wheel_holds_only_the_crackwatch_namespace(tmp_path: Path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("crackwatch-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"crackwatch"}
    for package in ("daemon", "drivers", "sim", "daemon/measure", "daemon/store"):
        assert f"crackwatch/{package}/__init__.py" in names
    assert "crackwatch/sim/scenes/default.toml" in names
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert (
        "crackwatch = crackwatch.daemon.cli:main"
        in zipfile.ZipFile(wheel).read(entry_points).decode()
    )
