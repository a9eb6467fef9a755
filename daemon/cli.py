"""The `crackwatch` command line: a thin layer over the Python API.

Every subcommand has `--help`. Any CrackwatchError becomes one line on stderr
and exit status 2; an output file is written atomically or not at all.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from crackwatch.daemon import logs, report
from crackwatch.daemon.paths import (
    ENV_DATABASE_URL,
    ENV_STATE_DIR,
    resolve_database,
    resolve_state_dir,
)
from crackwatch.drivers.atomic import atomic_write, atomic_write_text
from crackwatch.drivers.errors import CrackwatchError, InputError

EXIT_ERROR = 2


def _parse_time(text: str) -> dt.datetime:
    try:
        value = dt.datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not an ISO 8601 time: {text!r} (e.g. 2026-12-12T10:00:00Z)"
        ) from None
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def _parse_alpha(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'alpha must be "auto" or metres, got {text!r}') from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"alpha must be positive, got {text!r}")
    return value


def _parse_position(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (three numbers, metres), got {text!r}")
    return values  # type: ignore[return-value]


def _add_state_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--state-dir",
        help=f"state directory (raw scans, and the SQLite database unless a URL is given); "
        f"default ${ENV_STATE_DIR} or ~/.local/share/crackwatch",
    )
    p.add_argument(
        "--database-url",
        metavar="URL",
        help=f"a database server instead of the state directory's SQLite, e.g. "
        f"postgresql+psycopg://user:password@host/crackwatch; default ${ENV_DATABASE_URL}",
    )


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

    print(
        report.status_text(
            status(store),
            state_dir,
            open_alerts(store),
            intervals,
            cycle_counts(store),
            idle_tallies(state_dir),
            database=store.location if store.shared else None,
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


def cmd_reprocess(args: argparse.Namespace) -> int:
    from crackwatch.daemon.reprocess import reprocess

    since = None
    if args.since is not None:
        try:
            since = _parse_time(args.since)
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
    from crackwatch.sim.virtual import parse_faults, serve

    serve(
        args.host,
        args.port,
        pty=args.pty,
        faults=parse_faults(",".join(args.fault)),
        scene=args.scene,
        step_mrad=args.step_mrad,
        seed=args.seed,
    )
    return 0


def _add_reprocess(sub: Any) -> None:
    """The `reprocess` subcommand on `sub` (the parser's subparsers)."""
    p = sub.add_parser(
        "reprocess",
        help="measure the kept scans again with the current method (rows added, never replaced)",
    )
    _add_state_dir(p)
    p.add_argument("--target", help="only this target")
    p.add_argument("--since", help="only scans from this UTC time on (ISO 8601)")
    p.add_argument("--alpha", type=_parse_alpha, default="auto", help="auto or metres")
    p.add_argument(
        "--config", help="the daemon's configuration: each target's region and scanner position"
    )
    p.set_defaults(func=cmd_reprocess)


def build_parser() -> argparse.ArgumentParser:
    from crackwatch.sim.command import add_scan_arguments

    parser = argparse.ArgumentParser(
        prog="crackwatch",
        description="Unattended crack monitoring with terrestrial laser scanners.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    parser.add_argument(
        "--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log level on stderr"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="the daemon against the simulator, then the width history")
    p.add_argument(
        "--state-dir",
        help=f"state directory (default ${ENV_STATE_DIR}, else a new demo-TIME folder in "
        "~/.local/share/crackwatch)",
    )
    p.add_argument("--cycles", type=int, default=6, help="cycles to run (default 6)")
    p.add_argument("--interval-s", type=float, default=2.0, help="seconds between cycles")
    p.add_argument("--step-mrad", type=float, default=2.0, help="angular step (default 2 mrad)")
    p.add_argument(
        "--scan-interval-days",
        type=float,
        default=1.0,
        help="simulated time between the scans' stamps, in days (default 1; 0.25 is 6 h)",
    )
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="run the monitoring daemon from a configuration file")
    p.add_argument("--config", required=True, help="TOML configuration")
    p.add_argument("--cycles", type=int, default=None, help="stop after N cycles per target")
    _add_state_dir(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("config", help="configuration tools")
    csub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    c = csub.add_parser("check", help="validate a configuration file")
    c.add_argument("file")
    c.set_defaults(func=cmd_config_check)

    p = sub.add_parser("scan", help="one acquisition to a PTX file")
    p.add_argument("--backend", default="sim", help="scanner backend (default sim)")
    p.add_argument("--options", help="backend options as JSON, e.g. '{\"step_mrad\": 7}'")
    p.add_argument("--out", required=True, help="PTX file to write")
    p.set_defaults(func=cmd_scan)

    p = sub.add_parser("analyze", help="reconstruct a scan file and measure its breaks")
    p.add_argument("scan", help="scan file: PTX, XYZ/PTS, PLY, E57 or LAS/LAZ (by suffix)")
    p.add_argument("--output", required=True, help="result JSON to write")
    p.add_argument("--mesh", help="write the reconstructed surface (PLY)")
    p.add_argument("--alpha", type=_parse_alpha, default="auto", help="auto or metres")
    p.add_argument("--index", type=int, default=None, help="scan of a multi-scan file")
    p.add_argument("--plot", help="draw the depth map with the breaks to this PNG")
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="reconstruct tile by tile in N worker processes (default: tiles on every core"
        " only for large scans); same faces as untiled",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="reconstruct tile by tile on this Dask scheduler, e.g. tcp://host:8786"
        " (needs dask[distributed])",
    )
    p.add_argument(
        "--scanner-position",
        type=_parse_position,
        metavar="X,Y,Z",
        help="where the scanner stood, metres in the file's frame (for a cloud whose file"
        " stores no position, or in place of the file's)",
    )
    p.add_argument(
        "--region",
        metavar="BOX|FILE",
        help="measure only this part of the scan (the file's frame): a box"
        " xmin,ymin,zmin,xmax,ymax,zmax in metres, or a JSON polygon file"
        ' {"polygon": [[x, y, z], ...], "thickness_m": T} (docs/drivers.md)',
    )
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("history", help="break widths over time")
    _add_state_dir(p)
    p.add_argument("--target", help="only this target")
    p.add_argument("--break", dest="break_id", help="only this break (e.g. B1)")
    p.add_argument("--since", type=_parse_time, help="from this UTC time (ISO 8601)")
    p.add_argument("--until", type=_parse_time, help="up to this UTC time (ISO 8601)")
    p.add_argument("--format", choices=("table", "csv", "json"), default="table")
    p.add_argument("--plot", help="draw width against time to this PNG (needs matplotlib)")
    p.set_defaults(func=cmd_history)

    p = sub.add_parser("status", help="targets, last scans and failures from the store")
    _add_state_dir(p)
    p.add_argument("--config", help="the daemon's configuration, to show each next run")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("export", help="history, break geometry or a report to a file")
    esub = p.add_subparsers(dest="export_command", required=True, metavar="WHAT")
    e = esub.add_parser("history", help="the measurements as CSV or JSON (as `history`)")
    _add_state_dir(e)
    e.add_argument("--format", choices=("csv", "json"), default="csv")
    e.add_argument("--target", help="only this target")
    e.add_argument("--break", dest="break_id", help="only this break (e.g. B1)")
    e.add_argument("--since", type=_parse_time, help="from this UTC time (ISO 8601)")
    e.add_argument("--until", type=_parse_time, help="up to this UTC time (ISO 8601)")
    e.add_argument("--out", required=True, help="file to write")
    e.set_defaults(func=cmd_export_history)
    e = esub.add_parser(
        "geometry",
        help="the breaks' latest centrelines: GeoJSON (scan frame, m) or DXF (unrolled, mm)",
    )
    _add_state_dir(e)
    e.add_argument("--format", choices=("geojson", "dxf"), default="geojson")
    e.add_argument("--target", help="only this target (DXF: required with several)")
    e.add_argument("--out", required=True, help="file to write")
    e.set_defaults(func=cmd_export_geometry)
    e = esub.add_parser("report", help="an HTML report of a period: plots, tables, alerts")
    _add_state_dir(e)
    e.add_argument("--target", help="only this target")
    e.add_argument("--since", type=_parse_time, help="from this UTC time (ISO 8601)")
    e.add_argument("--until", type=_parse_time, help="up to this UTC time (ISO 8601)")
    e.add_argument("--out", required=True, help="HTML file to write")
    e.set_defaults(func=cmd_export_report)

    p = sub.add_parser("serve", help="the web dashboard and its JSON API over the store")
    _add_state_dir(p)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (default 8080; 0: any free)")
    p.add_argument(
        "--token-file",
        help="file holding the access token every write needs (required off loopback)",
    )
    p.add_argument("--config", help="the daemon's configuration, to show each next scan")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("alerts", help="open alerts; acknowledge one with --ack ID")
    _add_state_dir(p)
    p.add_argument("--target", help="only this target")
    p.add_argument("--ack", type=int, metavar="ID", help="acknowledge (close) alert ID")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.set_defaults(func=cmd_alerts)

    _add_reprocess(sub)

    p = sub.add_parser("db", help="the database")
    dsub = p.add_subparsers(dest="db_command", required=True, metavar="ACTION")
    d = dsub.add_parser("upgrade", help="migrate the database to this version's schema")
    _add_state_dir(d)
    d.set_defaults(func=cmd_db_upgrade)
    d = dsub.add_parser(
        "downgrade",
        help="take the database back to an older schema (stop the daemon first), "
        "to run an older crackwatch on it",
    )
    d.add_argument("revision", help='the schema revision, e.g. "0003"')
    _add_state_dir(d)
    d.set_defaults(func=cmd_db_downgrade)
    d = dsub.add_parser(
        "copy",
        help="copy the store (the state directory's SQLite) into an empty database server, "
        "verified row by row (stop the daemon first)",
    )
    d.add_argument("--to", required=True, metavar="URL", help="the empty database's URL")
    _add_state_dir(d)
    d.set_defaults(func=cmd_db_copy)

    p = sub.add_parser("sim", help="the simulator")
    ssub = p.add_subparsers(dest="sim_command", required=True, metavar="ACTION")
    s = ssub.add_parser("scan", help="a simulated scan to a PTX file, with its ground truth")
    s.add_argument("--scene", help="scene TOML (default: the built-in scene)")
    s.add_argument("--at", type=_parse_time, help="scan time, ISO 8601 (default: scene epoch)")
    s.add_argument("--step-mrad", type=float, default=7.0, help="angular step (default 7 mrad)")
    s.add_argument("--seed", type=int, default=0, help="noise seed")
    s.add_argument("--out", required=True, help="PTX file to write")
    s.add_argument("--truth", help="ground truth JSON to write")
    s.add_argument(
        "--beam", choices=("ideal", "hds7000"), default="ideal",
        help="ideal single ray, or the HDS 7000 footprint with mixed pixels",
    )  # fmt: skip
    add_scan_arguments(s)
    s.set_defaults(func=cmd_sim_scan)
    s = ssub.add_parser("serve", help="the virtual HDS 7000 on a TCP port or a pty")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=0, help="TCP port (0: any free port)")
    s.add_argument("--pty", action="store_true", help="serve on a pseudo-terminal instead")
    s.add_argument("--scene", help="scene TOML or built-in name (default: the built-in scene)")
    s.add_argument("--step-mrad", type=float, default=7.0)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--fault", action="append", default=[], metavar="KEY=VALUE",
        help="inject a fault, e.g. corrupt_every=5 or latency_s=0.01 (repeatable)",
    )  # fmt: skip
    s.set_defaults(func=cmd_sim_serve)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.log_level:
        level = args.log_level
    elif args.verbose or args.command in ("run", "demo", "serve"):
        level = "INFO"
    else:
        level = "WARNING"
    logs.configure(level)
    try:
        return int(args.func(args))
    except CrackwatchError as exc:
        print(f"crackwatch {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:
        # A file or device the command was pointed at: name it, no traceback.
        where = f" {exc.filename}" if exc.filename else ""
        print(f"crackwatch {args.command}: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
