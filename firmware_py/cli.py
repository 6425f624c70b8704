"""The `torquecomp` command line: one subcommand per module in `firmware_py.commands` (and `tools`).

Each subcommand module offers `add_parser(subparsers)`, which registers it and sets
`func`. Errors the project raises on purpose (`TorquecompError`) become one line on
stderr and exit status 2; nothing the user can cause ends in a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from . import __version__
from .errors import TorquecompError

#: Subcommand modules, registered in this order. A module whose optional dependency is
#: missing (tools.* needs the simulator) is left out alone.
_COMMANDS = (
    "firmware_py.commands.dbc",
    "firmware_py.commands.replay",
    "firmware_py.commands.run",
    "tools.bench",
    "tools.plot",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="torquecomp",
        description="Adaptive engine net-torque compensator for P2 hybrids (CAN-bus service).",
    )
    parser.add_argument("--version", action="version", version=f"torquecomp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in _COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and (name == exc.name or name.startswith(exc.name + ".")):
                continue  # the subcommand is not part of this installation
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status: int = args.func(args)
    except TorquecompError as exc:
        print(f"torquecomp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    return status


if __name__ == "__main__":
    sys.exit(main())
