"""Subcommands of the `torquecomp` command line, one module each, and the options they share."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import Config, default_config_path, load_config, replace_dbc
from ..logs import LOG_FORMATS, STDIN


def add_config_option(parser: argparse.ArgumentParser, dbc: bool = True) -> None:
    """The `--config FILE` option every subcommand shares, and (`dbc`) `--dbc FILE` beside it. The
    benches and plots take none: they simulate or draw the shipped contract's frames."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="configuration file (TOML); default: the shipped configuration for the project's own DBC",
    )
    if dbc:
        add_dbc_option(parser)


def add_dbc_option(parser: argparse.ArgumentParser) -> None:
    """`--dbc FILE`: the DBC to use in place of the configuration's `contract.dbc` (the mapping
    stays the configuration's)."""
    parser.add_argument(
        "--dbc",
        type=Path,
        metavar="FILE",
        help="the DBC file, in place of the configuration's contract.dbc (the mapping is the "
        "configuration's: --config, or the shipped one)",
    )
    parser.add_argument(
        "--no-strict",
        dest="dbc_strict",
        action="store_false",
        default=None,
        help="load the DBC leniently, as production DBCs need: overlapping signals allowed, flag "
        "bits of message IDs masked (docs/dbc.md; the configuration's contract.dbc_strict = false)",
    )


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """The LOG argument (`-` for standard input) and `--format`."""
    parser.add_argument(
        "log",
        metavar="LOG",
        help=f"the log file, its format chosen by its suffix; {STDIN} reads standard input (with --format)",
    )
    parser.add_argument(
        "--format",
        choices=LOG_FORMATS,
        help=f"the log's format when its suffix does not say it, or for {STDIN} (standard input, "
        f"gzip or not): one of {', '.join(LOG_FORMATS)} (log: candump -L)",
    )


def add_log_channel_option(parser: argparse.ArgumentParser) -> None:
    """`--channel NAME`: the channel of a multi-bus log to read."""
    parser.add_argument(
        "--channel",
        default="",
        metavar="NAME",
        help="of a log from several buses, read only the frames logged on channel NAME (e.g. can0), "
        "except for messages whose [contract.messages.NAME] channel names their own (default: every channel)",
    )


def config_from(args: argparse.Namespace) -> Config:
    """Load the configuration named by `--config`, or the shipped one, with `--dbc` applied."""
    config = load_config(args.config if args.config else default_config_path())
    return replace_dbc(config, getattr(args, "dbc", None), getattr(args, "dbc_strict", None))
