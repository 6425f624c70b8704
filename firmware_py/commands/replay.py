"""`torquecomp replay LOG`: the compensator loop on a log's own timestamps, as fast as possible."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..config import Config
from ..errors import TorquecompError
from ..laws import LAWS
from ..persistence import load_state, save_state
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
    p.add_argument(
        "--state",
        type=Path,
        metavar="FILE",
        help="start from the learned state saved in FILE (the daemon's state file, or --save-state's), "
        "as the daemon does at its start; a file the law cannot use is an error (without it: c0)",
    )
    p.add_argument(
        "--save-state",
        type=Path,
        metavar="FILE",
        help="save the learned state at the log's end to FILE (atomically, the daemon's format): "
        "the next drive's --state, as the daemon carries it across ignition cycles",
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
    initial = None if args.state is None else _restored(config, args.state)
    try:
        result = run_replay(
            config, args.log, args.out, fmt=args.format, channel=args.channel, initial_state=initial
        )
    except KeyboardInterrupt:
        out = f"; {args.out} holds a partial output.log" if args.out else ""
        print(f"torquecomp replay: interrupted: {args.log} not replayed to its end{out}", file=sys.stderr)
        return 130
    if args.save_state is not None:
        est = result.compensator.estimator
        try:
            save_state(args.save_state, est.law.name, est.export_state())
        except OSError as exc:
            raise TorquecompError(
                f"--save-state {args.save_state}: cannot write: {exc.strerror or exc}"
            ) from None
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


def _restored(config: Config, path: Path) -> list[float]:
    """The state saved at `path` for the configured law, checked as the daemon checks it at its
    start (`persistence.load_state`); TorquecompError with the reason if it cannot be used."""
    est = config.estimator
    state, why = load_state(path, est.law, est.c_min, est.c_max)
    if state is None:
        raise TorquecompError(f"--state: {why}")
    return list(state.values)
