"""`torquecomp replay LOG`: the compensator loop on a log's own timestamps, as fast as possible."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..laws import LAWS
from ..replay import run_replay
from ..wiring import with_estimator_overrides
from . import add_config_option, add_log_arguments, add_log_channel_option, config_from


def add_parser(sub: Any) -> None:
    """Register `replay`."""
    p = sub.add_parser(
        "replay",
        help="replay a CAN log through the compensator (deterministic, offline)",
        description="Replay a CAN log (candump -L .log, .asc, .blf, .trc, .csv, optionally "
        ".gz) through the same loop the daemon runs, on the log's timestamps.",
    )
    add_log_arguments(p)
    add_log_channel_option(p)
    add_config_option(p)
    p.add_argument(
        "--law",
        metavar="NAME",
        help=f"adaptive law, one of: {', '.join(sorted(LAWS))} (paper: the paper's law as published; "
        "default: the configuration's estimator.law)",
    )
    p.add_argument("--c0", type=float, metavar="X", help="initial C^ (default: the configuration's c0)")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write trajectory.csv (C^, compensated torque, state per step) and output.log "
        "(the output frames, candump -L) into DIR",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object with the summary on stdout")
    p.add_argument(
        "--strict",
        action="store_true",
        help="exit 2 when a required input never arrived or no frame of the log is mapped "
        "(without it: a warning on stderr)",
    )
    p.set_defaults(func=_replay)


def _replay(args: argparse.Namespace) -> int:
    config = with_estimator_overrides(config_from(args), args.law, args.c0)
    try:
        result = run_replay(config, args.log, args.out, fmt=args.format, channel=args.channel)
    except KeyboardInterrupt:
        out = f"; {args.out} holds a partial output.log" if args.out else ""
        print(f"torquecomp replay: interrupted: {args.log} not replayed to its end{out}", file=sys.stderr)
        return 130
    summary = result.summary()
    if args.json:
        json.dump(summary, sys.stdout, allow_nan=False)
        print()
    else:
        rejected = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items() if v) or "none"
        print(
            f"{summary['log']}: {summary['frames']} frames, {summary['steps']} steps in "
            f"{summary['elapsed_s']:.2f} s; law {summary['law']}, C^ {summary['c0']:.4f} -> "
            f"{summary['c_hat_final']:.4f}; state {summary['state_final']} ({summary['reason_final']}); "
            f"adapting {summary['adapting_steps']} steps in {summary['adapt_periods']} periods; "
            f"rejected: {rejected}; malformed lines {summary['malformed_lines']}"
            + (
                f"; {summary['other_channel_frames']} frames of other channels"
                if summary["other_channel_frames"]
                else ""
            )
        )
        if args.out:
            print(f"wrote {args.out / 'trajectory.csv'} and {args.out / 'output.log'}")
    if summary["read_error"]:
        print(f"torquecomp replay: warning: {summary['read_error']}", file=sys.stderr)
    missing = result.missing_data()
    for line in missing:
        print(f"torquecomp replay: {'error' if args.strict else 'warning'}: {line}", file=sys.stderr)
    return 2 if missing and args.strict else 0
