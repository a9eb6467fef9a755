"""The second opinion: scans and truth from tlsgen, an independent generator, for bench_robust.

tlsgen (its README: the team's shared validation folder) is not ours and is not copied
here: its path is an argument, and it is loaded from there as a module. Each scan goes
through its PTX text and crackwatch's own PTX reader, as a user's file would; its truth
is converted to the scorer's format (`benchmarks/scoring.py`): each crack's `centerline`
(scanner frame, on the face) with its `width_profile_mm` and `depth_profile_mm` in metres.
A series day d is scanned at the start time plus d days (PTX carries no time).

It is a check, never a tuning target: nothing here feeds a measurement constant.
"""

from __future__ import annotations

import datetime as dt
import importlib.util
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from crackwatch.drivers.errors import InputError
from crackwatch.drivers.ptx import read_ptx_scans
from crackwatch.drivers.scan import Scan

START = dt.datetime(2026, 12, 1, tzinfo=dt.UTC)


def load_tlsgen(path: str | Path) -> ModuleType:
    """tlsgen.py as a module, from where it is."""
    path = Path(path)
    if not path.is_file():
        raise InputError(
            f"{path}: tlsgen.py not found; pass --tlsgen PATH (the independent generator "
            "lives outside this repository, e.g. in the shared validation folder)"
        )
    spec = importlib.util.spec_from_file_location("tlsgen", path)
    if spec is None or spec.loader is None:
        raise InputError(f"{path}: cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("tlsgen", module)
    spec.loader.exec_module(module)
    return module


def truth_for_score(truth: dict[str, Any]) -> dict[str, Any]:
    """tlsgen's truth as the scorer's (`grooves` with profiles in metres)."""
    cracks = truth.get("cracks")
    if not isinstance(cracks, list):
        raise InputError("tlsgen truth has no 'cracks' list")
    grooves = []
    for c in cracks:
        grooves.append(
            {
                "index": c["id"],
                "centerline_m": np.asarray(c["centerline"], dtype=np.float64),
                "width_profile_m": np.asarray(c["width_profile_mm"], dtype=np.float64) * 1e-3,
                "depth_profile_m": np.asarray(c["depth_profile_mm"], dtype=np.float64) * 1e-3,
                "width_m": float(c["width_median_mm"]) * 1e-3,
                "depth_m": float(c["depth_median_mm"]) * 1e-3,
                "growth_mm_per_day": float(c.get("growth_mm_per_day", 0.0)),
            }
        )
    return {"grooves": grooves}


def footprint_mm(truth: dict[str, Any]) -> float:
    """tlsgen's beam diameter at the panel's range: d0 + divergence x range."""
    options = truth["options"]
    return float(options["beam_d0_mm"]) + float(options["beam_div_mrad"]) * float(
        truth["panel"]["range_m"]
    )


def tlsgen_scan(module: ModuleType, **options: Any) -> tuple[Scan, dict[str, Any]]:
    """One tlsgen scan read back by crackwatch's PTX reader, with its raw truth."""
    result = module.simulate(**options)
    with tempfile.TemporaryDirectory(prefix="bench-robust-tlsgen-") as tmp:
        path = Path(tmp) / "scan.ptx"
        path.write_text(result.ptx_text, encoding="ascii")
        scan = read_ptx_scans(path)[0]
    day = float(options.get("day", 0.0))
    return replace(scan, time=START + dt.timedelta(days=day)), result.truth
