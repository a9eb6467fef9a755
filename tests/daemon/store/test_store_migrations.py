"""Schema migrations on SQLite files and PostgreSQL: the first release's data upgrades with it.

Also: migrations on a shared database run once, under a lock, and nothing but
`upgrade` migrates it.
"""

from __future__ import annotations

import datetime as dt
import json
import sqlite3
import threading
from pathlib import Path

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, select, text

from crackwatch.daemon.measure.breaks import MeasuredBreak
from crackwatch.daemon.store import (
    DB_FILENAME,
    KeptScan,
    current_revision,
    head_revision,
    history,
    open_store,
    record_measurements,
    record_scan,
    scans_to_process,
    upgrade,
)
from crackwatch.daemon.store.db import Store
from crackwatch.daemon.store.migrate import downgrade, require_current
from crackwatch.daemon.store.models import (
    Base,
    Break,
    Measurement,
    Reconstruction,
    Scanner,
    ScanRecord,
)
from crackwatch.drivers.errors import StoreError

EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
FIT_SUMS = ("t", "tt", "w", "ww", "tw", "ss", "tss", "tts")

# The DDL that `Base.metadata.create_all` of the first release (git 0ae30ce,
# before migrations) wrote, frozen here so the test keeps checking that
# upgrade path whatever the models become.
FIRST_SCHEMA = """
CREATE TABLE targets (
	id INTEGER NOT NULL,
	name VARCHAR(200) NOT NULL,
	PRIMARY KEY (id),
	UNIQUE (name)
);
CREATE TABLE scans (
	id INTEGER NOT NULL,
	target_id INTEGER NOT NULL,
	time DATETIME NOT NULL,
	path VARCHAR(1024) NOT NULL,
	sha256 VARCHAR(64) NOT NULL,
	n_points INTEGER NOT NULL,
	step_rad FLOAT,
	status VARCHAR(16) NOT NULL,
	error TEXT,
	alpha FLOAT,
	created_at DATETIME NOT NULL,
	PRIMARY KEY (id),
	CONSTRAINT uq_scans_target_time UNIQUE (target_id, time),
	CONSTRAINT ck_scans_status CHECK (status IN ('kept', 'processed', 'failed')),
	FOREIGN KEY(target_id) REFERENCES targets (id)
);
CREATE INDEX ix_scans_status_time ON scans (status, time);
CREATE TABLE breaks (
	id INTEGER NOT NULL,
	target_id INTEGER NOT NULL,
	number INTEGER NOT NULL,
	label VARCHAR(16) NOT NULL,
	first_seen DATETIME NOT NULL,
	last_seen DATETIME NOT NULL,
	PRIMARY KEY (id),
	CONSTRAINT uq_breaks_target_label UNIQUE (target_id, label),
	CONSTRAINT uq_breaks_target_number UNIQUE (target_id, number),
	FOREIGN KEY(target_id) REFERENCES targets (id)
);
CREATE TABLE measurements (
	id INTEGER NOT NULL,
	break_id INTEGER NOT NULL,
	scan_id INTEGER NOT NULL,
	width_median_m FLOAT NOT NULL,
	width_mean_m FLOAT NOT NULL,
	width_max_m FLOAT NOT NULL,
	width_sigma_m FLOAT NOT NULL,
	length_m FLOAT NOT NULL,
	depth_m FLOAT NOT NULL,
	n_points INTEGER NOT NULL,
	centerline JSON NOT NULL,
	width_profile_m JSON NOT NULL,
	PRIMARY KEY (id),
	CONSTRAINT uq_measurements_break_scan UNIQUE (break_id, scan_id),
	FOREIGN KEY(break_id) REFERENCES breaks (id),
	FOREIGN KEY(scan_id) REFERENCES scans (id)
);
CREATE INDEX ix_measurements_scan ON measurements (scan_id);
"""


def line(y_m: float) -> list[list[float]]:
    return [[x, y_m, 0.0] for x in np.linspace(0.0, 0.2, 11).tolist()]


def first_release_database(state: Path) -> None:
    """A database as the first release left it: 3 scans (one failed, one kept), 2 breaks."""
    state.mkdir(parents=True)
    conn = sqlite3.connect(state / DB_FILENAME)
    conn.executescript(FIRST_SCHEMA)
    day = "2026-12-1{} 10:00:00.000000"
    with conn:
        conn.execute("INSERT INTO targets VALUES (1, 'panel-a')")
        conn.executemany(
            "INSERT INTO scans SELECT ?1, 1, ?2, ?3, ?4, 1000, 0.007, ?5, ?6, ?7, ?2",
            [
                (1, day.format(2), "scans/1.ptx", "a" * 64, "processed", None, 0.011),
                (2, day.format(3), "scans/2.ptx", "b" * 64, "processed", None, 0.012),
                (3, day.format(4), "scans/3.ptx", "c" * 64, "failed", "GeometryError: x", None),
                (4, day.format(5), "scans/4.ptx", "d" * 64, "kept", None, None),
            ],
        )
        conn.executemany(
            "INSERT INTO breaks VALUES (?, 1, ?, ?, ?, ?)",
            [
                (1, 1, "B1", day.format(2), day.format(3)),
                (2, 2, "B2", day.format(3), day.format(3)),
            ],
        )
        conn.executemany(
            "INSERT INTO measurements VALUES (?, ?, ?, ?, ?, ?, 1e-4, 0.2, 0.004, 300, ?, ?)",
            [
                (1, 1, 1, 0.0020, 0.0020, 0.0024, json.dumps(line(0.0)), "[0.002]"),
                (2, 1, 2, 0.0021, 0.0021, 0.0025, json.dumps(line(0.001)), "[0.0021]"),
                (3, 2, 2, 0.0030, 0.0030, 0.0031, json.dumps(line(0.1)), "[0.003]"),
            ],
        )
    conn.close()


def first_release_store(database: str | Path) -> Store:
    """The first release's database (first_release_database) on either backend, opened.

    On PostgreSQL, the first release's schema is revision 0001's, and the same rows
    go in through SQL.
    """
    if isinstance(database, Path):
        first_release_database(database)
        return open_store(database)
    store = open_store(database)
    assert upgrade(store, "0001") == "0001"
    with store.engine.begin() as conn:
        conn.execute(text("DELETE FROM alembic_version"))
        conn.execute(text("DROP TABLE alembic_version"))
        day = [dt.datetime(2026, 12, d, 10, tzinfo=dt.UTC) for d in range(12, 16)]
        conn.execute(text("INSERT INTO targets VALUES (1, 'panel-a')"))
        conn.execute(
            text(
                "INSERT INTO scans VALUES (:id, 1, :t, :path, :sha, 1000, 0.007, :status, "
                ":error, :alpha, :t)"
            ),
            [
                {"id": 1, "t": day[0], "path": "scans/1.ptx", "sha": "a" * 64,
                 "status": "processed", "error": None, "alpha": 0.011},
                {"id": 2, "t": day[1], "path": "scans/2.ptx", "sha": "b" * 64,
                 "status": "processed", "error": None, "alpha": 0.012},
                {"id": 3, "t": day[2], "path": "scans/3.ptx", "sha": "c" * 64,
                 "status": "failed", "error": "GeometryError: x", "alpha": None},
                {"id": 4, "t": day[3], "path": "scans/4.ptx", "sha": "d" * 64,
                 "status": "kept", "error": None, "alpha": None},
            ],
        )  # fmt: skip
        conn.execute(
            text("INSERT INTO breaks VALUES (:id, 1, :n, :label, :first, :last)"),
            [
                {"id": 1, "n": 1, "label": "B1", "first": day[0], "last": day[1]},
                {"id": 2, "n": 2, "label": "B2", "first": day[1], "last": day[1]},
            ],
        )
        conn.execute(
            text(
                "INSERT INTO measurements VALUES (:id, :b, :s, :w, :w, :top, 1e-4, 0.2, 0.004, "
                "300, :line, :profile)"
            ),
            [
                {"id": 1, "b": 1, "s": 1, "w": 0.0020, "top": 0.0024,
                 "line": json.dumps(line(0.0)), "profile": "[0.002]"},
                {"id": 2, "b": 1, "s": 2, "w": 0.0021, "top": 0.0025,
                 "line": json.dumps(line(0.001)), "profile": "[0.0021]"},
                {"id": 3, "b": 2, "s": 2, "w": 0.0030, "top": 0.0031,
                 "line": json.dumps(line(0.1)), "profile": "[0.003]"},
            ],
        )  # fmt: skip
        # Rows given their ids leave the id sequences behind; the first release's own
        # inserts would have moved them.
        for table in ("targets", "scans", "breaks", "measurements"):
            conn.execute(
                text(
                    f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), "
                    f"(SELECT max(id) FROM {table}))"
                )
            )
    return store


def _columns(store: Store, table: str) -> set[str]:
    with store.engine.connect() as conn:
        return {c["name"] for c in inspect(conn).get_columns(table)}


def crack(y_m: float) -> MeasuredBreak:
    c = np.array(line(y_m))
    return MeasuredBreak(c, np.full(len(c), 0.0022), 1e-4, 0.2, 0.004, 300)


def measurement_figures(store) -> list[tuple]:
    with store.session() as s:
        return s.execute(
            text(
                "SELECT break_id, scan_id, width_median_m, width_sigma_m, length_m, depth_m "
                "FROM measurements ORDER BY id"
            )
        ).all()


def fit_sums(store) -> dict[str, tuple]:
    """Each break's fit sums, by label, as revision 0004 keeps them."""
    columns = ", ".join(f"fit_{n}" for n in ("origin_day", "n", *FIT_SUMS))
    with store.session() as s:
        return {r[0]: tuple(r[1:]) for r in s.execute(text(f"SELECT label, {columns} FROM breaks"))}


def test_fit_sums_of_0004_go_and_come_back(tmp_path: Path) -> None:
    # 0004 filled the running fit sums from the history; 0007 drops them (the rate is a
    # robust fit now) and going back to 0004 computes them again.
    state = tmp_path / "state"
    first_release_database(state)
    store = open_store(state)
    assert upgrade(store, "0004") == "0004"
    sums = fit_sums(store)
    first_day = (dt.datetime(2026, 12, 12, 10, tzinfo=dt.UTC) - EPOCH).total_seconds() / 86400
    t, w, ss = np.array([0.0, 1.0]), np.array([2.0, 2.1]), np.full(2, 0.01)
    expected = (first_day, 2, t.sum(), t @ t, w.sum(), w @ w, t @ w, ss.sum(), t @ ss, (t * t) @ ss)
    assert sums["B1"] == pytest.approx(expected)
    assert sums["B2"][1] == 1
    upgrade(store)
    with store.session() as s:
        columns = {r[1] for r in s.execute(text("PRAGMA table_info(breaks)"))}
    assert not {c for c in columns if c.startswith("fit_")}
    assert downgrade(store, "0004") == "0004"
    again = fit_sums(store)
    assert again.keys() == sums.keys()
    for label, values in sums.items():
        assert again[label] == pytest.approx(values)
    store.close()


def test_downgrade_refuses_to_drop_a_second_method(tmp_path: Path) -> None:
    state = tmp_path / "state"
    first_release_database(state)
    store = open_store(state)
    upgrade(store)
    with store.session(write=True) as s:
        s.execute(text("UPDATE measurements SET method = '2' WHERE id = 3"))
    with pytest.raises(StoreError, match="methods 1, 2"):
        downgrade(store, "0004")
    assert current_revision(store) == head_revision()
    store.close()


def schema_diff(store) -> list:
    """What the database lacks or has beyond the models (an index the models make on
    one backend only, info "dialect", is not expected on the others)."""
    with store.engine.connect() as conn:
        dialect = conn.dialect.name

        def include(obj, name, kind, reflected, compare_to) -> bool:  # type: ignore[no-untyped-def]
            return reflected or obj.info.get("dialect", dialect) == dialect

        context = MigrationContext.configure(conn, opts={"include_object": include})
        return compare_metadata(context, Base.metadata)


def test_first_release_database_upgrades_with_its_data(tmp_path: Path) -> None:
    state = tmp_path / "state"
    first_release_database(state)
    store = open_store(state)
    before = measurement_figures(store)
    assert current_revision(store) is None
    assert upgrade(store) == head_revision() == current_revision(store)
    assert schema_diff(store) == []

    # Every record is still there, and answers the same, as made by the first method.
    assert measurement_figures(store) == before
    records = [r.to_json() for r in history(store)]
    assert [r["width_mm"] for r in records] == [2.0, 2.1, 3.0]
    assert {r["method"] for r in records} == {"1"}
    assert {r["change_mm"] for r in records} == {None}
    assert scans_to_process(store) == [(4, "panel-a", "scans/4.ptx")]
    with store.session() as s:
        scans = {r.id: r for r in s.scalars(select(ScanRecord))}
        assert scans[3].status == "failed" and scans[3].error == "GeometryError: x"
        assert scans[1].time == dt.datetime(2026, 12, 12, 10, tzinfo=dt.UTC)
        assert scans[1].settings is None
        # The alpha moved from the scans to their reconstructions.
        recon = {r.scan_id: r.alpha_m for r in s.scalars(select(Reconstruction))}
        assert recon == {1: 0.011, 2: 0.012}
        # Each break got its latest centreline (B1: scan 2's, not scan 1's).
        breaks = {b.label: b for b in s.scalars(select(Break))}
        np.testing.assert_allclose(breaks["B1"].centerline, line(0.001), rtol=0, atol=5e-7)
        assert breaks["B1"].width_m == 0.0021
        assert {b.status for b in breaks.values()} == {"active"}
        # Centrelines and profiles were packed (12 bytes a point), values kept to 1 um.
        stored = {m.id: m for m in s.scalars(select(Measurement))}
        for m_id, y_m in ((1, 0.0), (2, 0.001), (3, 0.1)):
            np.testing.assert_allclose(stored[m_id].centerline, line(y_m), rtol=0, atol=5e-7)
        np.testing.assert_allclose(stored[2].width_profile_m, [0.0021], rtol=0, atol=5e-8)
        kinds = s.execute(
            text("SELECT typeof(centerline), length(centerline) FROM measurements")
        ).all()
        assert set(kinds) == {("blob", 11 * 12)}
        assert {m.method for m in stored.values()} == {"1"}
        assert {m.cross_section for m in stored.values()} == {None}
        # Constraints survive the table copies of batch mode.
        fk = s.execute(text("PRAGMA foreign_key_list(measurements)")).fetchall()
        assert {row[2] for row in fk} == {"breaks", "scans", "measurements"}
    with pytest.raises(StoreError, match="CHECK constraint"), store.session(write=True) as s:
        s.execute(text("UPDATE scans SET status = 'lost' WHERE id = 1"))

    # The daemon carries on where the first release stopped: labels continue.
    when = dt.datetime(2026, 12, 16, 10, tzinfo=dt.UTC)
    settings = {"quality": "high"}
    scan = record_scan(
        store,
        KeptScan(
            "panel-a", when, "s5.ptx", "e" * 64, 1000, 0.007, scanner="sim", settings=settings
        ),
    )
    assert record_measurements(store, scan, [crack(0.1), crack(0.0015), crack(0.3)]) == [
        "B2",
        "B1",
        "B3",
    ]
    with store.session() as s:
        recorded = s.get(ScanRecord, scan)
        assert recorded.settings == settings
        assert s.get(Scanner, recorded.scanner_id).name == "sim"
    assert upgrade(store) == head_revision()  # again: nothing to do
    store.close()


def test_revisions_from_empty_build_the_models_schema(new_database) -> None:
    store = open_store(new_database())
    assert upgrade(store, "0001") == "0001"
    assert "alpha" in _columns(store, "scans")
    assert upgrade(store) == head_revision()
    assert schema_diff(store) == []
    # A fresh database takes the create_all shortcut; it must be the same schema.
    fresh = open_store(new_database())
    upgrade(fresh)
    assert current_revision(fresh) == head_revision()
    assert schema_diff(fresh) == []
    store.close()
    fresh.close()


def test_unknown_databases_are_refused(new_database) -> None:
    newer = open_store(new_database())
    upgrade(newer)
    with newer.session(write=True) as s:
        s.execute(text("UPDATE alembic_version SET version_num = '9999'"))
    with pytest.raises(StoreError, match="9999"):
        upgrade(newer)
    with pytest.raises(StoreError, match="9999 is not one this crackwatch knows"):
        require_current(newer)
    newer.close()

    store = open_store(new_database())
    with store.connection(write=True) as conn:
        conn.execute(text("CREATE TABLE photos (id INTEGER)"))
    with pytest.raises(StoreError, match="not a crackwatch database"):
        upgrade(store)
    # Nothing was changed (the upgrade is one transaction).
    with store.engine.connect() as conn:
        assert set(inspect(conn).get_table_names()) == {"photos"}
    store.close()


def test_require_current_says_what_to_run_and_migrates_nothing(new_database) -> None:
    store = open_store(new_database())
    with pytest.raises(StoreError, match=r"no crackwatch schema.*crackwatch db upgrade"):
        require_current(store)
    assert upgrade(store, "0003") == "0003"
    with pytest.raises(StoreError, match=rf"revision 0003, older than .*{head_revision()}"):
        require_current(store)
    assert current_revision(store) == "0003"
    upgrade(store)
    require_current(store)
    store.close()


def test_concurrent_upgrades_migrate_once(new_database) -> None:
    # Four processes' worth of upgrades at once: the lock makes one migrate and the
    # others find the schema current; none fails, and the data is converted once.
    database = new_database()
    first = first_release_store(database)
    first.close()
    stores = [open_store(database) for _ in range(4)]
    results: list[str | BaseException] = []
    barrier = threading.Barrier(len(stores))

    def run(store: Store) -> None:
        barrier.wait()
        try:
            results.append(upgrade(store))
        except BaseException as exc:  # reported by the test thread
            results.append(exc)

    threads = [threading.Thread(target=run, args=(s,)) for s in stores]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [head_revision()] * 4
    assert [r["width_mm"] for r in (x.to_json() for x in history(stores[0]))] == [2.0, 2.1, 3.0]
    with stores[0].session() as s:
        # Each revision ran once: the first method's rows, as many as there were.
        per_break = s.execute(
            text("SELECT break_id, count(*), min(method) FROM measurements GROUP BY break_id")
        ).all()
        assert sorted((n, m) for _, n, m in per_break) == [(1, "1"), (2, "1")]
    for store in stores:
        store.close()


def test_packing_revision_converts_both_ways(database: str | Path) -> None:
    # At 0003 the centrelines are JSON; 0004 packs them and fills the fit sums from
    # the history; going back to 0003 gives the JSON again, and 0004 the same rows.
    store = first_release_store(database)
    assert upgrade(store, "0003") == "0003"

    def rows() -> list[tuple]:
        with store.session() as s:
            return s.execute(
                text("SELECT id, centerline, width_profile_m FROM measurements ORDER BY id")
            ).all()

    def parsed(value: object) -> object:
        # SQLite gives the JSON text; PostgreSQL's driver parses its json columns.
        return json.loads(value) if isinstance(value, str) else value

    as_json = rows()
    assert parsed(as_json[1][1]) == line(0.001)
    assert [round(r[2] * 1e3, 3) for r in measurement_figures(store)] == [2.0, 2.1, 3.0]
    upgrade(store)
    packed = rows()
    assert all(isinstance(r[1], bytes) and len(r[1]) == 11 * 12 for r in packed)
    assert [len(r[2]) for r in packed] == [4, 4, 4]

    assert downgrade(store, "0003") == "0003"
    back = rows()
    assert [parsed(r[1]) for r in back] == [parsed(r[1]) for r in as_json]
    assert [parsed(r[2]) for r in back] == [parsed(r[2]) for r in as_json]
    assert not {c for c in _columns(store, "breaks") if c.startswith("fit_")}

    upgrade(store)
    assert rows() == packed
    assert schema_diff(store) == []
    # Labels continue after the upgrade, on either backend.
    scan = record_scan(
        store,
        KeptScan(
            "panel-a", dt.datetime(2026, 12, 16, 10, tzinfo=dt.UTC), "s5.ptx", "e" * 64, 1, None
        ),
    )
    assert record_measurements(store, scan, [crack(0.1), crack(0.0015), crack(0.3)]) == [
        "B2",
        "B1",
        "B3",
    ]
    store.close()
