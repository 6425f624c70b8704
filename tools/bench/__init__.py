"""`torquecomp bench`: accuracy, performance and hardware-in-the-loop benches (needs vcan_sim).

All benches use the shipped configuration unless `--config` names another; `--json FILE`
writes the results as one JSON object; `torquecomp bench report` rebuilds the README's
Results section from those files.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import vcan_sim  # noqa: F401  (the benches need the simulator; without it `bench` is not offered)
from firmware_py.commands import add_config_option, config_from


def add_parser(sub: Any) -> None:
    """Register `bench` and its actions."""
    parser = sub.add_parser("bench", help="measure accuracy, performance and the HIL loop")
    actions = parser.add_subparsers(dest="action", metavar="BENCH", required=True)

    p = actions.add_parser("accuracy", help="the paper's law and the default law on every case, both tiers")
    add_config_option(p)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument("--quick", action="store_true", help="paper cases, one seed (a smoke run)")
    p.add_argument("--jobs", type=int, metavar="N", help="parallel simulations (default: one per core)")
    p.set_defaults(func=_accuracy)

    p = actions.add_parser(
        "perf", help="step time, allocation, replay throughput against a bare cantools decode"
    )
    add_config_option(p)
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    p.add_argument(
        "--duration",
        type=float,
        default=3600.0,
        metavar="S",
        help="simulated driving in the long log, s (default 3600)",
    )
    p.set_defaults(func=_perf)


def _accuracy(args: argparse.Namespace) -> int:
    from .accuracy import main

    return main(config_from(args), args.json, args.quick, args.jobs)


def _perf(args: argparse.Namespace) -> int:
    from .perf import main

    return main(config_from(args), args.json, args.duration)
