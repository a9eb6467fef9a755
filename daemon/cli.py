"""The `crackwatch` command line: a thin layer over the Python API.

Every subcommand has `--help`. Any CrackwatchError becomes one line on stderr
and exit status 2; an output file is written atomically or not at all.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import Any

from crackwatch.daemon import logs
from crackwatch.daemon.blas import one_blas_thread
from crackwatch.daemon.commands import (
    cmd_alerts,
    cmd_analyze,
    cmd_config_check,
    cmd_db_copy,
    cmd_db_downgrade,
    cmd_db_upgrade,
    cmd_demo,
    cmd_export_geometry,
    cmd_export_history,
    cmd_export_report,
    cmd_history,
    cmd_reprocess,
    cmd_run,
    cmd_scan,
    cmd_serve,
    cmd_sim_scan,
    cmd_sim_serve,
    cmd_status,
    cmd_target_rebase,
    parse_time,
)
from crackwatch.daemon.paths import (
    ENV_DATABASE_URL,
    ENV_STATE_DIR,
)
from crackwatch.drivers.errors import CrackwatchError

EXIT_ERROR = 2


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


def _add_daemon_commands(sub: Any) -> None:
    """Subcommands of the daemon and its acquisitions: demo, run, config, scan."""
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


def _add_analyze(sub: Any) -> None:
    """Subcommands of analyze: one scan file measured."""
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


def _add_store_commands(sub: Any) -> None:
    """Subcommands of reading the store: history, status, export."""
    p = sub.add_parser("history", help="break widths over time")
    _add_state_dir(p)
    p.add_argument("--target", help="only this target")
    p.add_argument("--break", dest="break_id", help="only this break (e.g. B1)")
    p.add_argument("--since", type=parse_time, help="from this UTC time (ISO 8601)")
    p.add_argument("--until", type=parse_time, help="up to this UTC time (ISO 8601)")
    p.add_argument("--format", choices=("table", "csv", "json"), default="table")
    p.add_argument("--plot", help="draw width against time to this PNG (needs matplotlib)")
    p.set_defaults(func=cmd_history)

    p = sub.add_parser("status", help="targets, last scans and failures from the store")
    _add_state_dir(p)
    p.add_argument("--config", help="the daemon's configuration, to show each next run")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("target", help="a target's reference scan")
    tsub = p.add_subparsers(dest="target_command", required=True, metavar="ACTION")
    t = tsub.add_parser(
        "rebase",
        help="a new reference scan after a deliberate re-installation (identities carry over)",
    )
    _add_state_dir(t)
    t.add_argument("target", metavar="TARGET", help="the target's name")
    t.add_argument("--scan", type=int, help="this scan id (default: the newest registered scan)")
    t.set_defaults(func=cmd_target_rebase)

    p = sub.add_parser("export", help="history, break geometry or a report to a file")
    esub = p.add_subparsers(dest="export_command", required=True, metavar="WHAT")
    e = esub.add_parser("history", help="the measurements as CSV or JSON (as `history`)")
    _add_state_dir(e)
    e.add_argument("--format", choices=("csv", "json"), default="csv")
    e.add_argument("--target", help="only this target")
    e.add_argument("--break", dest="break_id", help="only this break (e.g. B1)")
    e.add_argument("--since", type=parse_time, help="from this UTC time (ISO 8601)")
    e.add_argument("--until", type=parse_time, help="up to this UTC time (ISO 8601)")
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
    e.add_argument("--since", type=parse_time, help="from this UTC time (ISO 8601)")
    e.add_argument("--until", type=parse_time, help="up to this UTC time (ISO 8601)")
    e.add_argument("--out", required=True, help="HTML file to write")
    e.set_defaults(func=cmd_export_report)


def _add_service_commands(sub: Any) -> None:
    """Subcommands of the dashboard, alerts, reprocessing and the database."""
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


def _add_sim_commands(sub: Any) -> None:
    """Subcommands of the simulator."""
    from crackwatch.sim.command import add_scan_arguments

    p = sub.add_parser("sim", help="the simulator")
    ssub = p.add_subparsers(dest="sim_command", required=True, metavar="ACTION")
    s = ssub.add_parser("scan", help="a simulated scan to a PTX file, with its ground truth")
    s.add_argument("--scene", help="scene TOML (default: the built-in scene)")
    s.add_argument("--at", type=parse_time, help="scan time, ISO 8601 (default: scene epoch)")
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crackwatch",
        description="Unattended crack monitoring with terrestrial laser scanners.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress to stderr")
    parser.add_argument(
        "--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="log level on stderr"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_daemon_commands(sub)
    _add_analyze(sub)
    _add_store_commands(sub)
    _add_service_commands(sub)
    _add_sim_commands(sub)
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
        with one_blas_thread():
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
