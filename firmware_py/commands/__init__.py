"""Subcommands of the `torquecomp` command line, one module each."""

from __future__ import annotations

import argparse

from ..config import Config, default_config_path, load_config


def add_config_option(parser: argparse.ArgumentParser) -> None:
    """The `--config FILE` option every subcommand shares."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="configuration file (TOML); default: the shipped configuration for the project's own DBC",
    )


def config_from(args: argparse.Namespace) -> Config:
    """Load the configuration named by `--config`, or the shipped one."""
    return load_config(args.config if args.config else default_config_path())
