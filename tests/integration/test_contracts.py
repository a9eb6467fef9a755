"""The public contracts in docs/ (JSON Schemas) hold for what the commands really write,
and they are strict enough to reject a result that breaks them."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
from locations import ROOT

from crackwatch.daemon.cli import main

jsonschema = pytest.importorskip("jsonschema")

DOCS = ROOT / "docs"


def schema(name: str) -> dict[str, Any]:
    document = json.loads((DOCS / name).read_text())
    jsonschema.Draft202012Validator.check_schema(document)
    return document


def errors(document: Any, name: str) -> list[str]:
    validator = jsonschema.Draft202012Validator(schema(name))
    return [e.message for e in validator.iter_errors(document)]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def analyze_result(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("contract")
    ptx, result = folder / "s.ptx", folder / "r.json"
    assert main(["sim", "scan", "--step-mrad", "7", "--out", str(ptx)]) == 0
    assert main(["analyze", str(ptx), "--output", str(result)]) == 0
    return json.loads(result.read_text())


def test_the_analyze_result_meets_its_schema(analyze_result: dict[str, Any]):
    assert analyze_result["breaks"], "the default scene has breaks to validate"
    assert errors(analyze_result, "result.schema.json") == []


@pytest.mark.parametrize(
    "breakage",
    [
        lambda r: r.pop("mesh"),
        lambda r: r["breaks"][0]["width_mm"].pop("median"),
        lambda r: r["breaks"][0].update(centerline=[[0.0, 1.0]]),
        lambda r: r["breaks"][0].update(id="crack-1"),
        lambda r: r["breaks"][0].update(depth_mm="5 mm"),
    ],
    ids=["no mesh", "no median width", "2-d centreline", "bad id", "depth as text"],
)
def test_the_result_schema_rejects_a_broken_result(analyze_result: dict[str, Any], breakage):
    broken = copy.deepcopy(analyze_result)
    breakage(broken)
    assert errors(broken, "result.schema.json")


@pytest.mark.slow
def test_history_json_meets_its_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    state = str(tmp_path / "state")
    run(capsys, "demo", "--state-dir", state, "--cycles", "2", "--interval-s", "1",
        "--step-mrad", "7")  # fmt: skip
    records = json.loads(run(capsys, "history", "--state-dir", state, "--format", "json"))
    assert len(records) >= 4
    assert errors(records, "history.schema.json") == []
    renamed = [dict(records[0]), *records[1:]]
    renamed[0]["width"] = renamed[0].pop("width_mm")
    assert errors(renamed, "history.schema.json")
