"""What each `crackwatch` subcommand does, over the Python API (`cli.py` parses the
arguments and turns errors into one line; this module never parses a command line).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import sys
from pathlib import Path

from crackwatch.daemon import report
from crackwatch.daemon.paths import (
    resolve_database,
    resolve_state_dir,
)
from crackwatch.drivers.atomic import atomic_write, atomic_write_text
from crackwatch.drivers.errors import InputError


def parse_time(text: str) -> dt.datetime:
    try:
        value = dt.datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not an ISO 8601 time: {text!r} (e.g. 2026-12-12T10:00:00Z)"
        ) from None
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def _open(
    args: argparse.Namespace,
    configured_dir: Path | None = None,
    configured_url: str | None = None,
):
    """The state directory and the store, opened but not migrated."""
    from crackwatch.daemon.store import open_store

    state_dir = resolve_state_dir(args.state_dir, configured_dir)
    return state_dir, open_store(resolve_database(args.database_url, configured_url, state_dir))


def _store(args: argparse.Namespace):
    """The store for a command that reads or edits it.

    A state directory's SQLite is brought up to date on open, as it always
    was; a shared database is only checked: migrating it is `db upgrade`'s.
    """
    from crackwatch.daemon.store.migrate import require_current, upgrade

    state_dir, store = _open(args)
    if store.shared:
        require_current(store)
    else:
        upgrade(store)
    return state_dir, store


def cmd_demo(args: argparse.Namespace) -> int:
    from crackwatch.daemon.demo import DAY_S, demo_state_dir, run_demo

    run_demo(
        demo_state_dir(args.state_dir),
        cycles=args.cycles,
        interval_s=args.interval_s,
        step_mrad=args.step_mrad,
        scan_interval_s=args.scan_interval_days * DAY_S,
    )
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from crackwatch.daemon.config import load_config
    from crackwatch.daemon.scheduler import Daemon
    from crackwatch.daemon.store.migrate import upgrade

    config = load_config(args.config)
    if not args.log_level:
        logging.getLogger().setLevel(config.log_level)
    state_dir, store = _open(args, config.state_dir, config.database_url)
    # A starting daemon may migrate: under the schema lock, so once for the fleet.
    upgrade(store)
    Daemon(
        config,
        state_dir,
        store,
        max_cycles=args.cycles,
        reloader=lambda: load_config(args.config),
    ).run()
    return 0


def cmd_config_check(args: argparse.Namespace) -> int:
    from crackwatch.daemon.config import load_config

    config = load_config(args.file)
    print(f"{args.file}: ok, {len(config.targets)} target(s)")
    return 0


def cmd_scan(args: argparse.Namespace) -> int:
    from crackwatch.drivers.ptx import write_ptx
    from crackwatch.drivers.scanner import make_scanner

    try:
        options = json.loads(args.options) if args.options else {}
    except json.JSONDecodeError as exc:
        raise InputError(f"--options: not JSON ({exc.msg} at column {exc.colno})") from None
    if not isinstance(options, dict):
        raise InputError("--options must be a JSON object")
    with make_scanner(args.backend, **options) as scanner:
        scan = scanner.scan()
        write_ptx(args.out, scan)
        scanner.acknowledge(scan)
    print(f"{args.out}: {len(scan.points)} points, {scan.shape[0]}x{scan.shape[1]} grid")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from crackwatch.daemon.frame import ScanView
    from crackwatch.daemon.pipeline import analyze
    from crackwatch.daemon.region import parse_region
    from crackwatch.drivers.formats import read_scan

    region = None if args.region is None else parse_region(args.region)
    scans = read_scan(args.scan)
    if len(scans) > 1 and args.index is None:
        raise InputError(
            f"{args.scan}: holds {len(scans)} scans{_stations(scans)}; choose one with --index"
        )
    index = args.index or 0
    if not 0 <= index < len(scans):
        raise InputError(f"{args.scan}: --index {index} out of range (0..{len(scans) - 1})")
    view = ScanView(scanner_position=args.scanner_position, source=str(args.scan), region=region)
    result = analyze(
        scans[index], args.alpha, workers=args.workers, dask_address=args.dask, view=view
    )
    if args.mesh:
        import trimesh

        data = trimesh.exchange.ply.export_ply(result.mesh_in_file_frame(), encoding="binary")
        with atomic_write(args.mesh, binary=True) as f:
            f.write(data)
    if args.plot:
        from crackwatch.daemon.plot import plot_analysis

        plot_analysis(result, args.plot)
    doc = result.to_json(source=str(args.scan))
    atomic_write_text(args.output, json.dumps(doc, indent=1) + "\n")
    print(report.analysis_summary(doc))
    return 0


def _stations(scans: list) -> str:
    """What a LAS file split by point source id holds, for the --index error."""
    ids = [s.settings.scanner.partition(":")[2] for s in scans]
    if not all(s.settings.scanner.startswith("las:") for s in scans):
        return ""
    shown = f"{ids[0]}..{ids[-1]}" if len(ids) > 3 else ", ".join(ids)
    return (
        f", one per point source id {shown} (a cloud merged from several stations: each is "
        "measured from its own, given with --scanner-position)"
    )


def cmd_history(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.history import growth_rates, history

    _, store = _store(args)
    rows = history(
        store, target=args.target, break_label=args.break_id, since=args.since, until=args.until
    )
    if args.plot:
        from crackwatch.daemon.plot import plot_history

        plot_history(rows, args.plot)
    if args.format == "json":
        print(json.dumps([r.to_json() for r in rows], indent=1))
    elif args.format == "csv":
        sys.stdout.write(report.history_csv(rows))
    else:
        print(report.history_table(rows, growth_rates(rows)))
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.alerts import open_alerts
    from crackwatch.daemon.store.cycles import cycle_counts
    from crackwatch.daemon.store.status import status

    state_dir, store = _store(args)
    intervals = {}
    if args.config:
        from crackwatch.daemon.config import load_config

        intervals = {t.name: t.interval_s for t in load_config(args.config).targets}
    from crackwatch.daemon.idle import idle_tallies
    from crackwatch.daemon.store.health import overdue

    print(
        report.status_text(
            report.StatusReport(
                status(store),
                state_dir,
                open_alerts(store),
                intervals,
                cycle_counts(store),
                idle_tallies(state_dir),
                database=store.location if store.shared else None,
                late=overdue(store, intervals_s=intervals),
            )
        )
    )
    return 0


def cmd_export_history(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.history import history

    _, store = _store(args)
    rows = history(
        store, target=args.target, break_label=args.break_id, since=args.since, until=args.until
    )
    if not rows:
        raise InputError("export history: no measurements match (check --target, --break, dates)")
    if args.format == "json":
        text = json.dumps([r.to_json() for r in rows], indent=1) + "\n"
    else:
        text = report.history_csv(rows)
    atomic_write_text(args.out, text)
    print(f"{args.out}: {len(rows)} measurements ({args.format})")
    return 0


def cmd_export_geometry(args: argparse.Namespace) -> int:
    from crackwatch.daemon.export.formats import write_dxf, write_geojson
    from crackwatch.daemon.export.geometry import break_geometries, unrolled

    state_dir, store = _store(args)
    geometries = break_geometries(store, args.target)
    if not geometries:
        raise InputError("export geometry: the store holds no measured breaks")
    if args.format == "geojson":
        write_geojson(args.out, geometries)
        print(f"{args.out}: {len(geometries)} break centrelines (GeoJSON, scan frame, metres)")
        return 0
    targets = sorted({g.target for g in geometries})
    if args.target is None and len(targets) > 1:
        raise InputError(
            f"export geometry --format dxf draws one target: choose one with --target "
            f"({', '.join(targets)})"
        )
    flat = unrolled(store, state_dir, targets[0])
    write_dxf(args.out, flat, {g.label: g.width_mm for g in geometries})
    print(
        f"{args.out}: {len(flat.lines_mm)} breaks of {targets[0]} on its reference plane (DXF, mm)"
    )
    return 0


def cmd_export_report(args: argparse.Namespace) -> int:
    from crackwatch.daemon.export.htmlreport import html_report

    _, store = _store(args)
    page = html_report(store, target=args.target, since=args.since, until=args.until)
    atomic_write_text(args.out, page)
    print(f"{args.out}: report written (open it in a browser; it prints on A4)")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from crackwatch.daemon.web.security import check_bind, read_token
    from crackwatch.daemon.web.server import ServeOptions, serve

    token = read_token(args.token_file) if args.token_file else None
    check_bind(args.host, token)
    intervals = {}
    configured_dir, configured_url = None, None
    if args.config:
        from crackwatch.daemon.config import load_config

        config = load_config(args.config)
        intervals = {t.name: t.interval_s for t in config.targets}
        configured_dir, configured_url = config.state_dir, config.database_url
    state_dir = resolve_state_dir(args.state_dir, configured_dir)
    database = resolve_database(args.database_url, configured_url, state_dir)
    serve(ServeOptions(state_dir, args.host, args.port, token, intervals, database=database))
    return 0


def cmd_alerts(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.alerts import acknowledge_alert, open_alerts

    _, store = _store(args)
    if args.ack is not None:
        acknowledge_alert(store, args.ack)
        print(f"alert {args.ack} acknowledged")
        return 0
    alerts = open_alerts(store, target=args.target)
    if args.format == "json":
        print(json.dumps([a.to_json() for a in alerts], indent=1))
    else:
        print(report.alerts_text(alerts))
    return 0


def cmd_target_rebase(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.registrations import rebase

    _, store = _store(args)
    scan_id = rebase(store, args.target, args.scan)
    print(
        f"{args.target}: scan {scan_id} is the new reference scan; later scans register to "
        "it and its breaks keep their labels"
    )
    return 0


def cmd_reprocess(args: argparse.Namespace) -> int:
    from crackwatch.daemon.reprocess import reprocess

    since = None
    if args.since is not None:
        try:
            since = parse_time(args.since)
        except argparse.ArgumentTypeError as exc:
            raise InputError(f"--since: {exc}") from None
    views = None
    if args.config:
        from crackwatch.daemon.config import load_config

        views = {t.name: t.view() for t in load_config(args.config).targets}
    state_dir, store = _store(args)
    done = reprocess(
        store, state_dir, target=args.target, since=since, alpha=args.alpha, views=views
    )
    if not done:
        print("nothing to reprocess: the current method has measured every kept scan")
    for r in done:
        skipped = f", {r.skipped} failed again" if r.skipped else ""
        print(
            f"{r.target}: {r.scans} scans measured by method {r.method}, "
            f"{r.measurements} measurements{skipped}"
        )
    return 0


def cmd_db_upgrade(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.migrate import upgrade

    _, store = _open(args)
    revision = upgrade(store)
    print(f"{store.location}: database at revision {revision}")
    return 0


def cmd_db_downgrade(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store.migrate import downgrade

    _, store = _open(args)
    revision = downgrade(store, args.revision)
    print(f"{store.location}: database at revision {revision}")
    return 0


def cmd_db_copy(args: argparse.Namespace) -> int:
    from crackwatch.daemon.store import open_store
    from crackwatch.daemon.store.copy import copy_store
    from crackwatch.daemon.store.db import mask_password

    _, source = _store(args)
    destination = open_store(args.to)
    if not destination.shared:
        raise InputError(
            f"--to {mask_password(args.to)}: must be a database URL (postgresql+psycopg://...)"
        )
    report = copy_store(source, destination)
    for table, n in report.rows.items():
        print(f"{table}: {n} row(s) copied and verified")
    print(
        f"{source.location} -> {destination.location}: copied at revision {report.revision}; "
        f"point the daemon at it (database_url, or --database-url); the raw scans stay "
        f"in the state directory"
    )
    return 0


def cmd_sim_scan(args: argparse.Namespace) -> int:
    from crackwatch.sim.command import run_scan

    return run_scan(args)


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from crackwatch.sim.backend import SimScanner
    from crackwatch.sim.links import Listen, serve
    from crackwatch.sim.virtual import parse_faults

    serve(
        SimScanner(scene=args.scene, step_mrad=args.step_mrad, seed=args.seed),
        Listen(args.host, args.port, pty=args.pty),
        faults=parse_faults(",".join(args.fault)),
    )
    return 0
