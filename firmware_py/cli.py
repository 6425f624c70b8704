"""The `torquecomp` command line: the firmware's own subcommands, and plug-in subcommands.

Built in (always there, firmware only): `dbc`, `replay`, `run`, one module each in
`firmware_py.commands`. Each offers `add_parser(subparsers)`, which registers the subcommand
and sets `func`.

Plug-ins: any installed distribution may add subcommands through the entry-point group
`torquecomp.commands` (the way python-can finds its interfaces). The entry point's name is the
subcommand's name and its object is an `add_parser(subparsers)` function, e.g. in a
pyproject.toml::

    [project.entry-points."torquecomp.commands"]
    bench = "torquecomp_tools.bench:add_parser"

A plug-in is imported only when its subcommand is asked for, or when the whole list is (`--help`,
an unknown command): `torquecomp run` on a gateway imports no tool, simulator or plotting
library. A plug-in whose optional dependency is missing raises `CommandUnavailable` (or fails to
import a module of another distribution) and is left out: `--help` lists it as unavailable with
the reason, and calling it prints that reason as one error line and exits 2. Any other failure of
a plug-in is a bug and is not hidden.

Errors the project raises on purpose (`TorquecompError`) become one line on stderr and exit
status 2; nothing the user can cause ends in a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from . import __version__
from .commands import dbc, replay, run
from .errors import CommandUnavailable, TorquecompError

#: The firmware's own subcommands (name -> module with `add_parser`), registered in this order.
BUILTIN_COMMANDS = {"dbc": dbc, "replay": replay, "run": run}
#: The entry-point group that plug-in subcommands register in.
ENTRY_POINT_GROUP = "torquecomp.commands"

AddParser = Callable[[Any], None]


@dataclass(frozen=True)
class Plugin:
    """A plug-in subcommand: its name and how to load its `add_parser`, imported only on `load()`."""

    name: str
    target: str  # "module:attribute", for messages
    load: Callable[[], AddParser]


def plugins() -> list[Plugin]:
    """The installed plug-in subcommands, by name; built-in names cannot be taken over."""
    from importlib import metadata  # only where plug-ins are looked for: not for a built-in command

    found: dict[str, Plugin] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in BUILTIN_COMMANDS and ep.name not in found:
            found[ep.name] = Plugin(ep.name, ep.value, ep.load)
    return sorted(found.values(), key=lambda p: p.name)


def _command_word(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line (its first non-option word), or None; None too
    when the top level's help comes first (`torquecomp -h bench` lists every subcommand)."""
    for word in argv:
        if word in ("-h", "--help"):
            return None
        if not word.startswith("-"):
            return word
    return None


def _register(plugin: Plugin, sub: Any) -> str | None:
    """Register one plug-in; returns why it is unavailable, or None once registered."""
    try:
        plugin.load()(sub)
    except CommandUnavailable as exc:
        return str(exc)
    except ModuleNotFoundError as exc:
        own = plugin.target.split(":", 1)[0].split(".", 1)[0]
        missing = (exc.name or "").split(".", 1)[0]
        if not missing or missing == own:
            raise  # a module of the plug-in's own package is missing: a broken install
        return f"needs {missing}, which is not installed"
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with the built-in subcommands and the plug-ins `command` asks for.

    `command` names the subcommand about to run: only that plug-in is imported (none for a
    built-in). None, or a name that is no plug-in's, imports them all, so that `--help` and
    the "invalid choice" message list every subcommand.
    """
    return _assemble(command)[0]


def _assemble(command: str | None) -> tuple[argparse.ArgumentParser, dict[str, str]]:
    """`build_parser`'s parser, and the plug-ins left out (name -> why)."""
    parser = argparse.ArgumentParser(
        prog="torquecomp",
        description="Adaptive engine net-torque compensator for P2 hybrids (CAN-bus service).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"torquecomp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in BUILTIN_COMMANDS.values():
        module.add_parser(sub)
    wanted: list[Plugin] = []
    if command not in BUILTIN_COMMANDS:
        found = plugins()
        wanted = [p for p in found if p.name == command] or found
    unavailable: dict[str, str] = {}
    for plugin in wanted:
        reason = _register(plugin, sub)
        if reason is not None:
            unavailable[plugin.name] = reason
    if unavailable:
        parser.epilog = "not available in this installation:\n" + "\n".join(
            f"  {name}: {why}" for name, why in unavailable.items()
        )
    return parser, unavailable


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_word(argv)
    parser, unavailable = _assemble(command)
    if command in unavailable:
        print(f"torquecomp {command}: error: {unavailable[command]}", file=sys.stderr)
        return 2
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
