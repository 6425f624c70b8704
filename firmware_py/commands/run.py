"""`torquecomp run --config FILE`: the gateway daemon on a live bus."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..config import load_config, replace_bus, replace_dbc
from . import add_dbc_option


def add_parser(sub: Any) -> None:
    """Register `run`."""
    p = sub.add_parser(
        "run",
        help="run the compensator daemon on a CAN bus (systemd-ready)",
        description="Run the compensator on a live python-can bus. SIGTERM/SIGINT stop it "
        "(state saved), SIGHUP reloads the configuration. Speaks systemd's "
        "notify protocol (READY, WATCHDOG, STATUS) when $NOTIFY_SOCKET is set.",
    )
    p.add_argument("--config", required=True, type=Path, metavar="FILE", help="configuration file (TOML)")
    add_dbc_option(p)
    p.add_argument("-i", "--interface", help="python-can interface (overrides [bus] interface)")
    p.add_argument("-c", "--channel", help="bus channel, e.g. can0 or vcan0 (overrides [bus] channel)")
    p.add_argument("-b", "--bitrate", type=int, help="bit rate, bit/s (overrides [bus] bitrate)")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (for benches and tests; default: run until signalled)",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="the lowest level logged: DEBUG, INFO (default), WARNING or ERROR",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..daemon import Daemon
    from ..logsetup import configure_logging

    configure_logging(args.log_level)
    overrides = {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate}
    config = replace_bus(load_config(args.config), **overrides)
    config = replace_dbc(config, args.dbc, args.dbc_strict)
    daemon = Daemon(
        config, config_path=args.config, bus_overrides=overrides, dbc_override=(args.dbc, args.dbc_strict)
    )
    daemon.install_signal_handlers()
    return daemon.run(duration_s=args.duration if args.duration is not None else float("inf"))
