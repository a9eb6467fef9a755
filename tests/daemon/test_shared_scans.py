"""Several targets on one scanner (`scan_of`): one scan a cycle, kept and measured for each
target in its own region; the configuration's errors."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import func, select

from crackwatch.daemon.config import Config, ConfigError, TargetConfig, load_config
from crackwatch.daemon.pipeline import Processing, run_cycle, sha256_of, share_kept_scan
from crackwatch.daemon.region import parse_region
from crackwatch.daemon.scheduler import Daemon
from crackwatch.daemon.store import Store
from crackwatch.daemon.store.history import history
from crackwatch.daemon.store.models import Cycle, Measurement, ScanRecord, Target
from crackwatch.drivers.errors import StoreError
from crackwatch.sim.backend import SimScanner
from crackwatch.sim.truth import truth_at

LEADER = """
[[target]]
name = "panel-a"
backend = "sim"
interval_s = 60
max_cycle_s = 120
region = [-1, 0.5, -1, 0, 1.2, 1]
[target.scanner]
step_mrad = 3.0
"""


def test_a_target_on_another_targets_scans_takes_its_scanner_keys(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    sharer = '[[target]]\nname = "panel-b"\nscan_of = "panel-a"\nregion = [0, 0.5, -1, 1, 1.2, 1]\n'
    config.write_text(LEADER + sharer)
    loaded = load_config(config)
    leader, shared = loaded.targets
    assert shared.scan_of == "panel-a" and leader.scan_of is None
    assert (shared.backend, shared.interval_s, shared.max_cycle_s, shared.scanner) == (
        "sim",
        60.0,
        120.0,
        {"step_mrad": 3.0},
    )
    assert shared.region is not None and shared.region != leader.region
    assert loaded.sharers_of(leader) == (shared,) and loaded.sharers_of(shared) == ()


@pytest.mark.parametrize(
    ("sharer", "message"),
    [
        (
            'scan_of = "panel-a"\nbackend = "sim"',
            "target[1].backend: given by target 'panel-a' (scan_of), not here",
        ),
        (
            'scan_of = "panel-a"\ninterval_s = 5',
            "target[1].interval_s: given by target 'panel-a' (scan_of), not here",
        ),
        ('scan_of = "nowhere"', "target[1].scan_of: 'nowhere': no target of that name"),
        ('scan_of = "panel-b"', "target[1].scan_of: 'panel-b': its own name"),
        ("scan_of = 3", "target[1].scan_of: must be a target's name, got int 3"),
    ],
)
def test_a_bad_scan_of_names_the_target_and_key(tmp_path: Path, sharer: str, message: str) -> None:
    config = tmp_path / "c.toml"
    config.write_text(LEADER + f'[[target]]\nname = "panel-b"\n{sharer}\n')
    with pytest.raises(ConfigError) as err:
        load_config(config)
    assert str(err.value) == f"{config}: {message}"


def test_a_chain_of_scan_of_is_refused(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text(
        LEADER
        + '[[target]]\nname = "panel-b"\nscan_of = "panel-a"\n'
        + '[[target]]\nname = "panel-c"\nscan_of = "panel-b"\n'
    )
    with pytest.raises(ConfigError, match=r"target\[2\]\.scan_of: 'panel-b' takes its own scans"):
        load_config(config)


class CountingScanner(SimScanner):
    scans = 0

    def scan(self):  # type: ignore[no-untyped-def]
        CountingScanner.scans += 1
        return super().scan()


@pytest.mark.slow
def test_two_regions_of_one_scanner_are_measured_on_one_scan_a_cycle(
    tmp_path: Path, store: Store, scene
) -> None:
    first, second = truth_at(scene, scene.epoch).grooves  # in the scanner's frame
    middle_x = (first.centerline_m[:, 0].max() + second.centerline_m[:, 0].min()) / 2
    left = parse_region(f"-1,0.5,-1,{middle_x},1.2,1")
    right = parse_region(f"{middle_x},0.5,-1,1,1.2,1")
    config = Config(
        targets=(
            TargetConfig("panel-a", "sim", interval_s=0.5, region=left),
            TargetConfig("panel-b", "sim", interval_s=0.5, region=right, scan_of="panel-a"),
        )
    )
    CountingScanner.scans = 0
    daemon = Daemon(
        config,
        tmp_path,
        store,
        scanner_factory=lambda t: CountingScanner(scene=scene, step_mrad=3.0),
        max_cycles=2,
    )
    daemon.run()
    assert CountingScanner.scans == 2
    assert daemon.cycles == {"panel-a": 2, "panel-b": 2}
    for target in ("panel-a", "panel-b"):
        assert [r.break_label for r in history(store, target=target)] == ["B1", "B1"], target
    files = [sorted((tmp_path / "scans" / t).glob("*.ptx")) for t in ("panel-a", "panel-b")]
    assert [f.name for f in files[0]] == [f.name for f in files[1]] and len(files[0]) == 2
    # One file on disk for both targets: a hard link, not a second copy.
    assert all(a.samefile(b) for a, b in zip(*files, strict=True))
    with store.session() as s:
        lines = s.execute(
            select(Target.name, Measurement.centerline)
            .join(ScanRecord, ScanRecord.target_id == Target.id)
            .join(Measurement, Measurement.scan_id == ScanRecord.id)
        ).all()
        scans = dict(
            s.execute(
                select(Target.name, func.count(ScanRecord.id))
                .join(ScanRecord, ScanRecord.target_id == Target.id)
                .group_by(Target.name)
            ).all()
        )
        states = s.scalars(select(Cycle.state)).all()
    assert scans == {"panel-a": 2, "panel-b": 2}
    # Each target measured its own groove, in its own region.
    assert len(lines) == 4
    for name, line in lines:
        on_left = line[:, 0] < middle_x
        assert on_left.all() if name == "panel-a" else not on_left.any(), name
    assert states == ["recorded"] * 4


def test_a_shared_scan_is_linked_or_copied_and_never_written_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    kept = tmp_path / "scans" / "panel-a" / "20261221T100000.000000Z.ptx"
    kept.parent.mkdir(parents=True)
    kept.write_text("a scan\n")
    digest = sha256_of(kept)
    linked = share_kept_scan(kept, digest, tmp_path, "panel-b")
    assert linked.samefile(kept) and linked.parent.name == "panel-b"
    assert share_kept_scan(kept, digest, tmp_path, "panel-b") == linked  # given again: kept

    def no_links(*_: object) -> None:
        raise OSError(1, "Operation not permitted")

    monkeypatch.setattr("os.link", no_links)
    copied = share_kept_scan(kept, digest, tmp_path, "panel-c")
    assert not copied.samefile(kept) and copied.read_text() == "a scan\n"
    other = tmp_path / "scans" / "panel-d" / kept.name
    other.parent.mkdir()
    other.write_text("another scan\n")
    with pytest.raises(StoreError, match="already holds a different scan of target 'panel-d'"):
        share_kept_scan(kept, digest, tmp_path, "panel-d")
    assert other.read_text() == "another scan\n"
    assert not list(tmp_path.glob("scans/*/.*.tmp"))


@pytest.mark.slow
def test_a_scan_kept_for_its_owner_alone_before_a_stop_is_shared_at_start(
    tmp_path: Path, store: Store, scene
) -> None:
    """A kill between the owner's keep and its sharer's leaves the scan with the owner only:
    the next start shares it, records it for the sharer and measures it in its region."""
    first, second = truth_at(scene, scene.epoch).grooves
    middle_x = (first.centerline_m[:, 0].max() + second.centerline_m[:, 0].min()) / 2
    owner = TargetConfig(
        "panel-a", "sim", interval_s=3600, region=parse_region(f"-1,0.5,-1,{middle_x},1.2,1")
    )
    sharer = TargetConfig(
        "panel-b", "sim", interval_s=3600, scan_of="panel-a",
        region=parse_region(f"{middle_x},0.5,-1,1,1.2,1"),
    )  # fmt: skip
    with SimScanner(scene=scene, step_mrad=3.0) as scanner:
        run_cycle(store, tmp_path, "panel-a", scanner, Processing(view=owner.view()))
    assert not (tmp_path / "scans" / "panel-b").exists()

    daemon = Daemon(Config(targets=(owner, sharer)), tmp_path, store, max_cycles=1)
    daemon.start()
    daemon.stop()
    daemon.wait()
    (kept,) = (tmp_path / "scans" / "panel-a").glob("*.ptx")
    shared = tmp_path / "scans" / "panel-b" / kept.name
    assert shared.samefile(kept)
    rows = history(store, target="panel-b")
    assert [r.break_label for r in rows] == ["B1"]
    with store.session() as s:
        line = s.scalars(
            select(Measurement.centerline)
            .join(ScanRecord, ScanRecord.id == Measurement.scan_id)
            .join(Target, Target.id == ScanRecord.target_id)
            .where(Target.name == "panel-b")
        ).one()
    assert (line[:, 0] > middle_x).all(), "measured in the sharer's own region"
    # Started again, nothing more is shared: the sharer holds the owner's latest scan.
    again = Daemon(Config(targets=(owner, sharer)), tmp_path, store, max_cycles=1)
    again.start()
    again.stop()
    again.wait()
    assert [r.break_label for r in history(store, target="panel-b")] == ["B1"]
