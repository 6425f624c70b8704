"""What the simulator's command lines share: errors as one line with exit status 2, the bus options."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

#: The buses the simulator plays on: python-can's in-process virtual bus, or SocketCAN.
INTERFACES = ("virtual", "socketcan")


def fail(prog: str, message: str, status: int = 2) -> NoReturn:
    """Print `prog: error: message` on one line to stderr and exit with `status`."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(status)


def add_bus_options(
    p: argparse.ArgumentParser, interface_help: str, channel_help: str, required: bool
) -> None:
    """python-can's `-i/--interface` (one of `INTERFACES`) and `-c/--channel` (default vcan0)."""
    p.add_argument(
        "-i",
        "--interface",
        choices=INTERFACES,
        required=required,
        default=None,
        help=f"{interface_help}: virtual (python-can's in-process bus) or socketcan",
    )
    p.add_argument("-c", "--channel", default="vcan0", metavar="NAME", help=channel_help)
