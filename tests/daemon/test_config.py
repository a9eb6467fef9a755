"""Configuration: a good file loads; each bad one names its key and problem."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from locations import ROOT

from crackwatch.daemon.cli import main
from crackwatch.daemon.config import ConfigError, load_config

GOOD = """
log_level = "DEBUG"
[[target]]
name = "panel-a"
backend = "sim"
interval_s = 60
alpha = 0.01
[target.scanner]
step_mrad = 3.0
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_a_good_configuration_loads(tmp_path):
    config = load_config(write(tmp_path, GOOD))
    (t,) = config.targets
    assert (t.name, t.backend, t.interval_s, t.alpha) == ("panel-a", "sim", 60.0, 0.01)
    assert t.max_cycle_s == 3600.0, "the default"
    text = GOOD.replace("interval_s = 60", "interval_s = 60\nmax_cycle_s = 900")
    assert load_config(write(tmp_path, text)).targets[0].max_cycle_s == 900.0
    assert t.scanner == {"step_mrad": 3.0} and config.log_level == "DEBUG"


@pytest.mark.parametrize(
    ("text", "key", "problem"),
    [
        ("colour = 1\n" + GOOD, "colour", "unknown key"),
        (GOOD + "colour = 1\n", "target[0].scanner.colour", "not an option of backend 'sim'"),
        (GOOD.replace('backend = "sim"', 'backend = "laser"'), "target[0].backend",
         "unknown scanner backend"),
        (GOOD.replace("interval_s = 60", 'interval_s = "often"'), "target[0].interval_s",
         "must be a number"),
        (GOOD.replace("interval_s = 60", "interval_s = -5"), "target[0].interval_s", "positive"),
        (GOOD.replace("interval_s = 60", "interval_s = 60\nmax_cycle_s = 0"),
         "target[0].max_cycle_s", "positive"),
        (GOOD.replace("interval_s = 60", 'interval_s = 60\nmax_cycle_s = "1h"'),
         "target[0].max_cycle_s", "must be a number"),
        (GOOD.replace('backend = "sim"\n', ""), "target[0].backend", "missing"),
        (GOOD.replace("alpha = 0.01", 'alpha = "big"'), "target[0].alpha", '"auto"'),
        (GOOD.replace('log_level = "DEBUG"', 'log_level = "LOUD"'), "log_level", "one of"),
        ('log_level = "INFO"\n', "target", "at least one"),
        (GOOD + GOOD.replace('log_level = "DEBUG"', ""), "target.name", "used twice"),
        ("[[target]\n", "syntax", ""),
        (GOOD.replace('backend = "sim"', 'backend = "hds7000"').replace("step_mrad = 3.0", ""),
         "target[0].scanner.port", "missing: backend 'hds7000' needs it"),
        (GOOD.replace('backend = "sim"', 'backend = "folder"').replace(
            "step_mrad = 3.0", 'folder = "/nonexistent/scans"'),
         "target[0].scanner.folder", "not a readable folder"),
        (GOOD.replace("step_mrad = 3.0", "step_mrad = -3.0"), "target[0].scanner", "step"),
    ],
)  # fmt: skip
def test_bad_configurations_name_key_and_problem(tmp_path, text, key, problem):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.key == key and problem in str(err.value) and str(path) in str(err.value)


def test_config_check_command(tmp_path, capsys):
    assert main(["config", "check", str(write(tmp_path, GOOD))]) == 0
    assert "1 target" in capsys.readouterr().out
    assert main(["config", "check", str(write(tmp_path, "bogus = 1\n"))]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "bogus: unknown key" in err
    assert main(["config", "check", str(tmp_path / "none.toml")]) == 2


def test_the_shipped_example_configuration_is_valid():
    example = ROOT / "deploy" / "crackwatch.toml"
    config = load_config(example)
    assert config.targets[0].name == "beam-north"
    # Every [health] key the example sets is the one the daemon runs on.
    shown = tomllib.loads(example.read_text())["health"]
    assert shown and all(getattr(config.health, key) == value for key, value in shown.items())
