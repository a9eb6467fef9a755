"""A database URL instead of the state directory's SQLite, and its password kept out of sight.

The URL comes from --database-url, $CRACKWATCH_DATABASE_URL or the
configuration's database_url, in that order; the raw scans stay in the state
directory. The password never reaches an error, a log line or `status`.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from crackwatch.daemon.cli import main
from crackwatch.daemon.config import ConfigError, load_config
from crackwatch.daemon.paths import ENV_DATABASE_URL, resolve_database
from crackwatch.daemon.store import open_store, upgrade
from crackwatch.daemon.store.db import MASK, mask_password
from crackwatch.drivers.errors import StoreError

SECRET = "s3cr3t-Pa55"


def with_password(url: str) -> str:
    """The server's URL with a password (the test server trusts its socket, so any works)."""
    return url.replace("crackwatch@", f"crackwatch:{SECRET}@", 1)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_mask_password_in_any_text() -> None:
    text = f"cannot reach postgresql+psycopg://fleet:{SECRET}@db.example:5432/cw today"
    masked = mask_password(text)
    assert SECRET not in masked
    assert masked == f"cannot reach postgresql+psycopg://fleet:{MASK}@db.example:5432/cw today"
    # No password, nothing to mask; a path is left alone.
    assert mask_password("postgresql://fleet@db/cw") == "postgresql://fleet@db/cw"
    assert mask_password("/var/lib/crackwatch: full") == "/var/lib/crackwatch: full"


def test_errors_opening_a_url_never_show_its_password(tmp_path: Path) -> None:
    unreachable = f"postgresql+psycopg://fleet:{SECRET}@/cw?host={tmp_path}/nothing-here"
    with pytest.raises(StoreError) as info:
        open_store(unreachable)
    assert SECRET not in str(info.value) and MASK in str(info.value)
    assert SECRET not in repr(info.value.__cause__)
    with pytest.raises(StoreError, match="not a database URL") as info:
        open_store(f"postgresql+psycopg://fleet:{SECRET}@db:notaport/cw")
    assert SECRET not in str(info.value)
    with pytest.raises(StoreError, match="cannot open the database") as info:
        open_store(f"nosuchdb://fleet:{SECRET}@db/cw")
    assert SECRET not in str(info.value)


def test_resolution_order(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(ENV_DATABASE_URL, raising=False)
    assert resolve_database(None, None, tmp_path) == tmp_path
    assert resolve_database(None, "postgresql://c/x", tmp_path) == "postgresql://c/x"
    monkeypatch.setenv(ENV_DATABASE_URL, "postgresql://e/x")
    assert resolve_database(None, "postgresql://c/x", tmp_path) == "postgresql://e/x"
    assert resolve_database("postgresql://a/x", "postgresql://c/x", tmp_path) == (
        "postgresql://a/x"
    )


def _config(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(f'{extra}\n[[target]]\nname = "site/panel"\nbackend = "sim"\ninterval_s = 60\n')
    return path


def test_configuration_database_url(tmp_path: Path) -> None:
    url = f"postgresql+psycopg://fleet:{SECRET}@db/cw"
    assert load_config(_config(tmp_path, f'database_url = "{url}"')).database_url == url
    assert load_config(_config(tmp_path, "")).database_url is None
    with pytest.raises(ConfigError, match="database_url") as info:
        load_config(_config(tmp_path, f'database_url = "fleet:{SECRET}@db"'))
    assert "is not a URL" in str(info.value)


def test_bad_target_names_are_refused(tmp_path: Path) -> None:
    for name in ("../etc", "site//panel", "/abs", "site/.", "a b"):
        path = tmp_path / "c.toml"
        path.write_text(f'[[target]]\nname = "{name}"\nbackend = "sim"\ninterval_s = 60\n')
        with pytest.raises(ConfigError, match=r"target\[0\].name: .* is not a target name"):
            load_config(path)


def test_commands_on_a_url_mask_its_password(
    pg_database, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog
) -> None:
    url = with_password(pg_database())
    state = str(tmp_path / "state")
    caplog.set_level(logging.DEBUG)
    # Before `db upgrade`, a shared database is only checked, never migrated.
    code, out, err = run(capsys, "status", "--state-dir", state, "--database-url", url)
    assert code == 2 and "crackwatch db upgrade" in err
    code, out, err = run(capsys, "db", "upgrade", "--state-dir", state, "--database-url", url)
    assert code == 0, err
    code, out, err = run(capsys, "status", "--state-dir", state, "--database-url", url)
    assert code == 0, err
    assert f"crackwatch:{MASK}@" in out and "no targets yet" in out
    code, out, err = run(capsys, "history", "--state-dir", state, "--database-url", url)
    assert code == 0, err
    everything = out + err + caplog.text
    assert SECRET not in everything
    # Nothing went to the state directory's SQLite.
    assert not (tmp_path / "state" / "crackwatch.sqlite").exists()


def test_environment_url(
    pg_database, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    url = with_password(pg_database())
    upgrade(open_store(url))
    monkeypatch.setenv(ENV_DATABASE_URL, url)
    code, out, err = run(capsys, "status", "--state-dir", str(tmp_path))
    assert code == 0, err
    assert "database postgresql+psycopg://crackwatch:***@" in out
    assert SECRET not in out + err
